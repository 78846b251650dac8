"""The `Scene`: a semantic label map plus the metadata the physics and the env need.

Coordinates follow the NSP code and the SDD/Y-net data: a position is ``(x, y)`` in **pixels** of
the label map, ``x`` the column and ``y`` the row (y points down). Pixel ``(col, row)`` covers the
square ``[col, col + 1) x [row, row + 1)``; a position reads the label
``labels[floor(y), floor(x)]``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from enum import IntEnum
from pathlib import Path

import cv2
import numpy as np

from nsp_env.errors import NSPEnvError
from nsp_env.paths import DATA_ENV_VAR, DataNotFoundError, data_root


class Terrain(IntEnum):
    """How a map cell acts on a pedestrian (spec 1.3, paper Fig. 4c)."""

    FREE = 0  #: walkable, exerts no force
    OBSTACLE = 1  #: unwalkable, repels with weight 1 (buildings, trees, walls)
    WEAK = 2  #: walkable but weakly repulsive, weight lambda_weak (lawns)


class SceneError(NSPEnvError):
    """A scene file or map is malformed, unreadable or unusable."""


class DatasetNotFoundError(SceneError, DataNotFoundError):
    """A dataset scene was asked for but its data folder or file is missing.

    Both a `SceneError` (callers catching scene problems see it) and a `DataNotFoundError`
    (callers catching missing data see it).
    """


@dataclasses.dataclass(frozen=True)
class LabelSpec:
    """What one raw label value of a map means."""

    value: int
    name: str
    terrain: Terrain
    colour: tuple[int, int, int]  #: RGB used when rendering the map


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A walkable world: label map, units, and where agents start and head to.

    Attributes:
        name: identifier, e.g. ``"plaza"`` or ``"sdd/coupa_0"``.
        labels: ``[H, W]`` uint8 raw label values (source-specific, described by ``label_specs``).
        label_specs: raw value -> meaning; every value in ``labels`` must appear here.
        metres_per_pixel: scale of the map, m/px (a local average for homography scenes).
        spawn_mask: ``[H, W]`` bool, cells where agents may start.
        goal_mask: ``[H, W]`` bool, cells agents may head to.
        homography: optional ``3x3`` pixel -> world (metres) matrix, as in Y-net's ETH/UCY files.
        homography_swap_xy: the homography works on (row, col) rather than (x, y) (eth, hotel).
        agent_radius_px: disc radius for contacts and rendering, px (paper: 15 px SDD,
            0.2 m ETH/UCY).
        hyperparameter_set: which column of spec table 9.6 applies ("sdd", "eth", "zara1", ...).
        background: optional ``[H, W, 3]`` uint8 RGB reference image for rendering.
    """

    name: str
    labels: np.ndarray
    label_specs: Mapping[int, LabelSpec]
    metres_per_pixel: float
    spawn_mask: np.ndarray
    goal_mask: np.ndarray
    homography: np.ndarray | None = None
    homography_swap_xy: bool = False
    agent_radius_px: float = 15.0
    hyperparameter_set: str = "sdd"
    background: np.ndarray | None = None

    def __post_init__(self) -> None:
        labels = np.asarray(self.labels)
        if labels.ndim != 2 or labels.shape[0] < 2 or labels.shape[1] < 2:
            raise SceneError(
                f"scene {self.name!r}: the label map must be a 2-D [H, W] array of at least 2x2 "
                f"pixels, got shape {labels.shape}"
            )
        if not np.issubdtype(labels.dtype, np.integer):
            raise SceneError(
                f"scene {self.name!r}: labels must be integers, got dtype {labels.dtype}"
            )
        present = {int(v) for v in np.unique(labels)}
        unknown = sorted(present - set(self.label_specs))
        if unknown:
            known = ", ".join(f"{v}={s.name}" for v, s in sorted(self.label_specs.items()))
            raise SceneError(
                f"scene {self.name!r}: label values {unknown} are not declared (known: {known}); "
                "declare them in the scene's label table or fix the map"
            )
        if not (np.isfinite(self.metres_per_pixel) and self.metres_per_pixel > 0):
            raise SceneError(
                f"scene {self.name!r}: metres_per_pixel must be a positive number, "
                f"got {self.metres_per_pixel}"
            )
        if not (np.isfinite(self.agent_radius_px) and self.agent_radius_px > 0):
            raise SceneError(f"scene {self.name!r}: agent_radius_px must be positive")
        for mask_name in ("spawn_mask", "goal_mask"):
            mask = np.asarray(getattr(self, mask_name))
            if mask.shape != labels.shape:
                raise SceneError(
                    f"scene {self.name!r}: {mask_name} has shape {mask.shape}, "
                    f"the label map {labels.shape}"
                )
        object.__setattr__(self, "labels", labels.astype(np.uint8, copy=False))
        terrain = self.terrain
        if not (terrain != Terrain.OBSTACLE).any():
            raise SceneError(f"scene {self.name!r} has no walkable cell")
        for mask_name in ("spawn_mask", "goal_mask"):
            mask = np.asarray(getattr(self, mask_name), dtype=bool)
            mask = mask & (terrain != Terrain.OBSTACLE)
            if not mask.any():
                raise SceneError(
                    f"scene {self.name!r}: {mask_name} has no walkable cell; widen the region "
                    "or move it off the obstacles"
                )
            object.__setattr__(self, mask_name, mask)
        if self.background is not None:
            bg = np.asarray(self.background)
            if bg.shape != (*labels.shape, 3):
                raise SceneError(
                    f"scene {self.name!r}: background image has shape {bg.shape}, "
                    f"expected {(*labels.shape, 3)}"
                )

    # -- derived views ---------------------------------------------------------------------
    @property
    def height(self) -> int:
        """Map height H, px."""
        return int(self.labels.shape[0])

    @property
    def width(self) -> int:
        """Map width W, px."""
        return int(self.labels.shape[1])

    @property
    def terrain(self) -> np.ndarray:
        """``[H, W]`` uint8 map of `Terrain` values."""
        lut = np.zeros(256, dtype=np.uint8)
        for value, spec in self.label_specs.items():
            lut[value] = int(spec.terrain)
        return lut[self.labels]

    @property
    def obstacle_mask(self) -> np.ndarray:
        """``[H, W]`` bool, cells a pedestrian must not enter."""
        return self.terrain == Terrain.OBSTACLE

    @property
    def weak_mask(self) -> np.ndarray:
        """``[H, W]`` bool, weakly repulsive cells."""
        return self.terrain == Terrain.WEAK

    def colour_map(self) -> np.ndarray:
        """``[H, W, 3]`` uint8 RGB rendering of the labels."""
        lut = np.zeros((256, 3), dtype=np.uint8)
        for value, spec in self.label_specs.items():
            lut[value] = spec.colour
        return lut[self.labels]

    # -- units -----------------------------------------------------------------------------
    def pixels_to_metres(self, xy_px: np.ndarray) -> np.ndarray:
        """Map ``[..., 2]`` pixel positions to world metres (homography if any, else scale)."""
        xy_px = np.asarray(xy_px, dtype=np.float64)
        if self.homography is None:
            return xy_px * self.metres_per_pixel
        pts = xy_px[..., ::-1] if self.homography_swap_xy else xy_px
        hom = np.concatenate([pts, np.ones((*pts.shape[:-1], 1))], axis=-1) @ self.homography.T
        return hom[..., :2] / hom[..., 2:3]

    def metres_to_pixels(self, xy_m: np.ndarray) -> np.ndarray:
        """Inverse of `pixels_to_metres`."""
        xy_m = np.asarray(xy_m, dtype=np.float64)
        if self.homography is None:
            return xy_m / self.metres_per_pixel
        inv = np.linalg.inv(self.homography)
        hom = np.concatenate([xy_m, np.ones((*xy_m.shape[:-1], 1))], axis=-1) @ inv.T
        pts = hom[..., :2] / hom[..., 2:3]
        return pts[..., ::-1] if self.homography_swap_xy else pts

    def is_walkable(self, xy_px: np.ndarray) -> np.ndarray:
        """``[...]`` bool: the positions lie inside the map on a non-obstacle cell."""
        xy_px = np.asarray(xy_px, dtype=np.float64)
        col = np.floor(xy_px[..., 0]).astype(np.int64)
        row = np.floor(xy_px[..., 1]).astype(np.int64)
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        obstacle = self.obstacle_mask[row.clip(0, self.height - 1), col.clip(0, self.width - 1)]
        return inside & ~obstacle

    def __repr__(self) -> str:
        return (
            f"Scene({self.name!r}, {self.width}x{self.height} px, "
            f"{self.metres_per_pixel:.4g} m/px, r_agent={self.agent_radius_px:g} px)"
        )


def boundary_band(shape: tuple[int, int], width_px: int) -> np.ndarray:
    """``[H, W]`` bool, True within ``width_px`` pixels of the map border."""
    h, w = shape
    band = np.zeros((h, w), dtype=bool)
    k = max(1, int(width_px))
    band[:k, :] = band[-k:, :] = True
    band[:, :k] = band[:, -k:] = True
    return band


def border_entries(walkable: np.ndarray, band_px: int) -> np.ndarray:
    """Where pedestrians enter and leave a dataset map: its walkable cells within ``band_px`` of
    the border, or all walkable cells when none touch the border (an enclosed scene)."""
    entries = walkable & boundary_band(walkable.shape, band_px)
    return entries if entries.any() else walkable


def reference_image(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """The scene's photograph as ``[H, W, 3]`` RGB for rendering, or None when the file is
    missing, unreadable or of another size than the label map (the render then draws labels)."""
    if not path.is_file():
        return None
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None or image.shape[:2] != tuple(shape):
        return None
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def dataset_dir(root: str | os.PathLike | None, subdir: str) -> Path:
    """``<data root>/<subdir>``, or a `DatasetNotFoundError` that says how to point at the data."""
    try:
        base = data_root(root)
    except DataNotFoundError as exc:
        raise DatasetNotFoundError(
            f"{exc}; pass root=... or set {DATA_ENV_VAR} to the folder that holds {subdir}/"
        ) from exc
    path = base / subdir
    if not path.is_dir():
        raise DatasetNotFoundError(
            f"dataset folder {path} not found; set {DATA_ENV_VAR} (or pass root=...) to the "
            f"folder that holds {subdir}/ (see README.md, 'Datasets')"
        )
    return path
