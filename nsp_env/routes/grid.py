"""The coarse walkable grid a scene's routes are planned on.

Obstacles, and the map border, are inflated by the disc radius: a cell is passable when its
centre pixel has at least the radius of clearance. Weak terrain (lawns) is dearer per metre.
The pedestrians' world is the largest 8-connected component of passable cells; starts and goals
are kept in it, so every goal is reachable from every start.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np
from scipy import ndimage

from nsp_env.scenes.scene import Scene


def clearance_px(scene: Scene) -> np.ndarray:
    """``[H, W]`` float32, each pixel's distance to the nearest obstacle or off-map pixel, px."""
    free = np.pad((~scene.obstacle_mask).astype(np.uint8), 1)  # the map border counts as a wall
    return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]


@dataclasses.dataclass(frozen=True, eq=False)
class RouteGrid:
    """Coarse cost grid of one scene for discs of one radius.

    Attributes:
        cell_px: side of a cell, px.
        shape: (rows, cols) of the grid.
        cost: ``[rows, cols]`` float64 cost per pixel of travel (1 free, ``weak_cost`` lawn,
            inf outside the pedestrians' component).
        reachable: ``[rows, cols]`` bool, cells of the pedestrians' (largest) component.
        nearest: ``[rows * cols]`` int64, for every cell the flat index of the nearest reachable
            cell (itself when reachable).
        reachable_px: ``[H, W]`` bool, pixels of reachable cells with at least ``keep_px`` of
            clearance: where starts and goals may lie.
        keep_px: clearance kept by starts and goals (disc radius plus margin), px.
    """

    cell_px: int
    shape: tuple[int, int]
    cost: np.ndarray
    reachable: np.ndarray
    nearest: np.ndarray
    reachable_px: np.ndarray
    keep_px: float

    @property
    def n_cells(self) -> int:
        """Cells of the grid."""
        return self.shape[0] * self.shape[1]

    def centres_px(self, flat: np.ndarray) -> np.ndarray:
        """``[..., 2]`` (x, y) pixel centres of flat cell indices."""
        row, col = np.divmod(np.asarray(flat), self.shape[1])
        return (np.stack([col, row], -1) + 0.5) * self.cell_px


def build_grid(
    scene: Scene,
    radius_px: float,
    cell_px: int,
    weak_cost: float,
    margin_px: float,
    label_costs: tuple[tuple[int, float], ...] = (),
) -> RouteGrid:
    """The `RouteGrid` of ``scene`` for discs of ``radius_px`` on cells of ``cell_px``.

    A cell costs the mean of its pixels' costs: 1 on free ground, ``weak_cost`` on weak terrain,
    or the cost ``label_costs`` gives the pixel's raw label value."""
    h, w = scene.height, scene.width
    rows, cols = math.ceil(h / cell_px), math.ceil(w / cell_px)
    clear = clearance_px(scene)
    centre_r = np.minimum((np.arange(rows) + 0.5) * cell_px, h - 1).astype(np.int64)
    centre_c = np.minimum((np.arange(cols) + 0.5) * cell_px, w - 1).astype(np.int64)
    passable = clear[np.ix_(centre_r, centre_c)] >= radius_px
    if not passable.any():  # discs wider than every gap: fall back to the walkable cells
        passable = ~scene.obstacle_mask[np.ix_(centre_r, centre_c)]
    labels, count = ndimage.label(passable, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    sizes[0] = 0
    reachable = labels == int(sizes.argmax())

    pad = ((0, rows * cell_px - h), (0, cols * cell_px - w))
    if label_costs:
        pixel_cost = np.where(scene.weak_mask, weak_cost, 1.0)
        for value, label_cost in label_costs:
            pixel_cost[scene.labels == value] = label_cost
        pixel_cost = np.pad(pixel_cost, pad, constant_values=1.0)
        cell_cost = pixel_cost.reshape(rows, cell_px, cols, cell_px).mean(axis=(1, 3))
    else:  # the same costs, computed as before routes had per-label costs (bit for bit)
        weak_share = np.pad(scene.weak_mask, pad).reshape(rows, cell_px, cols, cell_px)
        cell_cost = 1.0 + (weak_cost - 1.0) * weak_share.mean(axis=(1, 3))
    cost = np.where(reachable, cell_cost, np.inf)

    _, index = ndimage.distance_transform_edt(~reachable, return_indices=True)
    nearest = (index[0] * cols + index[1]).reshape(-1).astype(np.int64)

    keep = radius_px + margin_px
    cells_px = np.repeat(np.repeat(reachable, cell_px, 0), cell_px, 1)[:h, :w]
    reachable_px = cells_px & (clear >= keep) & ~scene.obstacle_mask
    if not reachable_px.any():
        reachable_px = cells_px & ~scene.obstacle_mask
    return RouteGrid(cell_px, (rows, cols), cost, reachable, nearest, reachable_px, keep)


@functools.lru_cache(maxsize=16)
def cached_grid(
    scene: Scene,
    radius_px: float,
    cell_px: int,
    weak_cost: float,
    margin_px: float,
    label_costs: tuple[tuple[int, float], ...] = (),
) -> RouteGrid:
    """`build_grid`, shared by the simulators of one scene (scenes hash by identity)."""
    return build_grid(scene, radius_px, cell_px, weak_cost, margin_px, label_costs)
