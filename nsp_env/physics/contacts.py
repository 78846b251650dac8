"""Disc contacts between agents, found by pymunk, with the paper's collision-rate bookkeeping.

NSP-SFM models each pedestrian as a disc of radius ``r``. A pair ``(a, b)`` collides over an
evaluation window if ``min_t ||p_a(t) - p_b(t)|| < 2 r``, and the collision rate is

    R_col = M / (N (N - 1) / 2),

with ``M`` the number of distinct colliding pairs among the ``N`` agents considered.

* :class:`ContactDetector` keeps one :class:`pymunk.Space` per environment with one circle per
  agent slot. ``detect`` (SENSE) uses pymunk's broadphase and narrowphase to list overlapping
  discs; ``resolve`` (RESOLVE) lets pymunk's contact solver push overlapping discs apart.
* :class:`ContactLedger` remembers each colliding pair once per window and per environment and
  turns the count into ``R_col``.
* :func:`brute_force_contacts` is the O(N^2) reference with the same output format.

Exactness: pymunk only proposes candidate pairs (its circles are inflated by
``CANDIDATE_MARGIN_PX`` so that rounding can never drop a true pair); the final predicate
``d^2 < (r_i + r_j)^2`` is then evaluated in float64 with the very same operations as the
brute force, so both return bit-identical results. Touching discs (distance exactly
``r_i + r_j``) are not in contact.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np
import pymunk
import pymunk.batch as pmb
import torch

__all__ = [
    "CANDIDATE_MARGIN_PX",
    "ContactDetector",
    "ContactLedger",
    "ContactMode",
    "brute_force_contacts",
]

#: pymunk circles are this much larger than the agents' discs, so pymunk's candidate set is a
#: strict superset of the exact contacts whatever its float rounding; torch filters afterwards.
CANDIDATE_MARGIN_PX = 1e-3

# Dead agents are parked on a line far from any plausible scene (pymunk then never pairs them
# with live agents, and parked bodies never move, so the broadphase tree is not rebuilt for them).
_PARK_ORIGIN_PX = -1.0e8

_BODY_FIELDS = pmb.BodyFields.POSITION | pmb.BodyFields.VELOCITY
_ARBITER_FIELDS = pmb.ArbiterFields.BODY_A_ID | pmb.ArbiterFields.BODY_B_ID


class ContactMode(str, Enum):
    """SENSE: only report overlaps. RESOLVE: pymunk also enforces non-penetration."""

    SENSE = "sense"
    RESOLVE = "resolve"


# --------------------------------------------------------------------------------------------
# validation helpers


def _shape_str(shape: Sequence[int]) -> str:
    return "[" + ", ".join(str(int(s)) for s in shape) + "]"


def _check_points(name: str, x: torch.Tensor, b: int | None, n: int | None) -> None:
    """Raise ValueError unless ``x`` is a float tensor [B, N, 2] (B, N checked when given)."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    want = f"[{'B' if b is None else b}, {'N' if n is None else n}, 2]"
    ok = (
        x.dim() == 3
        and x.shape[2] == 2
        and (b is None or x.shape[0] == b)
        and (n is None or x.shape[1] == n)
    )
    if not ok:
        named = "[B, N, 2] = " + want if b is not None or n is not None else want
        raise ValueError(f"{name} must be {named}, got {_shape_str(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {x.dtype}")


def _check_alive(alive: torch.Tensor, b: int, n: int) -> None:
    if not isinstance(alive, torch.Tensor):
        raise ValueError(f"alive must be a torch.Tensor, got {type(alive).__name__}")
    if alive.shape != (b, n):
        raise ValueError(f"alive must be [B, N] = [{b}, {n}], got {_shape_str(alive.shape)}")
    if alive.dtype != torch.bool:
        raise ValueError(f"alive must be a bool tensor, got {alive.dtype}")


def _radii_tensor(radius_px: float | np.ndarray | torch.Tensor, b: int, n: int) -> torch.Tensor:
    """Broadcast a scalar, [N] or [B, N] radius to a float64 CPU tensor [B, N] (all > 0)."""
    if isinstance(radius_px, torch.Tensor):
        r = radius_px.detach().to("cpu", torch.float64)
    else:
        r = torch.from_numpy(np.array(radius_px, dtype=np.float64))
    if r.dim() == 0:
        r = r.expand(b, n)
    elif r.dim() == 1 and r.shape[0] == n:
        r = r.unsqueeze(0).expand(b, n)
    elif r.shape != (b, n):
        raise ValueError(
            f"radius_px must be a scalar, [N] = [{n}] or [B, N] = [{b}, {n}], "
            f"got {_shape_str(r.shape)}"
        )
    if not bool(torch.isfinite(r).all()) or not bool((r > 0).all()):
        raise ValueError("radius_px must be finite and > 0")
    return r.contiguous()


#: SENSE detection tests all pairs directly (no pymunk broadphase) up to this many agents per
#: environment: B x N (N - 1) / 2 float64 tests cost less than B pymunk steps there.
DENSE_MAX_AGENTS = 48


def _exact_filter(
    pos64: np.ndarray,
    radii64: np.ndarray,
    alive: np.ndarray,
    b: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
) -> np.ndarray:
    """Mask of candidates (b, i, j) that are alive and strictly overlap: d^2 < (r_i + r_j)^2.

    Same float64 operations in the same order as :func:`brute_force_contacts` (IEEE-754 makes
    each one correctly rounded in numpy and torch alike), so both agree bit for bit, including
    at the touching boundary. numpy, not torch: for the few hundred candidates of a step its
    per-call overhead is ~10x lower.
    """
    dx = pos64[b, i, 0] - pos64[b, j, 0]
    dy = pos64[b, i, 1] - pos64[b, j, 1]
    d2 = dx * dx + dy * dy
    rr = radii64[b, i] + radii64[b, j]
    return (d2 < rr * rr) & alive[b, i] & alive[b, j]


def _rows(b: np.ndarray, i: np.ndarray, j: np.ndarray, n: int) -> torch.Tensor:
    """Stack (b, i, j) into an int64 [P, 3] tensor sorted lexicographically."""
    key = np.sort((b * n + i) * n + j)
    return torch.from_numpy(np.stack((key // (n * n), (key // n) % n, key % n), axis=1))


# --------------------------------------------------------------------------------------------
# reference


def brute_force_contacts(
    positions: torch.Tensor,
    alive: torch.Tensor,
    radius_px: float | np.ndarray | torch.Tensor,
) -> torch.Tensor:
    """O(N^2) reference: int64 [P, 3] rows (b, i, j), i < j, sorted, alive pairs with
    distance < r_i + r_j (the per-step event behind the paper's R_col)."""
    _check_points("positions", positions, None, None)
    bsz, n = positions.shape[0], positions.shape[1]
    _check_alive(alive, bsz, n)
    radii = _radii_tensor(radius_px, bsz, n)
    pos = positions.detach().to("cpu", torch.float64)
    alive_c = alive.detach().cpu()
    # Same arithmetic as _exact_filter: dx = x_i - x_j, d2 = dx*dx + dy*dy, rr = r_i + r_j.
    dx = pos[:, :, None, 0] - pos[:, None, :, 0]
    dy = pos[:, :, None, 1] - pos[:, None, :, 1]
    d2 = dx * dx + dy * dy
    rr = radii[:, :, None] + radii[:, None, :]
    hit = (d2 < rr * rr) & alive_c[:, :, None] & alive_c[:, None, :]
    hit = torch.triu(hit, diagonal=1)
    idx = hit.nonzero()  # row-major order == lexicographic (b, i, j)
    return idx.to(torch.int64).to(positions.device)


# --------------------------------------------------------------------------------------------
# detector


class ContactDetector:
    """One pymunk Space per environment, one circle per agent slot.

    SENSE mode uses kinematic bodies: pymunk never solves kinematic-kinematic contacts, so a
    ``step`` is pure collision detection. RESOLVE mode uses dynamic bodies (mass 1, no
    rotation, no friction, no restitution) so pymunk's solver enforces non-penetration.

    Pairs are read with ``pymunk.batch.get_space_arbiters`` (one C call per env, 2-3.5x faster
    than a Python collision callback for N >= 100, see benchmarks/bench_contacts.py) and mapped
    back to slots through a sorted body-id table. The space keeps arbiters for
    ``collision_persistence = 1`` step only, so the cached arbiters after a step are exactly the
    pairs overlapping in that step. Dead agents are parked far away (and filtered again).
    """

    def __init__(
        self,
        n_envs: int,
        n_agents: int,
        radius_px: float | np.ndarray,
        mode: ContactMode | str = "sense",
        *,
        iterations: int = 10,
        slop_px: float = 0.1,
        correction: float = 1.0,
    ) -> None:
        """``iterations`` (solver passes), ``slop_px`` (pymunk's tolerated overlap) and
        ``correction`` (share of the overlap undone in one ``resolve`` step, 0 < c <= 1) tune
        RESOLVE mode only."""
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if int(n_agents) < 0:
            raise ValueError(f"n_agents must be >= 0, got {n_agents}")
        try:
            self.mode = ContactMode(mode)
        except ValueError:
            raise ValueError(f"mode must be 'sense' or 'resolve', got {mode!r}") from None
        if not slop_px >= 0.0:
            raise ValueError(f"slop_px must be >= 0, got {slop_px}")
        if not 0.0 < correction <= 1.0:
            raise ValueError(f"correction must be in (0, 1], got {correction}")
        self.n_envs = int(n_envs)
        self.n_agents = int(n_agents)
        self.radius_px = _radii_tensor(radius_px, self.n_envs, self.n_agents)  # float64 [B, N]
        self.correction = float(correction)
        b, n = self.n_envs, self.n_agents
        # pymunk radius pad: the candidate margin, plus in RESOLVE half the slop, because pymunk
        # lets shapes rest overlapping by `slop`; padding makes resting discs sit at a distance
        # >= r_i + r_j, i.e. *not* in contact under the paper's strict `<`.
        self._pad = CANDIDATE_MARGIN_PX
        if self.mode is ContactMode.RESOLVE:
            self._pad += 0.5 * float(slop_px)

        # Parking slots for dead agents: one per agent slot, far apart enough never to overlap.
        spacing = 4.0 * (float(self.radius_px.max()) + self._pad) + 1.0 if n else 1.0
        park = torch.full((n, 2), _PARK_ORIGIN_PX, dtype=torch.float64)
        park[:, 0] += torch.arange(n, dtype=torch.float64) * spacing
        self._park_np = park.numpy()
        self._radius_np = self.radius_px.numpy()

        self._layout = pmb.get_body_layout(_BODY_FIELDS)
        assert self._layout.float_stride == 4  # records are [x, y, vx, vy]
        pos_off = self._layout[pmb.BodyFields.POSITION][0]
        vel_off = self._layout[pmb.BodyFields.VELOCITY][0]
        self._pos_cols = slice(pos_off, pos_off + 2)
        self._vel_cols = slice(vel_off, vel_off + 2)

        self.spaces: list[pymunk.Space] = []
        self._records: list[np.ndarray] = []  # per env [N, 4] float64, native body order
        self._in_buf: list[pmb.Buffer] = []
        self._out_buf = pmb.Buffer()
        self._native_slot = np.empty((b, n), dtype=np.int64)  # native record k -> agent slot
        self._sorted_ids = np.empty((b, n), dtype=np.uintp)  # body ids, sorted
        self._sorted_slot = np.empty((b, n), dtype=np.int64)  # agent slot of each sorted id
        for e in range(b):
            space = pymunk.Space()
            space.collision_persistence = 1
            space.collision_bias = 1.0  # no position correction unless resolve() asks for it
            space.iterations = int(iterations)
            space.collision_slop = float(slop_px)
            ids = np.empty(n, dtype=np.uintp)
            for k in range(n):  # construction only; the hot path is batched
                if self.mode is ContactMode.SENSE:
                    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                else:
                    body = pymunk.Body(mass=1.0, moment=float("inf"))
                body.position = tuple(park[k].tolist())
                shape = pymunk.Circle(body, float(self.radius_px[e, k]) + self._pad)
                shape.friction = 0.0
                shape.elasticity = 0.0
                space.add(body, shape)
                ids[k] = body.id
            # Batch records follow pymunk's native body order; map it back to agent slots.
            probe = pmb.Buffer()
            pmb.get_space_bodies(space, pmb.BodyFields.BODY_ID, probe)
            native_ids = np.frombuffer(probe.int_buf(), dtype=np.uintp)
            order = np.argsort(ids)
            self._sorted_ids[e] = ids[order]
            self._sorted_slot[e] = order
            self._native_slot[e] = self._slots_of(e, native_ids)
            rec = np.zeros((n, 4), dtype=np.float64)
            buf = pmb.Buffer()
            buf.set_float_buf(rec.reshape(-1))  # shared storage: edit rec, then set_space_bodies
            self.spaces.append(space)
            self._records.append(rec)
            self._in_buf.append(buf)
        self._identity_order = bool(
            (self._native_slot == np.arange(n, dtype=np.int64)[None, :]).all()
        )

    # ----------------------------------------------------------------------------- pickling

    def __getstate__(self) -> dict:
        """Plain data for pickle / ``copy.deepcopy``: pymunk Spaces and ``pymunk.batch``
        buffers hold C pointers, so only the constructor arguments and every body's
        (x, y, vx, vy) in slot order are stored; `__setstate__` rebuilds the spaces.

        ``detect`` and ``resolve`` load every body's position and velocity before each pymunk
        step, and SENSE-mode bodies are kinematic (no impulses), so in SENSE mode (the default)
        a restored detector continues bit for bit. In RESOLVE mode pymunk's solver warm-starts
        from the previous step's cached impulses, which are not carried over (pymunk's own
        Space pickling restores them, but not in the same order, which is not exact either), so
        after a restore RESOLVE results agree only to the solver's tolerance (~1e-2 px).
        """
        space = self.spaces[0]
        return {
            "version": 1,
            "n_envs": self.n_envs,
            "n_agents": self.n_agents,
            "radius_px": self.radius_px.clone(),
            "mode": self.mode.value,
            "iterations": int(space.iterations),
            "slop_px": float(space.collision_slop),
            "correction": self.correction,
            "bodies": np.stack([self._read_bodies(e) for e in range(self.n_envs)]),
        }

    def __setstate__(self, state: dict) -> None:
        """Rebuild the spaces (`__init__`) and put every body back where it was."""
        self.__init__(
            state["n_envs"],
            state["n_agents"],
            state["radius_px"],
            state["mode"],
            iterations=state["iterations"],
            slop_px=state["slop_px"],
            correction=state["correction"],
        )
        bodies = np.asarray(state["bodies"], dtype=np.float64)
        for e in range(self.n_envs):
            self._load(e, bodies[e, :, 0:2], bodies[e, :, 2:4])

    # ----------------------------------------------------------------------------- internals

    def _slots_of(self, e: int, ids: np.ndarray) -> np.ndarray:
        """Agent slots of pymunk body ids of env ``e`` (vectorised id -> slot lookup)."""
        return self._sorted_slot[e][np.searchsorted(self._sorted_ids[e], ids)]

    def _prepare(
        self, positions: torch.Tensor, alive: torch.Tensor
    ) -> tuple[np.ndarray, np.ndarray]:
        """(float64 [B, N, 2] positions with dead agents moved to their parking slots,
        alive [B, N]) as numpy arrays."""
        pos = positions.detach().to("cpu", torch.float64).numpy()
        alive_np = alive.detach().cpu().numpy()
        pos = np.where(alive_np[..., None], pos, self._park_np[None])
        if not np.isfinite(pos).all():
            raise ValueError("positions of alive agents must be finite")
        return pos, alive_np

    def _load(self, e: int, pos: np.ndarray, vel: np.ndarray | None) -> None:
        """Write positions / velocities [N, 2] (slot order) into env ``e``'s bodies."""
        rec = self._records[e]
        if self._identity_order:
            rec[:, self._pos_cols] = pos
            rec[:, self._vel_cols] = 0.0 if vel is None else vel
        else:
            slot = self._native_slot[e]
            rec[:, self._pos_cols] = pos[slot]
            rec[:, self._vel_cols] = 0.0 if vel is None else vel[slot]
        pmb.set_space_bodies(self.spaces[e], _BODY_FIELDS, self._in_buf[e])

    def _read_bodies(self, e: int) -> np.ndarray:
        """[N, 4] records (x, y, vx, vy) of env ``e`` in slot order."""
        self._out_buf.clear()
        pmb.get_space_bodies(self.spaces[e], _BODY_FIELDS, self._out_buf)
        rec = np.frombuffer(self._out_buf.float_buf(), dtype=np.float64).reshape(-1, 4)
        out = np.empty_like(rec)
        out[self._native_slot[e]] = rec
        return out

    def _candidates(self, e: int) -> np.ndarray:
        """[K, 2] agent slots (i < j) of the arbiters pymunk holds for env ``e``."""
        self._out_buf.clear()
        pmb.get_space_arbiters(self.spaces[e], _ARBITER_FIELDS, self._out_buf)
        ids = np.frombuffer(self._out_buf.int_buf(), dtype=np.uintp).reshape(-1, 2)
        slots = self._slots_of(e, ids)
        return np.sort(slots, axis=1)

    def _finish(
        self, cands: list[np.ndarray], pos64: np.ndarray, alive: np.ndarray
    ) -> torch.Tensor:
        """Exact-filter per-env candidate slot pairs and return sorted (b, i, j) rows."""
        counts = [len(c) for c in cands]
        if sum(counts) == 0:
            return torch.empty((0, 3), dtype=torch.int64)
        ij = np.concatenate(cands)
        b = np.repeat(np.arange(self.n_envs, dtype=np.int64), counts)
        i, j = ij[:, 0], ij[:, 1]
        keep = _exact_filter(pos64, self._radius_np, alive, b, i, j)
        return _rows(b[keep], i[keep], j[keep], self.n_agents)

    # ----------------------------------------------------------------------------- public API

    def detect(self, positions: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """positions [B, N, 2] float (px), alive [B, N] bool -> contact pairs as int64 [P, 3]
        rows (b, i, j) with i < j, sorted, for pairs of alive agents whose discs overlap
        (distance < r_i + r_j). Works in both modes; it does not move anything."""
        b, n = self.n_envs, self.n_agents
        _check_points("positions", positions, b, n)
        _check_alive(alive, b, n)
        pos64, alive_np = self._prepare(positions, alive)
        if n <= DENSE_MAX_AGENTS:
            return self._detect_dense(pos64, alive_np).to(positions.device)
        cands = []
        for e in range(b):
            # Zero velocities and collision_bias = 1 (no bias impulses): the step moves nothing,
            # it only runs the broadphase + narrowphase at the loaded positions.
            self._load(e, pos64[e], None)
            self.spaces[e].step(1.0)
            cands.append(self._candidates(e))
        return self._finish(cands, pos64, alive_np).to(positions.device)

    def _detect_dense(self, pos64: np.ndarray, alive: np.ndarray) -> torch.Tensor:
        """All N (N - 1) / 2 pairs of every environment through `_exact_filter`: for small
        crowds this is faster than B pymunk broadphase steps and gives the same pairs (the
        exact filter decides either way; pymunk only proposes candidates)."""
        b, n = self.n_envs, self.n_agents
        i, j = np.triu_indices(n, k=1)
        env = np.repeat(np.arange(b, dtype=np.int64), len(i))
        i, j = np.tile(i, b), np.tile(j, b)
        keep = _exact_filter(pos64, self._radius_np, alive, env, i, j)
        return _rows(env[keep], i[keep], j[keep], n)

    def resolve(
        self,
        positions_old: torch.Tensor,
        positions_new: torch.Tensor,
        velocities_new: torch.Tensor,
        alive: torch.Tensor,
        dt: float,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """RESOLVE mode: pymunk enforces non-penetration.

        Bodies start at ``positions_old`` with ``velocities_new`` and pymunk steps ``dt``
        (inelastic, frictionless contacts). pymunk's circles are padded by ``slop_px / 2``, so
        once the solver has converged the discs rest at distance >= r_i + r_j (no overlap).
        ``positions_new`` is the caller's own unconstrained result (normally
        ``positions_old + dt * velocities_new``); only pymunk's correction is added to it, so
        free and dead agents come back exactly at ``positions_new`` / ``velocities_new``.

        Returns (positions [B, N, 2], velocities [B, N, 2], contact pairs [P, 3]); the pairs
        are the alive pairs whose discs overlapped at the unconstrained positions, i.e. the
        collisions pymunk had to resolve (same format as :meth:`detect`).
        """
        if self.mode is not ContactMode.RESOLVE:
            raise ValueError("resolve() needs a detector built with mode='resolve'")
        b, n = self.n_envs, self.n_agents
        _check_points("positions_old", positions_old, b, n)
        _check_points("positions_new", positions_new, b, n)
        _check_points("velocities_new", velocities_new, b, n)
        _check_alive(alive, b, n)
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        p_old, alive_np = self._prepare(positions_old, alive)
        v_new = velocities_new.detach().to("cpu", torch.float64).numpy()
        v_new = np.where(alive_np[..., None], v_new, 0.0)  # parked bodies stay put
        if not np.isfinite(v_new).all():
            raise ValueError("velocities of alive agents must be finite")
        # biasCoef = 1 - collision_bias ** dt is the share of overlap pymunk corrects per step.
        bias_full = (1.0 - self.correction) ** (1.0 / dt)
        pc, vc = self._pos_cols, self._vel_cols

        p_pred = np.empty((b, n, 2))
        shift = np.empty((b, n, 2))
        v_out = np.empty((b, n, 2))
        cands = []
        for e in range(b):
            space = self.spaces[e]
            # Step A: p_pred = p_old + dt v; contacts are found at p_pred and the solver makes
            # the velocities non-approaching and stores the overlap correction as bias velocity.
            self._load(e, p_old[e], v_new[e])
            space.collision_bias = bias_full
            space.step(dt)
            cands.append(self._candidates(e))
            rec = self._read_bodies(e)
            p_pred[e], v_out[e] = rec[:, pc], rec[:, vc]
            # Step B: zero velocity, so moving by dt * (v + v_bias) applies only the correction.
            # Run with no bias (collision_bias = 1) so no bias velocity is left for later steps.
            self._load(e, p_pred[e], None)
            space.collision_bias = 1.0
            space.step(dt)
            shift[e] = self._read_bodies(e)[:, pc] - p_pred[e]

        pairs = self._finish(cands, p_pred, alive_np)
        live = torch.from_numpy(alive_np)[..., None]
        # Dead (and free) agents get exactly zero shift and keep the caller's values.
        shift_t = torch.from_numpy(np.where(alive_np[..., None], shift, 0.0))
        pos_out = positions_new + shift_t.to(positions_new.device, positions_new.dtype)
        vel_t = torch.from_numpy(v_out).to(velocities_new.device, velocities_new.dtype)
        vel_out = torch.where(live.to(velocities_new.device), vel_t, velocities_new)
        return pos_out, vel_out, pairs.to(positions_new.device)


# --------------------------------------------------------------------------------------------
# ledger


class ContactLedger:
    """Records each colliding pair once per window, per environment (the M of R_col).

    Storage: a sorted, duplicate-free int64 tensor of keys ``(b * N + i) * N + j`` (i < j).
    Memory is O(M) rather than O(B N^2) — collisions are rare, so M stays tiny even for large
    crowds — and ``record`` is one ``torch.unique`` over the old keys plus the new ones.
    """

    def __init__(self, n_envs: int, n_agents: int, device: torch.device | str = "cpu") -> None:
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if int(n_agents) < 0:
            raise ValueError(f"n_agents must be >= 0, got {n_agents}")
        self.n_envs = int(n_envs)
        self.n_agents = int(n_agents)
        self.device = torch.device(device)
        self._keys = torch.empty(0, dtype=torch.int64, device=self.device)

    def reset(self, env_mask: torch.Tensor | None = None) -> None:
        """Start a new window for all envs, or for those where ``env_mask`` [B] is True."""
        if env_mask is None:
            self._keys = self._keys[:0]
            return
        if not isinstance(env_mask, torch.Tensor) or env_mask.shape != (self.n_envs,):
            got = _shape_str(env_mask.shape) if isinstance(env_mask, torch.Tensor) else env_mask
            raise ValueError(f"env_mask must be a bool tensor [B] = [{self.n_envs}], got {got}")
        env_mask = env_mask.to(self.device, torch.bool)
        nn = self.n_agents * self.n_agents
        self._keys = self._keys[~env_mask[self._keys // nn]] if nn else self._keys

    def record(self, pairs: torch.Tensor) -> None:
        """Add pairs [P, 3] (b, i, j); (i, j) order does not matter, repeats are counted once."""
        if not isinstance(pairs, torch.Tensor) or pairs.dim() != 2 or pairs.shape[1] != 3:
            got = _shape_str(pairs.shape) if isinstance(pairs, torch.Tensor) else type(pairs)
            raise ValueError(f"pairs must be an integer tensor [P, 3] = (b, i, j), got {got}")
        if pairs.is_floating_point() or pairs.dtype == torch.bool:
            raise ValueError(f"pairs must be an integer tensor, got {pairs.dtype}")
        if pairs.shape[0] == 0:
            return
        p = pairs.to(self.device, torch.int64)
        b, i, j = p[:, 0], torch.minimum(p[:, 1], p[:, 2]), torch.maximum(p[:, 1], p[:, 2])
        n = self.n_agents
        if bool(((b < 0) | (b >= self.n_envs) | (i < 0) | (j >= n) | (i == j)).any()):
            raise ValueError(f"pairs must have 0 <= b < {self.n_envs}, 0 <= i, j < {n} and i != j")
        keys = (b * n + i) * n + j
        self._keys = torch.unique(torch.cat((self._keys, keys)))  # sorted and unique

    @property
    def pairs(self) -> torch.Tensor:
        """Recorded pairs as sorted int64 [M_total, 3] rows (b, i, j), i < j."""
        n = self.n_agents
        k = self._keys
        return torch.stack((k // (n * n), (k // n) % n, k % n), dim=1)

    @property
    def pair_counts(self) -> torch.Tensor:
        """[B] number of distinct colliding pairs M in the current window."""
        nn = self.n_agents * self.n_agents
        if nn == 0:
            return torch.zeros(self.n_envs, dtype=torch.int64, device=self.device)
        return torch.bincount(self._keys // nn, minlength=self.n_envs)

    def collision_rate(self, n_considered: torch.Tensor | int) -> torch.Tensor:
        """[B] R_col = M / (N (N - 1) / 2) with N = ``n_considered`` (int or [B]); 0 when N < 2."""
        nc = torch.as_tensor(n_considered, device=self.device)
        if nc.is_floating_point() or nc.dtype == torch.bool:
            raise ValueError(f"n_considered must be an integer or integer tensor, got {nc.dtype}")
        if nc.dim() == 0:
            nc = nc.expand(self.n_envs)
        elif nc.shape != (self.n_envs,):
            raise ValueError(
                f"n_considered must be an int or [B] = [{self.n_envs}], got {_shape_str(nc.shape)}"
            )
        nc = nc.to(torch.float64)
        n_pairs = nc * (nc - 1.0) / 2.0
        m = self.pair_counts.to(torch.float64)
        rate = torch.where(n_pairs > 0, m / n_pairs.clamp_min(1.0), torch.zeros_like(m))
        return rate.to(torch.get_default_dtype())

    def colliding_agents(self) -> torch.Tensor:
        """[B, N] bool: the agent was part of any pair recorded in the current window."""
        out = torch.zeros(self.n_envs * self.n_agents, dtype=torch.bool, device=self.device)
        p = self.pairs
        if p.shape[0]:
            out[p[:, 0] * self.n_agents + p[:, 1]] = True
            out[p[:, 0] * self.n_agents + p[:, 2]] = True
        return out.view(self.n_envs, self.n_agents)
