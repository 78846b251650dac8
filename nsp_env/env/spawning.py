"""Where agents start and where they head to, sampled in batch from the scene's regions.

All draws come from the ``torch.Generator`` the caller passes (the env's own), never a global RNG.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import torch
from torch import Tensor

from nsp_env.errors import NSPEnvError
from nsp_env.physics.neighbours import find_neighbours
from nsp_env.scenes.scene import Scene


class SpawnError(NSPEnvError, RuntimeError):
    """Agents could not be placed as asked (also a ``RuntimeError``, as before it joined the
    hierarchy)."""


def _cells(mask: np.ndarray) -> Tensor:
    """Flat indices row * W + col of the mask's cells, int32 (4 bytes a cell, not 8 or 16)."""
    flat = np.flatnonzero(mask)
    return torch.from_numpy(flat.astype(np.int32 if mask.size < 2**31 else np.int64))


@functools.lru_cache(maxsize=16)
def _sight_blockers(scene: Scene, clearance_px: int) -> np.ndarray:
    """Obstacles that block a start-goal line: large ones only, dilated by the clearance."""
    blocked = scene.obstacle_mask.astype(np.uint8)
    k = clearance_px
    if k > 0:
        # Obstacles narrower than a few bodies (trees, pillars) are walked around by sliding
        # along them; only larger ones (buildings) must not stand between start and goal.
        small = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (8 * k + 1, 8 * k + 1))
        blocked = cv2.morphologyEx(blocked, cv2.MORPH_OPEN, small)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        blocked = cv2.dilate(blocked, kernel)
    return blocked


@functools.lru_cache(maxsize=16)
def _reachable_area(scene: Scene, margin_px: int) -> int:
    """Pixels within ``margin_px`` of the spawn region (an upper bound on where discs of
    radius ``margin_px - 1`` centred in it can lie)."""
    mask = scene.spawn_mask.astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
    return int(cv2.dilate(mask, kernel).sum())


def check_capacity(scene: Scene, n_agents: int, separation_px: Tensor | float) -> None:
    """Refuse, before any draw, a crowd that cannot fit in the spawn region.

    Agents i, j at least ``(s_i + s_j) / 2`` apart have disjoint discs of radius ``s_i / 2``,
    all inside the region grown by ``max s / 2``; so ``sum_i pi (s_i / 2)^2`` cannot exceed
    that area. A necessary condition only: a crowd that passes may still fail to be placed
    (then the rounds of `SpawnSampler.positions` give up), one that fails cannot be placed.
    """
    s = torch.as_tensor(separation_px, dtype=torch.float64).cpu()
    s = s.reshape(1, 1).expand(1, n_agents) if s.dim() == 0 else s.reshape(-1, n_agents)
    need = float((math.pi * (s / 2) ** 2).sum(-1).max())
    # +2 px: a point anywhere in its pixel, a disc touching a pixel only at its corner.
    area = _reachable_area(scene, int(math.ceil(float(s.max()) / 2)) + 2)
    if need > area:
        raise SpawnError(
            f"{n_agents} agents kept {float(s.max()):.1f} px apart need at least "
            f"{need:,.0f} px^2, but the spawn region of scene {scene.name!r} (grown by half "
            f"that distance) has {area:,} px^2: at most ~{int(n_agents * area / need):,} "
            "agents fit even densely packed (random placement reaches about half that); use "
            "fewer agents, a smaller SpawnConfig.separation_radii, or a scene with a larger "
            "spawn region"
        )


class SpawnSampler:
    """Uniform samples over the walkable cells of a scene's spawn and goal regions (px).

    Goals are preferred in straight-line sight of the start, with ``clearance_px`` to spare:
    goal attraction pulls along the straight line (NSP has no path planner), so a goal behind a
    building would pin the agent against its wall.
    """

    def __init__(
        self,
        scene: Scene,
        device: str | torch.device = "cpu",
        clearance_px: float = 0.0,
        reachable_px: np.ndarray | None = None,
    ):
        """``reachable_px``: optional ``[H, W]`` bool, where starts and goals may lie (the
        pedestrians' component with a disc radius of clearance, `nsp_env.routes`). Given, starts
        and goals are drawn from the scene's regions within it, starts from all of it where the
        spawn region cannot hold the crowd, and goals need no line of sight (routes lead round
        obstacles)."""
        self.scene = scene
        spawn_mask, goal_mask = scene.spawn_mask, scene.goal_mask
        self.anywhere_cells: Tensor | None = None
        if reachable_px is not None:
            reachable_px = np.asarray(reachable_px, dtype=bool)
            spawn_mask = spawn_mask & reachable_px
            goal_mask = goal_mask & reachable_px
            spawn_mask = spawn_mask if spawn_mask.any() else reachable_px
            goal_mask = goal_mask if goal_mask.any() else reachable_px
            self.anywhere_cells = _cells(reachable_px).to(device)
        self.spawn_cells = _cells(spawn_mask).to(device)
        same = goal_mask is spawn_mask or np.array_equal(goal_mask, spawn_mask)
        self.goal_cells = self.spawn_cells if same else _cells(goal_mask).to(device)
        self.width = scene.width
        self.diagonal_px = math.hypot(scene.width, scene.height)
        self.sight = reachable_px is None
        blocked = _sight_blockers(scene, int(round(clearance_px)))
        self.blocked = torch.from_numpy(blocked.astype(bool)).reshape(-1).to(device)

    def line_of_sight(self, start: Tensor, end: Tensor, samples: int = 64) -> Tensor:
        """``[...]`` bool: the segment start -> end crosses no (dilated) obstacle pixel."""
        t = torch.linspace(0.0, 1.0, samples, device=start.device)
        points = start.unsqueeze(-2) + (end - start).unsqueeze(-2) * t[:, None]
        h, w = self.scene.height, self.scene.width
        col = torch.floor(points[..., 0]).to(torch.int64).clamp(0, w - 1)
        row = torch.floor(points[..., 1]).to(torch.int64).clamp(0, h - 1)
        return ~self.blocked[row * w + col].any(-1)

    def _draw(self, cells: Tensor, shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        index = torch.randint(len(cells), shape, generator=generator, device=cells.device)
        jitter = torch.rand((*shape, 2), generator=generator, device=cells.device)
        flat = cells[index].long()
        corner = torch.stack([flat % self.width, flat // self.width], -1).float()
        return corner + jitter  # a uniform point inside the chosen pixel

    def positions(
        self,
        n_envs: int,
        n_agents: int,
        separation_px: float | Tensor,
        generator: torch.Generator,
        max_rounds: int = 200,
    ) -> Tensor:
        """``[B, N, 2]`` start positions in the spawn region, spread apart.

        ``separation_px`` is a scalar (every pair at least that far apart) or a per-agent
        ``[N]`` / ``[B, N]`` tensor s: agents i and j end at least ``(s_i + s_j) / 2`` apart
        (the simulator passes ``SpawnConfig.separation_radii`` times each agent's radius, so
        a pair keeps ``separation_radii * (r_i + r_j) / 2``). A uniform tensor is the scalar.
        """
        pair_sep: Tensor | None = None
        if isinstance(separation_px, Tensor) and separation_px.dim() > 0:
            sep = separation_px.to(self.spawn_cells.device, torch.float32)
            sep = sep.broadcast_to(n_envs, n_agents)
            if bool((sep == sep.reshape(-1)[0]).all()):
                separation_px = float(sep.reshape(-1)[0])  # uniform: the scalar (fast) path
            else:
                pair_sep = sep
                separation_px = float(sep.max())  # the largest pair threshold
        fallback = self.anywhere_cells is not None and len(self.anywhere_cells) > len(
            self.spawn_cells
        )
        try:
            check_capacity(self.scene, n_agents, separation_px if pair_sep is None else pair_sep)
            crowd_fits = True
        except SpawnError:
            if not fallback:
                raise
            crowd_fits = False  # the border band cannot hold it; anywhere reachable may
        separation_px = float(separation_px)
        regions = [self.spawn_cells]
        if fallback:
            # Random sequential placement jams near 55 % cover; below about 4 cells per
            # (separation)^2 per agent the region cannot hold the crowd: start anywhere reachable.
            if not crowd_fits or len(self.spawn_cells) < 4 * n_agents * separation_px**2:
                regions = [self.anywhere_cells]
            else:
                regions.append(self.anywhere_cells)
        for cells in regions:
            position = self._place(
                cells, n_envs, n_agents, separation_px, pair_sep, generator, max_rounds
            )
            if position is not None:
                return position
        what = f"{separation_px:.1f} px" if pair_sep is None else "their separations"
        where = "spawn region" if self.anywhere_cells is None else "reachable part"
        raise SpawnError(
            f"could not place {n_agents} agents {what} apart in the {where} "
            f"of scene {self.scene.name!r} after {max_rounds} rounds; use fewer agents, "
            "a smaller "
            "SpawnConfig.separation_radii, or a scene with a larger spawn region"
        )

    def _place(
        self,
        cells: Tensor,
        n_envs: int,
        n_agents: int,
        separation_px: float,
        pair_sep: Tensor | None,
        generator: torch.Generator,
        max_rounds: int,
    ) -> Tensor | None:
        """Positions drawn from ``cells`` and redrawn until spread apart; None if they never are."""
        position = self._draw(cells, (n_envs, n_agents), generator)
        alive = torch.ones(n_envs, n_agents, dtype=torch.bool, device=position.device)
        still = torch.zeros_like(position)
        for _ in range(max_rounds):
            pairs = find_neighbours(position, still, alive, separation_px, math.pi, n_agents)
            # Of two agents too close, the one with the larger index is drawn again.
            later = pairs.agent > pairs.other
            if pair_sep is not None:
                need = 0.5 * (pair_sep[pairs.env, pairs.agent] + pair_sep[pairs.env, pairs.other])
                later &= pairs.distance < need
            redo = torch.zeros_like(alive)
            redo[pairs.env[later], pairs.agent[later]] = True
            if not bool(redo.any()):
                return position
            fresh = self._draw(cells, (n_envs, n_agents), generator)
            position = torch.where(redo.unsqueeze(-1), fresh, position)
        return None

    def goals(
        self,
        start: Tensor,
        min_distance_px: float,
        candidates: int,
        generator: torch.Generator,
    ) -> Tensor:
        """``[..., 2]`` goals, one per start, from ``candidates`` draws each. Preference: in sight
        and at least ``min_distance_px`` away; else the farthest in sight; else the farthest."""
        lead = start.shape[:-1]
        draws = self._draw(self.goal_cells, (*lead, candidates), generator)
        distance = torch.linalg.vector_norm(draws - start.unsqueeze(-2), dim=-1)
        if self.sight:
            visible = self.line_of_sight(start.unsqueeze(-2).expand_as(draws), draws)
        else:
            visible = torch.ones_like(distance, dtype=torch.bool)
        # Score: 2 = visible and far enough (take the first such draw, keeping goals varied),
        # 1 = visible (take the farthest), 0 = neither (take the farthest).
        score = visible.to(distance.dtype) * (1 + (distance >= min_distance_px).to(distance.dtype))
        order = torch.arange(candidates, device=distance.device, dtype=distance.dtype)
        tiebreak = torch.where(score == 2, -order, distance)
        choice = (score * (4 * self.diagonal_px + candidates) + tiebreak).argmax(-1)
        return torch.gather(draws, -2, choice[..., None, None].expand(*lead, 1, 2)).squeeze(-2)
