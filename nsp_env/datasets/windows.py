"""`WindowBatch`: 20-frame pedestrian windows with packed per-frame neighbours (spec 1.1, 1.4, 1.5).

One batch holds ``A`` predicted agents (pedestrians observed in all 20 frames of their window) from
any number of videos and windows. Agents with the same ``window_id`` share a 20-frame window and
may interact; agents of different windows never do (spec 1.4, "Batches").

Neighbours are **packed**, one row per (agent, frame, neighbour) edge, instead of the reference
code's ``[A, 20, 121, 5]`` zero-padded "supplement": with ``E`` edges,

* ``neighbour_agent[e]`` is the agent row the edge belongs to, ``neighbour_frame[e]`` the window
  frame (0..19);
* ``neighbour_positions[e]`` / ``neighbour_velocities[e]`` the neighbour's ground-truth state at
  that frame, absolute, in the batch's ``units`` (velocities per second);
* ``neighbour_is_predicted[e]`` is True when the neighbour is another predicted agent of the same
  window, then ``neighbour_index[e]`` is its agent row (else -1: a context agent, i.e. an
  incomplete track or a non-pedestrian, spec 1.4 "Context agents"); at test time a model
  substitutes its own predictions for those (spec 2.2, see `neighbour_states_from`).

Edges are sorted by ``(agent, frame)`` and, inside one (agent, frame), list the predicted
neighbours first, as the reference supplement does. Positions stay **absolute**; models translate
with `translate_to_origin` (spec 1.5).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np
import torch

#: Frames per window, observed frames, and the model time step (spec 1.1).
WINDOW_LEN = 20
OBS_LEN = 8
PRED_LEN = 12
DT = 0.4

#: SDD agent classes as integer codes (spec 1.4); -1 marks an unknown class.
SDD_CLASSES: dict[str, int] = {
    "Biker": 0,
    "Pedestrian": 1,
    "Skater": 2,
    "Cart": 3,
    "Car": 4,
    "Bus": 5,
}
PEDESTRIAN = SDD_CLASSES["Pedestrian"]
UNKNOWN_CLASS = -1


def finite_difference_velocity(
    positions: torch.Tensor, dt: float = DT, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Backward finite-difference velocity along the time axis (spec 1.5).

    ``v_t = (p_t - p_{t-1}) / dt`` and ``v_0 = 0``.

    Args:
        positions: ``[..., T, 2]`` positions (px or m).
        dt: time step, s (0.4 s at 2.5 fps).
        valid: optional ``[..., T]`` bool; ``v_t = 0`` wherever frame ``t`` or ``t-1`` is absent.
            This replaces the reference code's "zero when |p| < 1e-6" test for zero-padded frames
            with an explicit mask, so an agent really standing at the origin keeps its velocity.

    Returns:
        ``[..., T, 2]`` velocities in units per second.
    """
    v = torch.zeros_like(positions)
    v[..., 1:, :] = (positions[..., 1:, :] - positions[..., :-1, :]) / dt
    if valid is not None:
        both = torch.zeros_like(valid)
        both[..., 1:] = valid[..., 1:] & valid[..., :-1]
        v = v * both.unsqueeze(-1).to(v.dtype)
    return v


def _t(x: np.ndarray | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype)
    return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)


@dataclasses.dataclass(frozen=True, eq=False)
class WindowBatch:
    """A batch of 20-frame windows with packed neighbours. Shapes use A agents, E edges, T = 20.

    Attributes:
        positions: ``[A, T, 2]`` float32, absolute positions in ``units`` (SDD: image pixels, box
            centres on a half-pixel grid; ETH/UCY: world metres or map pixels).
        valid: ``[A, T]`` bool, frame observed (all True for the loaders here: predicted agents
            are present in all 20 frames).
        units: ``"px"`` or ``"m"``.
        scene_names: name of every scene (video) the batch draws on, e.g. ``"coupa_0"``.
        scene_index: ``[A]`` int64 into ``scene_names``.
        window_id: ``[A]`` int64; agents with equal ids share a window (ids are unique across
            scenes within one batch).
        start_frame: ``[A]`` int64, source-file frame number of window frame 0 (-1 unknown).
        track_id: ``[A]`` int64, the source track / pedestrian id at frame 0 (-1 unknown).
        has_neighbours: ``[A]`` bool, neighbour information recovered for this agent (False: its
            window and frames are unknown, it has no edges and is alone in its window).
        neighbour_positions: ``[E, 2]`` float32, absolute, ``units``.
        neighbour_velocities: ``[E, 2]`` float32, ``units``/s, backward difference of the
            neighbour's own track inside the window (0 at frame 0 and where the track is absent
            at the previous frame), spec 1.5.
        neighbour_agent: ``[E]`` int64 agent row; ``neighbour_frame``: ``[E]`` int64 in 0..T-1.
        neighbour_is_predicted: ``[E]`` bool; ``neighbour_index``: ``[E]`` int64 agent row of a
            predicted neighbour, -1 for a context agent.
        neighbour_class: ``[E]`` int64 SDD class code (`SDD_CLASSES`), -1 unknown.
        goals_ynet: optional ``[K, A, 2]`` float32 precomputed goals (K = 20 Y-net goals for the
            NSP test set), absolute, ``units``.
        frame_step: source frame numbers between consecutive window frames (12 for SDD at 30 fps,
            10 for the Social-GAN files).
        dt: seconds between window frames (0.4).
    """

    positions: torch.Tensor
    valid: torch.Tensor
    units: str
    scene_names: tuple[str, ...]
    scene_index: torch.Tensor
    window_id: torch.Tensor
    start_frame: torch.Tensor
    track_id: torch.Tensor
    has_neighbours: torch.Tensor
    neighbour_positions: torch.Tensor
    neighbour_velocities: torch.Tensor
    neighbour_agent: torch.Tensor
    neighbour_frame: torch.Tensor
    neighbour_is_predicted: torch.Tensor
    neighbour_index: torch.Tensor
    neighbour_class: torch.Tensor
    goals_ynet: torch.Tensor | None = None
    frame_step: int = 12
    dt: float = DT

    def __post_init__(self) -> None:
        a, t = self.positions.shape[:2]
        if self.positions.shape != (a, t, 2):
            raise ValueError(f"positions must be [A, T, 2], got {tuple(self.positions.shape)}")
        for name in ("scene_index", "window_id", "start_frame", "track_id", "has_neighbours"):
            if getattr(self, name).shape != (a,):
                raise ValueError(f"{name} must be [A={a}], got {tuple(getattr(self, name).shape)}")
        e = self.neighbour_agent.shape[0]
        for name in ("neighbour_frame", "neighbour_is_predicted", "neighbour_index"):
            if getattr(self, name).shape != (e,):
                raise ValueError(f"{name} must be [E={e}]")
        if self.neighbour_positions.shape != (e, 2) or self.neighbour_velocities.shape != (e, 2):
            raise ValueError("neighbour_positions / neighbour_velocities must be [E, 2]")
        if self.goals_ynet is not None and self.goals_ynet.shape[1:] != (a, 2):
            raise ValueError(f"goals_ynet must be [K, A={a}, 2]")
        if self.units not in ("px", "m"):
            raise ValueError(f"units must be 'px' or 'm', got {self.units!r}")

    # ----------------------------------------------------------------- construction helpers
    @classmethod
    def from_numpy(
        cls,
        positions: np.ndarray,
        units: str,
        scene_names: Sequence[str],
        scene_index: np.ndarray,
        window_id: np.ndarray,
        start_frame: np.ndarray | None = None,
        track_id: np.ndarray | None = None,
        has_neighbours: np.ndarray | None = None,
        neighbours: dict[str, np.ndarray] | None = None,
        goals_ynet: np.ndarray | None = None,
        frame_step: int = 12,
        dt: float = DT,
    ) -> WindowBatch:
        """Build a batch from numpy arrays; ``neighbours`` holds the ``neighbour_*`` arrays
        (without the prefix: ``positions``, ``velocities``, ``agent``, ``frame``,
        ``is_predicted``, ``index``, ``class``) or None for no edges."""
        a, t = positions.shape[:2]
        nb = neighbours if neighbours is not None else empty_neighbours()
        minus = np.full(a, -1, dtype=np.int64)
        return cls(
            positions=_t(positions, torch.float32),
            valid=torch.ones(a, t, dtype=torch.bool),
            units=units,
            scene_names=tuple(scene_names),
            scene_index=_t(scene_index, torch.int64),
            window_id=_t(window_id, torch.int64),
            start_frame=_t(minus if start_frame is None else start_frame, torch.int64),
            track_id=_t(minus if track_id is None else track_id, torch.int64),
            has_neighbours=_t(
                np.zeros(a, bool) if has_neighbours is None else has_neighbours, torch.bool
            ),
            neighbour_positions=_t(nb["positions"].reshape(-1, 2), torch.float32),
            neighbour_velocities=_t(nb["velocities"].reshape(-1, 2), torch.float32),
            neighbour_agent=_t(nb["agent"], torch.int64),
            neighbour_frame=_t(nb["frame"], torch.int64),
            neighbour_is_predicted=_t(nb["is_predicted"], torch.bool),
            neighbour_index=_t(nb["index"], torch.int64),
            neighbour_class=_t(nb["class"], torch.int64),
            goals_ynet=None if goals_ynet is None else _t(goals_ynet, torch.float32),
            frame_step=frame_step,
            dt=dt,
        )

    # ----------------------------------------------------------------------- derived values
    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def num_edges(self) -> int:
        return int(self.neighbour_agent.shape[0])

    @property
    def num_windows(self) -> int:
        return int(torch.unique(self.window_id).numel())

    @property
    def goals_oracle(self) -> torch.Tensor:
        """``[A, 2]`` ground-truth goal: the position at the last frame (spec 1.1, p_T = p_19)."""
        return self.positions[:, -1]

    @property
    def velocities(self) -> torch.Tensor:
        """``[A, T, 2]`` backward-difference velocities of the agents, units/s (spec 1.5)."""
        return finite_difference_velocity(self.positions, self.dt, self.valid)

    @property
    def scenes(self) -> list[str]:
        """Scene name of every agent (``[A]`` strings)."""
        return [self.scene_names[i] for i in self.scene_index.tolist()]

    @property
    def neighbour_segment(self) -> torch.Tensor:
        """``[E]`` int64 ``agent * T + frame``: the (agent, frame) slot of every edge, for
        ``index_add`` / ``scatter`` style reductions."""
        return self.neighbour_agent * self.num_frames + self.neighbour_frame

    def neighbour_counts(self) -> torch.Tensor:
        """``[A, T]`` int64 number of neighbours of every agent at every frame."""
        counts = torch.bincount(self.neighbour_segment, minlength=self.num_agents * self.num_frames)
        return counts.view(self.num_agents, self.num_frames)

    def neighbour_states_from(self, agent_positions: torch.Tensor) -> torch.Tensor:
        """``[E, 2]`` neighbour positions with predicted neighbours read from ``agent_positions``.

        ``agent_positions`` is ``[A, T, 2]`` absolute (e.g. GT observed frames followed by a
        model's rollout); context neighbours keep their ground truth. This is the test-time
        candidate rule of spec 2.2.
        """
        idx = self.neighbour_index.clamp(min=0)
        sub = agent_positions[idx, self.neighbour_frame]
        return torch.where(self.neighbour_is_predicted.unsqueeze(-1), sub, self.neighbour_positions)

    # ---------------------------------------------------------------------------- subsetting
    def select(self, agents: torch.Tensor | np.ndarray | Sequence[int]) -> WindowBatch:
        """The sub-batch of the given agent rows (bool mask or indices), in the given order.

        Edges of dropped agents go; a predicted neighbour whose agent was dropped becomes a
        context neighbour (``is_predicted`` False, ``index`` -1) so nothing points outside.
        Scenes no longer used are removed from ``scene_names``.
        """
        if not isinstance(agents, torch.Tensor):
            agents = torch.as_tensor(np.asarray(agents))
        rows = agents
        if rows.dtype == torch.bool:
            rows = torch.nonzero(rows, as_tuple=False).flatten()
        rows = rows.to(torch.int64)
        remap = torch.full((self.num_agents,), -1, dtype=torch.int64)
        remap[rows] = torch.arange(rows.numel(), dtype=torch.int64)
        new_agent = remap[self.neighbour_agent]
        keep = new_agent >= 0
        new_agent = new_agent[keep]
        new_frame = self.neighbour_frame[keep]
        old_index = self.neighbour_index[keep]
        new_index = torch.where(old_index >= 0, remap[old_index.clamp(min=0)], old_index)
        is_pred = self.neighbour_is_predicted[keep] & (new_index >= 0)
        new_index = torch.where(is_pred, new_index, torch.full_like(new_index, -1))
        # Keep the (agent, frame, predicted-first) edge order for the new row order.
        order = _edge_order(new_agent, new_frame, is_pred, self.num_frames)
        used = torch.unique(self.scene_index[rows])
        scene_map = torch.full((len(self.scene_names),), -1, dtype=torch.int64)
        scene_map[used] = torch.arange(used.numel(), dtype=torch.int64)
        return dataclasses.replace(
            self,
            positions=self.positions[rows],
            valid=self.valid[rows],
            scene_names=tuple(self.scene_names[i] for i in used.tolist()),
            scene_index=scene_map[self.scene_index[rows]],
            window_id=self.window_id[rows],
            start_frame=self.start_frame[rows],
            track_id=self.track_id[rows],
            has_neighbours=self.has_neighbours[rows],
            neighbour_positions=self.neighbour_positions[keep][order],
            neighbour_velocities=self.neighbour_velocities[keep][order],
            neighbour_agent=new_agent[order],
            neighbour_frame=new_frame[order],
            neighbour_is_predicted=is_pred[order],
            neighbour_index=new_index[order],
            neighbour_class=self.neighbour_class[keep][order],
            goals_ynet=None if self.goals_ynet is None else self.goals_ynet[:, rows],
        )

    def select_scenes(self, names: Sequence[str]) -> WindowBatch:
        """Agents of the named scenes only (whole windows, so no interaction is lost)."""
        wanted = [i for i, n in enumerate(self.scene_names) if n in set(names)]
        mask = torch.isin(self.scene_index, torch.as_tensor(wanted, dtype=torch.int64))
        return self.select(mask)

    def per_scene(self) -> Iterator[tuple[str, WindowBatch]]:
        """``(scene name, batch of that scene)`` in ``scene_names`` order: one video = one
        training batch, as in the reference training loops (spec 1.4, "Batches")."""
        for i, name in enumerate(self.scene_names):
            mask = self.scene_index == i
            if bool(mask.any()):
                yield name, self.select(mask)

    def to(self, device: torch.device | str) -> WindowBatch:
        """A copy with every tensor on ``device``."""
        changes = {
            f.name: getattr(self, f.name).to(device)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return dataclasses.replace(self, **changes)

    @staticmethod
    def concat(batches: Sequence[WindowBatch]) -> WindowBatch:
        """Concatenate batches of the same units; window ids are renumbered to stay disjoint,
        scenes with equal names are merged."""
        if not batches:
            raise ValueError("concat needs at least one batch")
        units = {b.units for b in batches}
        steps = {b.frame_step for b in batches}
        if len(units) != 1 or len(steps) != 1:
            raise ValueError(f"cannot concat batches with units {units} / frame steps {steps}")
        has_goals = {b.goals_ynet is not None for b in batches}
        if len(has_goals) != 1:
            raise ValueError("cannot concat batches with and without goals_ynet")
        names: list[str] = []
        for b in batches:
            names.extend(n for n in b.scene_names if n not in names)
        parts: dict[str, list[torch.Tensor]] = {f.name: [] for f in dataclasses.fields(batches[0])}
        agent_offset = 0
        window_offset = 0
        for b in batches:
            smap = torch.as_tensor([names.index(n) for n in b.scene_names], dtype=torch.int64)
            _, wid = torch.unique(b.window_id, return_inverse=True)
            parts["positions"].append(b.positions)
            parts["valid"].append(b.valid)
            parts["scene_index"].append(smap[b.scene_index] if b.num_agents else b.scene_index)
            parts["window_id"].append(wid + window_offset)
            parts["start_frame"].append(b.start_frame)
            parts["track_id"].append(b.track_id)
            parts["has_neighbours"].append(b.has_neighbours)
            parts["neighbour_positions"].append(b.neighbour_positions)
            parts["neighbour_velocities"].append(b.neighbour_velocities)
            parts["neighbour_agent"].append(b.neighbour_agent + agent_offset)
            parts["neighbour_frame"].append(b.neighbour_frame)
            parts["neighbour_is_predicted"].append(b.neighbour_is_predicted)
            parts["neighbour_index"].append(
                torch.where(b.neighbour_index >= 0, b.neighbour_index + agent_offset, -1)
            )
            parts["neighbour_class"].append(b.neighbour_class)
            if b.goals_ynet is not None:
                parts["goals_ynet"].append(b.goals_ynet)
            agent_offset += b.num_agents
            window_offset += int(wid.max()) + 1 if b.num_agents else 0
        cat = {k: torch.cat(v) for k, v in parts.items() if v and k != "goals_ynet"}
        goals = torch.cat(parts["goals_ynet"], dim=1) if parts["goals_ynet"] else None
        return WindowBatch(
            **cat,
            units=batches[0].units,
            scene_names=tuple(names),
            goals_ynet=goals,
            frame_step=batches[0].frame_step,
            dt=batches[0].dt,
        )


def _edge_order(
    agent: torch.Tensor, frame: torch.Tensor, is_pred: torch.Tensor, num_frames: int
) -> torch.Tensor:
    """Stable permutation sorting edges by (agent, frame, predicted first)."""
    key = (agent * num_frames + frame) * 2 + (~is_pred).to(torch.int64)
    return torch.sort(key, stable=True).indices


def empty_neighbours() -> dict[str, np.ndarray]:
    """Neighbour arrays with zero edges (the ``neighbours`` argument of `from_numpy`)."""
    return {
        "positions": np.zeros((0, 2), np.float64),
        "velocities": np.zeros((0, 2), np.float64),
        "agent": np.zeros(0, np.int64),
        "frame": np.zeros(0, np.int64),
        "is_predicted": np.zeros(0, bool),
        "index": np.zeros(0, np.int64),
        "class": np.zeros(0, np.int64),
    }


@dataclasses.dataclass(frozen=True)
class TranslatedWindows:
    """A batch expressed in every agent's own frame (spec 1.5): ``p~ = p - p_0(agent)``.

    Attributes:
        origin: ``[A, 2]`` each agent's frame-0 position (add it back for the environment force).
        positions: ``[A, T, 2]`` translated agent positions.
        neighbour_positions: ``[E, 2]`` shifted by the origin of the agent that owns the edge
            (``neighbour_agent``), not the neighbour's own origin.
        goals_oracle: ``[A, 2]`` translated GT goal.
        goals_ynet: ``[K, A, 2]`` translated precomputed goals, or None.
    """

    origin: torch.Tensor
    positions: torch.Tensor
    neighbour_positions: torch.Tensor
    goals_oracle: torch.Tensor
    goals_ynet: torch.Tensor | None


def translate_to_origin(
    batch: WindowBatch, neighbour_positions: torch.Tensor | None = None
) -> TranslatedWindows:
    """Shift everything of agent ``i`` by its frame-0 position (spec 1.5).

    Velocities are unchanged by a translation, so they are not repeated here. Pass
    ``neighbour_positions`` (``[E, 2]`` absolute, e.g. from `WindowBatch.neighbour_states_from`)
    to translate substituted neighbours instead of the ground truth.
    """
    origin = batch.positions[:, 0]
    nb = batch.neighbour_positions if neighbour_positions is None else neighbour_positions
    return TranslatedWindows(
        origin=origin,
        positions=batch.positions - origin[:, None],
        neighbour_positions=nb - origin[batch.neighbour_agent],
        goals_oracle=batch.goals_oracle - origin,
        goals_ynet=None if batch.goals_ynet is None else batch.goals_ynet - origin[None],
    )
