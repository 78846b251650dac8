"""The U-Net goal sampler: the paper's Goal Sampling Network (spec 5, Y-net's front end) at a
reduced resolution, in each pedestrian's own frame.

* **Grid**: ``grid`` x ``grid`` cells of ``cell_px`` px, centred ``ahead_px`` in front of the
  last observed position p_7 along the last heading (goals lie ahead), turned with the heading
  (`nsp_env.goals.sampler.heading_frames`).
* **Input channels**: the terrain of every cell (obstacle, weak and off-map fractions,
  `TerrainPatches`) and one distance heatmap per observed position,
  Hm_t(c) = 2 ||c - p_t|| / max_c' ||c' - p_t|| (spec 5).
* **U-Net**: ``channels`` per level (two 3x3 convolutions each, max-pool down, transposed
  convolution up, skip connections), one output logit per cell; the goal map is the softmax
  over cells, with obstacle cells masked out.
* **Loss**: KL(N(p_T, sigma_goal^2) discretised on the grid || goal map), sigma_goal =
  ``sigma_goal_px``.
* **Sampling**: Y-net's test-time sampling in batched form: ``candidates`` cells are drawn from
  the goal map (a uniform position inside each), and k-means (``kmeans_iters`` Lloyd steps)
  condenses them into the K goals, which spreads the K goals over the map's modes.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor, nn

from nsp_env.goals.condense import candidates_needed, pick_goals
from nsp_env.goals.frames import heading_frames
from nsp_env.goals.terrain_patches import PATCH_CHANNELS
from nsp_env.models.dict_config import DictConfig

FORMAT = "nsp-env/goal-sampler-unet"


@dataclasses.dataclass(frozen=True)
class GoalUNetConfig(DictConfig):
    """Sizes of the U-Net goal sampler (see the module docstring)."""

    obs_len: int = 8
    pred_len: int = 12
    cell_px: float = 8.0
    grid: int = 64
    ahead_px: float = 128.0
    channels: tuple[int, ...] = (16, 32, 64, 64)
    sigma_goal_px: float = 8.0
    candidates: int = 200
    kmeans_iters: int = 10
    #: Whether the best-of-K protocol keeps goals on walkable cells (on the SDD validation
    #: videos: 15.71 px with, 10.65 px without).
    best_of_k_walkable: bool = False

    @property
    def patch_cells(self) -> int:
        return self.grid


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.ReLU(),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.ReLU(),
    )


class GoalUNet(nn.Module):
    """Terrain + heatmaps ``[A, 3 + obs_len, G, G]`` -> goal logits ``[A, G * G]``."""

    def __init__(self, config: GoalUNetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or GoalUNetConfig()
        if config.grid % 2 ** (len(config.channels) - 1):
            raise ValueError("grid must be divisible by 2^(levels - 1)")
        ch = config.channels
        c_in = PATCH_CHANNELS + config.obs_len
        self.down = nn.ModuleList(
            [_block(c_in if i == 0 else ch[i - 1], c) for i, c in enumerate(ch)]
        )
        self.up = nn.ModuleList(
            [nn.ConvTranspose2d(ch[i + 1], ch[i], 2, stride=2) for i in range(len(ch) - 1)]
        )
        self.merge = nn.ModuleList([_block(2 * ch[i], ch[i]) for i in range(len(ch) - 1)])
        self.head = nn.Conv2d(ch[0], 1, 1)

    def forward(self, inputs: Tensor) -> Tensor:
        skips = []
        x = inputs
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.down) - 1:
                skips.append(x)
                x = nn.functional.max_pool2d(x, 2)
        for i in reversed(range(len(self.up))):
            x = self.merge[i](torch.cat([self.up[i](x), skips[i]], 1))
        return self.head(x).flatten(1)

    # -- the goal-sampler interface (`GoalSampler`, the training loop): absolute pixels --------
    def _inputs(self, context, history_px: Tensor, scene_index: Tensor, mirror=None):
        cfg = self.config
        frames = heading_frames(history_px, mirror)
        centre = history_px[:, -1] + frames[:, :, 0] * cfg.ahead_px
        offsets = cell_offsets(cfg)
        local = torch.einsum("aji,atj->ati", frames, history_px - centre[:, None])
        patches = context.patches(scene_index, centre, frames)
        inputs = torch.cat([patches, distance_heatmaps(local, offsets, cfg.grid)], 1)
        return inputs, frames, centre, offsets

    def batch_loss(
        self, context, history_px: Tensor, goal_px: Tensor, scene_index: Tensor, mirror: Tensor
    ) -> Tensor:
        """KL(target || goal map), averaged over pedestrians."""
        inputs, frames, centre, offsets = self._inputs(context, history_px, scene_index, mirror)
        local_goal = torch.einsum("aji,aj->ai", frames, goal_px - centre)
        target = goal_target(local_goal, offsets, self.config.sigma_goal_px)
        log_p = torch.log_softmax(self(inputs), -1)
        return (target * (torch.log(target.clamp_min(1e-12)) - log_p)).sum(-1).mean()

    def draw(
        self,
        context,
        history_px: Tensor,
        scene_index: Tensor,
        k: int,
        generator: torch.Generator | None = None,
        sigma: float | None = None,
        walkable_only: bool = True,
        condense: bool = True,
    ) -> Tensor:
        """``[k, A, 2]`` goals drawn from the goal map (a uniform position inside each drawn
        cell; obstacle cells masked out if ``walkable_only``), condensed by k-means or not
        (`nsp_env.goals.condense.pick_goals`). ``sigma`` is unused (a CVAE setting)."""
        cfg = self.config
        inputs, frames, centre, offsets = self._inputs(context, history_px, scene_index)
        logits = self(inputs)
        if walkable_only:
            cells_px = centre[:, None] + torch.einsum("aij,pj->api", frames, offsets)
            walkable = context.walkable(scene_index, cells_px.transpose(0, 1)).T  # [A, G*G]
            walkable |= ~walkable.any(-1, keepdim=True)  # nowhere walkable: keep the whole map
            logits = logits.masked_fill(~walkable, float("-inf"))
        n = candidates_needed(k, condense, walkable_only, cfg.candidates)
        cell = torch.multinomial(
            torch.softmax(logits, -1), n, replacement=True, generator=generator
        )
        jitter = torch.rand(*cell.shape, 2, generator=generator) - 0.5
        points = offsets[cell] + jitter * cfg.cell_px  # [A, n, 2]
        candidates = centre + torch.einsum("aij,akj->kai", frames, points)  # [n, A, 2]
        return pick_goals(
            candidates,
            k,
            lambda xy: context.walkable(scene_index, xy),
            condense,
            walkable_only,
            cfg.kmeans_iters,
        )


def cell_offsets(config: GoalUNetConfig) -> Tensor:
    """``[G * G, 2]`` cell centres relative to the grid centre, px (x right, y down), in the
    row-major order of the logits (the same as `TerrainPatches`)."""
    half = (torch.arange(config.grid, dtype=torch.float32) - (config.grid - 1) / 2) * config.cell_px
    gy, gx = torch.meshgrid(half, half, indexing="ij")
    return torch.stack([gx, gy], -1).reshape(-1, 2)


def distance_heatmaps(local_history: Tensor, offsets: Tensor, grid: int) -> Tensor:
    """Spec 5's heatmaps ``[A, T, G, G]`` for positions ``[A, T, 2]`` in grid coordinates."""
    d = torch.linalg.vector_norm(offsets[None, None] - local_history[:, :, None], dim=-1)
    hm = 2 * d / d.amax(-1, keepdim=True).clamp_min(1e-6)
    return hm.reshape(*local_history.shape[:2], grid, grid)


def goal_target(local_goal: Tensor, offsets: Tensor, sigma_px: float) -> Tensor:
    """``[A, G * G]`` the Gaussian around the true goal, discretised and normalised."""
    d2 = (offsets[None] - local_goal[:, None]).square().sum(-1)
    logits = -d2 / (2 * sigma_px**2)
    return torch.softmax(logits, -1)
