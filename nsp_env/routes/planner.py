"""Geodesic routes: distance fields per goal region, sub-goals at NSP's horizon, batched.

One field per goal region (a square of ``RouteConfig.goal_region_m``) holds, on the scene's
coarse `RouteGrid`, every cell's cost-weighted geodesic distance to the region's source cell and
the next cell on the way there (scikit-image's ``MCP_Geometric``: Dijkstra on the 8-connected
grid with geometric edge costs, whose traceback is the descent pointer, so following it always
reaches the source). Fields live in one pool tensor; each agent refers to its goal's slot, so
many agents share one field and a sub-goal lookup is a handful of gathers for the whole batch.
"""

from __future__ import annotations

import collections
import math

import numpy as np
import torch
from skimage.graph import MCP_Geometric
from torch import Tensor

from nsp_env.routes.config import RouteConfig
from nsp_env.routes.grid import RouteGrid, cached_grid
from nsp_env.scenes.scene import Scene


def distance_field(grid: RouteGrid, source: int) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distance to flat cell ``source`` (px of cost) and next-cell pointers, both
    ``[rows * cols]``; unreachable cells have distance inf and point at themselves."""
    rows, cols = grid.shape
    mcp = MCP_Geometric(grid.cost, fully_connected=True)
    costs, traceback = mcp.find_costs([divmod(int(source), cols)])
    offsets = np.asarray(mcp.offsets, dtype=np.int64)  # [K, 2] (drow, dcol) from the predecessor
    flat = np.arange(rows * cols, dtype=np.int64)
    tb = traceback.reshape(-1).astype(np.int64)
    step = np.where(tb >= 0, offsets[tb.clip(0), 0] * cols + offsets[tb.clip(0), 1], 0)
    nxt = np.where(np.isfinite(costs.reshape(-1)), flat - step, flat)
    return (costs.reshape(-1) * grid.cell_px).astype(np.float32), nxt


class RoutePlanner:
    """Routes of one scene for discs of one radius: reachable goals and batched sub-goals.

    Args:
        scene: the scene.
        radius_px: disc radius the obstacles are inflated by, px.
        config: grid, cost and horizon settings.
        device: device of the field pool.
    """

    def __init__(
        self,
        scene: Scene,
        radius_px: float,
        config: RouteConfig | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.config = config or RouteConfig()
        mpp = scene.metres_per_pixel
        self.scene = scene
        self.device = torch.device(device)
        cell_px = max(1, round(self.config.cell_m / mpp))
        self.grid = cached_grid(
            scene,
            float(radius_px),
            cell_px,
            float(self.config.weak_cost),
            float(self.config.goal_margin_m / mpp),
            tuple(self.config.label_costs),
        )
        self.region_px = max(cell_px, round(self.config.goal_region_m / mpp))
        self._nearest = torch.from_numpy(self.grid.nearest).to(self.device)
        self._reachable = torch.from_numpy(self.grid.reachable.reshape(-1)).to(self.device)
        self._dist = torch.empty(0, self.grid.n_cells, device=self.device)
        self._next = torch.empty(0, self.grid.n_cells, dtype=torch.int64, device=self.device)
        self._slots: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._free: list[int] = []
        cells = np.flatnonzero(self.grid.reachable_px)
        self._reachable_cells = torch.from_numpy(cells.astype(np.int64)).to(self.device)
        self.fields_built = 0

    # -- reachability ------------------------------------------------------------------------
    def _pixel_index(self, xy_px: Tensor) -> Tensor:
        h, w = self.scene.height, self.scene.width
        col = torch.floor(xy_px[..., 0]).to(torch.int64).clamp(0, w - 1)
        row = torch.floor(xy_px[..., 1]).to(torch.int64).clamp(0, h - 1)
        return row, col

    def is_reachable(self, xy_px: Tensor) -> Tensor:
        """``[...]`` bool: the points lie where starts and goals may (the pedestrians'
        component, a disc radius plus the margin from obstacles and the border)."""
        row, col = self._pixel_index(xy_px)
        inside = (
            (xy_px[..., 0] >= 0)
            & (xy_px[..., 1] >= 0)
            & (xy_px[..., 0] < self.scene.width)
            & (xy_px[..., 1] < self.scene.height)
        )
        mask = torch.from_numpy(self.grid.reachable_px).to(xy_px.device)
        return inside & mask[row, col]

    def snap(self, xy_px: Tensor) -> Tensor:
        """``[..., 2]``: each point, or where it is unreachable the centre of the nearest
        reachable pixel (`is_reachable`), px."""
        ok = self.is_reachable(xy_px)
        if bool(ok.all()):
            return xy_px
        w = self.scene.width
        bad = xy_px[~ok]
        cells = self._reachable_cells
        centres = torch.stack([cells % w, cells // w], -1).to(bad.dtype) + 0.5
        # Chunked nearest neighbour (few points, up to millions of pixels).
        best = torch.empty(len(bad), dtype=torch.int64, device=bad.device)
        for i in range(0, len(bad), 64):
            d = torch.cdist(bad[i : i + 64].double(), centres.double())
            best[i : i + 64] = d.argmin(-1)
        out = xy_px.clone()
        out[~ok] = centres[best]
        return out

    # -- fields ------------------------------------------------------------------------------
    def _cell(self, xy_px: Tensor) -> Tensor:
        rows, cols = self.grid.shape
        c = self.grid.cell_px
        col = torch.floor(xy_px[..., 0] / c).to(torch.int64).clamp(0, cols - 1)
        row = torch.floor(xy_px[..., 1] / c).to(torch.int64).clamp(0, rows - 1)
        return row * cols + col

    def _region_key(self, xy_px: Tensor) -> Tensor:
        r = self.region_px
        cols = math.ceil(self.scene.width / r) + 1
        col = torch.floor(xy_px[..., 0] / r).to(torch.int64)
        row = torch.floor(xy_px[..., 1] / r).to(torch.int64)
        return row * cols + col

    def assign(self, goal_px: Tensor, keep: Tensor | None = None) -> Tensor:
        """Slots (``[...]`` int64) of the fields towards ``goal_px`` ``[..., 2]``, building the
        missing ones. ``keep``: slots in use by other agents, never evicted."""
        keys = self._region_key(goal_px)
        unique, inverse = torch.unique(keys.reshape(-1), return_inverse=True)
        goal_flat = goal_px.reshape(-1, 2)
        first = torch.full((len(unique),), -1, dtype=torch.int64)
        first.scatter_reduce_(
            0, inverse.cpu(), torch.arange(len(inverse)), "amin", include_self=False
        )
        protected = set() if keep is None else {int(s) for s in torch.unique(keep).tolist()}
        slots = []
        for key, index in zip(unique.tolist(), first.tolist(), strict=True):
            if key in self._slots:
                self._slots.move_to_end(key)
            else:
                source = self._source_cell(goal_flat[index])
                self._store(key, *distance_field(self.grid, source), protected)
            protected.add(self._slots[key])
            slots.append(self._slots[key])
        table = torch.tensor(slots, dtype=torch.int64, device=self.device)
        return table[inverse.to(self.device)].reshape(keys.shape)

    def _source_cell(self, goal_px: Tensor) -> int:
        """The field's source: the reachable cell nearest the region's first goal."""
        return int(self._nearest[self._cell(goal_px)])

    def _store(self, key: int, dist: np.ndarray, nxt: np.ndarray, protected: set[int]) -> None:
        self.fields_built += 1
        slot = self._free_slot(protected)
        self._dist[slot] = torch.from_numpy(dist).to(self.device)
        self._next[slot] = torch.from_numpy(nxt).to(self.device)
        self._slots[key] = slot

    def _free_slot(self, protected: set[int]) -> int:
        """A pool slot for a new field: a free one, else the least recently used unprotected
        one once ``max_fields`` are held, else a new one (the pool grows)."""
        if self._free:
            return self._free.pop()
        if len(self._slots) >= self.config.max_fields:
            for key, slot in self._slots.items():  # least recently used first
                if slot not in protected:
                    del self._slots[key]
                    return slot
        old = len(self._dist)
        grow = max(8, old // 4)  # +25 %: fields are large, the pool is not doubled
        self._dist = torch.cat([self._dist, self._dist.new_empty(grow, self.grid.n_cells)])
        self._next = torch.cat([self._next, self._next.new_empty(grow, self.grid.n_cells)])
        self._free.extend(range(old + grow - 1, old, -1))
        return old

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the field pool."""
        return self._dist.nbytes + self._next.nbytes

    def _centre(self, cell: Tensor) -> Tensor:
        """``[..., 2]`` pixel centres of flat cell indices."""
        cols = self.grid.shape[1]
        row = torch.div(cell, cols, rounding_mode="floor")
        return (torch.stack([cell % cols, row], -1).to(torch.float32) + 0.5) * self.grid.cell_px

    def _samples(self, length_px: float) -> int:
        """Points along a segment of ``length_px`` so that none skips a cell."""
        return max(2, math.ceil(2 * length_px / self.grid.cell_px) + 1)

    def _in_sight(self, start: Tensor, end: Tensor, samples: int) -> Tensor:
        """``[...]`` bool: the segment start -> end (px) crosses reachable cells only."""
        t = torch.linspace(0.0, 1.0, samples, device=start.device)
        points = start.unsqueeze(-2) + (end - start).unsqueeze(-2) * t[:, None]
        return self._reachable[self._cell(points)].all(-1)

    # -- lookups -----------------------------------------------------------------------------
    def remaining_px(self, position: Tensor, slot: Tensor) -> Tensor:
        """``[...]`` geodesic (cost-weighted) distance from ``position`` to the slot's source,
        px; inf where the position's component cannot reach it."""
        start = self._nearest[self._cell(position)]
        return self._dist[slot, start]

    def subgoals(
        self, position: Tensor, goal: Tensor, slot: Tensor, lookahead_px: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Sub-goals on the routes, ``lookahead_px`` of path ahead of each agent.

        Args:
            position: ``[...,  2]`` px; goal: ``[..., 2]`` destinations, px; slot: ``[...]``
            their fields; lookahead_px: ``[...]`` path length ahead, px.

        Returns:
            ``(subgoal [..., 2], path_px [...], direct [...])``: the route point, the path
            length to it, and which agents head straight for the destination (within reach,
            or no route found).
        """
        cols, c = self.grid.shape[1], self.grid.cell_px
        own = self._cell(position)
        cell = start = self._nearest[own]
        origin = self._centre(cell)
        remaining = self._dist[slot, cell]
        direct = ~torch.isfinite(remaining) | (remaining <= lookahead_px + self.region_px)
        # A goal in plain sight whose route is no dearer than the straight line (8-connected
        # distances run up to 8 % long): walk straight at it, as the paper does.
        straight = torch.linalg.vector_norm(goal - position, dim=-1)
        cheap = remaining <= 1.1 * straight + 2 * c
        diagonal = math.hypot(self.scene.width, self.scene.height)
        ask = cheap & ~direct  # the long sight test only where it can change the answer
        if bool(ask.any()):
            seen = self._in_sight(origin[ask], goal[ask], self._samples(diagonal))
            direct = direct.clone()
            direct[ask] = seen
        ahead_samples = self._samples(float(lookahead_px.max()) if lookahead_px.numel() else 0.0)
        max_hops = int(math.ceil(float(lookahead_px.max()) / c)) + 1 if lookahead_px.numel() else 0
        # Follow the descent pointers max_hops times (gathers only), then keep, per agent, the
        # longest prefix of the route that stays within the look-ahead and in straight sight of
        # the agent's cell (string pulling: a sub-goal round a corner would pull the pedestrian
        # into the wall). The first hop is always taken (a diagonal squeeze is not in sight of
        # itself).
        path_cells, arcs = [cell], [torch.zeros_like(lookahead_px)]
        current = cell
        for _ in range(max_hops):
            nxt = self._next[slot, current]
            dr = torch.div(nxt, cols, rounding_mode="floor") - torch.div(
                current, cols, rounding_mode="floor"
            )
            dc = nxt % cols - current % cols
            hop = c * torch.sqrt((dr * dr + dc * dc).to(lookahead_px.dtype))
            path_cells.append(nxt)
            arcs.append(arcs[-1] + hop)
            current = nxt
        cells_k, arc_k = torch.stack(path_cells), torch.stack(arcs)  # [H + 1, ...]
        moved = torch.ones_like(cells_k, dtype=torch.bool)
        moved[1:] = cells_k[1:] != cells_k[:-1]
        started = torch.ones_like(moved)
        started[1:] = arc_k[:-1] < lookahead_px  # the previous point was short of the look-ahead
        sight = self._in_sight(
            origin.expand(len(cells_k), *origin.shape), self._centre(cells_k), ahead_samples
        )
        sight[:2] = True
        allowed = (moved & started & sight & ~direct).to(torch.int64).cumprod(0).bool()
        allowed[0] = True
        last = allowed.to(torch.int64).sum(0) - 1  # index of the last allowed point
        cell = cells_k.gather(0, last.unsqueeze(0)).squeeze(0)
        travelled = arc_k.gather(0, last.unsqueeze(0)).squeeze(0)
        # The route shifted by the agent's offset in its cell: two agents in one cell keep
        # their lateral offset instead of heading for one point.
        offset = torch.where(
            (own == start).unsqueeze(-1), position - origin.to(position.dtype), 0.0
        )
        point = self._centre(cell).to(position.dtype) + offset
        subgoal = torch.where(direct.unsqueeze(-1), goal, point)
        chord = torch.linalg.vector_norm(subgoal - position, dim=-1)
        path = torch.where(direct, chord, travelled.clamp_min(chord))
        return subgoal, path, direct
