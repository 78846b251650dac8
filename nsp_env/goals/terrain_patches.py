"""Local terrain patches around pedestrians: the map context of the goal samplers.

Each scene's map is reduced once to coarse cells (``cell_px`` x ``cell_px`` pixels) holding the
fraction of obstacle and weakly repulsive pixels and of pixels outside the map (which count as
obstacle too)
(`cv2.resize` with area averaging). A patch is a ``size`` x ``size`` grid of those cells
centred on a pedestrian, gathered for all pedestrians of all scenes in one indexing operation.
A patch can be taken in a rotated frame (``frames``: one 2x2 matrix per pedestrian, local ->
map), which is how the dihedral augmentation turns the map together with the trajectory.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np
import torch
from torch import Tensor

from nsp_env.scenes.scene import Scene

#: Channels of a patch: obstacle fraction, weak (lawn) fraction, outside the map.
PATCH_CHANNELS = 3


class TerrainPatches:
    """Coarse terrain of several scenes, indexed like a `WindowBatch`'s ``scene_index``.

    Args:
        scenes: the scenes, in ``scene_index`` order (a sequence or ``{index: scene}``).
        cell_px: side of one coarse cell, map pixels: one for all scenes, or one per scene (a
            sampler working at a common metric resolution, `GoalSampler`).
        size: cells per patch side (even: the pedestrian sits at the corner of the 4 centre
            cells).
    """

    def __init__(
        self,
        scenes: Sequence[Scene] | Mapping[int, Scene],
        cell_px: float | Sequence[float],
        size: int,
    ) -> None:
        items = scenes.items() if isinstance(scenes, Mapping) else enumerate(scenes)
        ordered = dict(sorted(items))
        if list(ordered) != list(range(len(ordered))):
            raise ValueError("scenes must be indexed 0..S-1 (a batch's scene_index)")
        cells = [float(cell_px)] * len(ordered) if np.isscalar(cell_px) else list(cell_px)
        if len(cells) != len(ordered) or min(cells, default=1.0) <= 0 or size < 2:
            raise ValueError(
                f"need cell_px > 0 (one, or one per scene) and size >= 2, got {cell_px}, {size}"
            )
        self.size = int(size)
        #: ``[S]`` each scene's cell side, px.
        self.cell_px = torch.tensor(cells, dtype=torch.float32)
        planes, shapes = [], []
        for scene, cell_px in zip(ordered.values(), cells, strict=True):
            h, w = scene.labels.shape
            gh, gw = int(np.ceil(h / cell_px)), int(np.ceil(w / cell_px))
            stack = np.stack(
                [scene.obstacle_mask, scene.weak_mask, np.zeros((h, w), bool)], -1
            ).astype(np.float32)
            # Pad to whole cells with "outside" pixels, then average each cell.
            pad_h, pad_w = int(round(gh * cell_px)) - h, int(round(gw * cell_px)) - w
            stack = np.pad(stack, ((0, max(pad_h, 0)), (0, max(pad_w, 0)), (0, 0)))
            # Off-map pixels are outside and obstacle: the map edge is a wall (as in the physics).
            stack[h:, :, 0::2] = 1.0
            stack[:, w:, 0::2] = 1.0
            coarse = cv2.resize(stack, (gw, gh), interpolation=cv2.INTER_AREA)
            planes.append(torch.from_numpy(coarse.reshape(-1, PATCH_CHANNELS)))
            shapes.append((gh, gw))
        self._cells = torch.cat([*planes, torch.tensor([[1.0, 0.0, 1.0]])])  # last: outside
        self._outside = len(self._cells) - 1
        self._shape = torch.tensor(shapes, dtype=torch.int64)  # [S, 2] (rows, cols)
        starts = torch.tensor([0] + [h * w for h, w in shapes], dtype=torch.int64).cumsum(0)
        self._start = starts[:-1]
        half = torch.arange(self.size, dtype=torch.float32) - (self.size - 1) / 2
        gy, gx = torch.meshgrid(half, half, indexing="ij")
        self._offsets = torch.stack([gx, gy], -1).reshape(-1, 2)  # [P*P, 2] (x, y), cells

    def __call__(
        self, scene_index: Tensor, centre_px: Tensor, frames: Tensor | None = None
    ) -> Tensor:
        """``[A, 3, size, size]`` patches around ``centre_px`` ``[A, 2]`` (x = col, y = row).

        ``frames`` ``[A, 2, 2]`` maps patch offsets to map offsets (default: identity), so
        that row r, column c of the patch shows the map at ``centre + frames @ offset(r, c)``.
        """
        cell_px = self.cell_px.to(centre_px.dtype)[scene_index][:, None, None]  # [A, 1, 1]
        offsets = self._offsets.to(centre_px.dtype)
        if frames is not None:
            offsets = torch.einsum("aij,pj->api", frames.to(centre_px.dtype), offsets)
        points = centre_px[:, None, :] + offsets * cell_px  # [A, P*P, 2]
        cell = torch.floor(points / cell_px).to(torch.int64)
        rows, cols = self._shape[scene_index].unbind(-1)  # [A]
        inside = (
            (cell[..., 0] >= 0)
            & (cell[..., 1] >= 0)
            & (cell[..., 0] < cols[:, None])
            & (cell[..., 1] < rows[:, None])
        )
        flat = self._start[scene_index, None] + cell[..., 1] * cols[:, None] + cell[..., 0]
        flat = torch.where(inside, flat, self._outside)
        patch = self._cells[flat]  # [A, P*P, 3]
        a = centre_px.shape[0]
        return patch.reshape(a, self.size, self.size, PATCH_CHANNELS).permute(0, 3, 1, 2)
