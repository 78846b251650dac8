"""Per-frame agent tables, window building and packed neighbour construction (spec 1.4, 2.2).

An `AgentTable` lists every annotated agent row of one video on the model's 2.5 fps time grid:
``time`` is the step index (SDD: ``frame // 12``; Social-GAN: the rank of the frame among the
file's frames, the Social-GAN convention), ``xy`` the position. From it:

* `windows_from_table` finds 20-step windows and the tracks present at all of their steps (the
  predicted agents);
* `build_neighbours` lists, for every predicted agent and window frame, the other predicted agents
  of its window and every other row of the table at that time (context agents), packed as in
  `nsp_env.datasets.windows`;
* `match_windows` recovers the frame numbers of windows that come without them (the NSP pickles)
  by hashing half-pixel positions.

Everything is vectorised with sorted int64 keys and ``np.searchsorted``: no Python loop runs over
rows, agents or edges.
"""

from __future__ import annotations

import bisect
import dataclasses

import numpy as np

from nsp_env.datasets.windows import DT, PEDESTRIAN, WINDOW_LEN

# Half-pixel position keys: rint(2 * coordinate) + _OFF fits in 22 bits for |coordinate| < 1e6 px.
_BITS = 22
_OFF = 1 << (_BITS - 1)
_GRID_TOL = 1e-3  # px; a coordinate within this of the half-pixel grid counts as on it


def position_key(xy: np.ndarray) -> np.ndarray:
    """int64 key of the half-pixel cell of each ``[..., 2]`` pixel position."""
    q = np.rint(np.asarray(xy, dtype=np.float64) * 2.0).astype(np.int64) + _OFF
    return (q[..., 0] << _BITS) | q[..., 1]


def time_position_key(time: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """int64 key of (time step, half-pixel cell); time steps must be < 2**19."""
    return (np.asarray(time, dtype=np.int64) << (2 * _BITS)) | position_key(xy)


def on_half_pixel_grid(xy: np.ndarray, tol: float = _GRID_TOL) -> np.ndarray:
    """``[...]`` bool: both coordinates are multiples of 0.5 px (box centres), within ``tol``."""
    xy2 = np.asarray(xy, dtype=np.float64) * 2.0
    return (np.abs(xy2 - np.rint(xy2)) <= 2.0 * tol).all(axis=-1)


def _lookup(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Index of every key in ``sorted_keys`` (unique, ascending), -1 when absent."""
    if sorted_keys.size == 0:
        return np.full(keys.shape, -1, dtype=np.int64)
    i = np.searchsorted(sorted_keys, keys)
    i_c = np.minimum(i, sorted_keys.size - 1)
    return np.where(sorted_keys[i_c] == keys, i_c, -1)


def _ragged_arange(counts: np.ndarray) -> np.ndarray:
    """``concatenate([arange(c) for c in counts])`` without the loop."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(starts, counts)


@dataclasses.dataclass(frozen=True, eq=False)
class AgentTable:
    """All annotated rows of one video on the 2.5 fps grid, sorted by ``(track, time)``.

    Attributes:
        video: scene/video name, e.g. ``"gates_2"`` or ``"crowds_zara01_train"``.
        time: ``[R]`` int64 step index (0.4 s per step).
        frame: ``[R]`` int64 source frame number.
        track: ``[R]`` int64 track / pedestrian id.
        xy: ``[R, 2]`` float64 position in ``units``.
        label: ``[R]`` int64 class code (`nsp_env.datasets.windows.SDD_CLASSES`, -1 unknown).
        units: ``"px"`` or ``"m"``.
        frame_step: source frames per step (12 for SDD at 30 fps, 10 for Social-GAN).
        source: where the rows come from (``"raw"``, ``"trajnet"``, ``"sgan"``).
    """

    video: str
    time: np.ndarray
    frame: np.ndarray
    track: np.ndarray
    xy: np.ndarray
    label: np.ndarray
    units: str
    frame_step: int
    source: str

    @staticmethod
    def build(
        video: str,
        time: np.ndarray,
        frame: np.ndarray,
        track: np.ndarray,
        xy: np.ndarray,
        label: np.ndarray | None,
        units: str,
        frame_step: int,
        source: str,
    ) -> AgentTable:
        """Sort the rows by (track, time) and wrap them."""
        order = np.lexsort((time, track))
        lab = np.full(len(time), -1, np.int64) if label is None else np.asarray(label, np.int64)
        return AgentTable(
            video=video,
            time=np.asarray(time, np.int64)[order],
            frame=np.asarray(frame, np.int64)[order],
            track=np.asarray(track, np.int64)[order],
            xy=np.asarray(xy, np.float64)[order],
            label=lab[order],
            units=units,
            frame_step=frame_step,
            source=source,
        )

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def track_time_keys(self) -> np.ndarray:
        """``[R]`` int64 ascending keys ``track << 32 | time`` (the table's sort order)."""
        return (self.track << 32) | self.time

    def velocities(self, dt: float = DT) -> np.ndarray:
        """``[R, 2]`` backward-difference velocity of every row, units/s (spec 1.5).

        ``(xy - xy_prev) / dt`` where the same track has a row one step earlier, else 0 (the
        reference code's zero-padded absent frames give 0 there too).
        """
        v = np.zeros_like(self.xy)
        if len(self) > 1:
            prev = (self.track[1:] == self.track[:-1]) & (self.time[1:] == self.time[:-1] + 1)
            v[1:][prev] = (self.xy[1:][prev] - self.xy[:-1][prev]) / dt
        return v

    def time_index(self) -> tuple[np.ndarray, np.ndarray]:
        """``(order, sorted_times)``: rows sorted by time (stable), for per-step range queries."""
        order = np.argsort(self.time, kind="stable")
        return order, self.time[order]


@dataclasses.dataclass(frozen=True)
class TableWindows:
    """Windows found in one `AgentTable` (numpy; one row per predicted agent).

    Attributes:
        start_time: ``[W]`` int64 first time step of every window.
        agent_window: ``[A]`` int64 window row of every predicted agent.
        agent_track: ``[A]`` int64 its track id.
        agent_rows: ``[A, T]`` int64 table row of the agent at every window frame.
    """

    start_time: np.ndarray
    agent_window: np.ndarray
    agent_track: np.ndarray
    agent_rows: np.ndarray


def windows_from_table(
    table: AgentTable,
    start_times: np.ndarray,
    window_len: int = WINDOW_LEN,
    predicted_label: int | None = None,
    min_agents: int = 1,
) -> TableWindows:
    """Tracks present at every step of each window ``[s, s + window_len)``.

    Args:
        table: the video's rows.
        start_times: candidate window starts (time steps); overlapping windows are allowed.
        window_len: steps per window (20).
        predicted_label: only tracks of this class may be predicted agents (SDD: Pedestrian);
            None accepts every track.
        min_agents: drop windows with fewer predicted agents (spec 1.4 keeps >= 2).

    Returns:
        `TableWindows`, agents ordered by window then track; windows without enough agents
        removed (``start_time`` lists only the kept windows).
    """
    starts = np.unique(np.asarray(start_times, np.int64))
    ok = np.ones(len(table), bool) if predicted_label is None else table.label == predicted_label
    rows = np.nonzero(ok)[0]
    # Every row belongs to the windows starting at time - t for t in 0..L-1.
    t_off = np.arange(window_len, dtype=np.int64)
    cand_start = table.time[rows][:, None] - t_off[None, :]
    w = _lookup(starts, cand_start)  # [r, L] window index or -1
    r_idx, t_idx = np.nonzero(w >= 0)
    win = w[r_idx, t_idx]
    trk = table.track[rows][r_idx]
    # A (window, track) pair is complete when it has one row for each of the L steps. Keys are
    # unique per (track, time), so counting pairs is enough.
    pair = (win.astype(np.int64) << 32) | trk
    upair, counts = np.unique(pair, return_counts=True)
    complete = counts == window_len
    cwin = upair[complete] >> 32
    ctrk = upair[complete] & 0xFFFFFFFF
    # Keep windows with enough agents.
    nwin = np.bincount(cwin, minlength=starts.size)
    keep_win = nwin >= max(min_agents, 1)
    sel = keep_win[cwin]
    cwin, ctrk = cwin[sel], ctrk[sel]
    new_id = np.cumsum(keep_win) - 1
    # Rows of each complete agent at every step, from the (track, time) keys.
    tt_keys = table.track_time_keys()
    times = starts[cwin][:, None] + t_off[None, :]
    agent_rows = _lookup(tt_keys, (ctrk[:, None] << 32) | times)
    if (agent_rows < 0).any():  # impossible for a validated table (unique (track, time))
        raise RuntimeError(f"{table.video}: a complete track lost a row; duplicate rows?")
    return TableWindows(
        start_time=starts[keep_win],
        agent_window=new_id[cwin],
        agent_track=ctrk,
        agent_rows=agent_rows,
    )


def build_neighbours(
    table: AgentTable | None,
    window_start: np.ndarray,
    agent_window: np.ndarray,
    agent_positions: np.ndarray,
    exclude_window: np.ndarray | None = None,
    exclude_track: np.ndarray | None = None,
    agent_class: int = PEDESTRIAN,
    dt: float = DT,
    context_radius: float | None = None,
) -> dict[str, np.ndarray]:
    """Packed neighbours of every agent at every frame of its window (spec 1.4, 2.2).

    For agent ``a`` of window ``w`` at frame ``t`` the neighbours are (1) every other predicted
    agent of ``w`` (state from ``agent_positions``; ``is_predicted`` True) then (2) every row of
    ``table`` at time ``window_start[w] + t`` except the rows of tracks listed as predicted for
    ``w`` in ``(exclude_window, exclude_track)`` (context agents, ground truth).

    Args:
        table: the video's rows, or None for predicted neighbours only.
        window_start: ``[W]`` int64 first time step of every window (-1: unknown, no context).
        agent_window: ``[A]`` int64 window row of every agent.
        agent_positions: ``[A, T, 2]`` positions of the predicted agents.
        exclude_window, exclude_track: ``[X]`` (window, track) pairs that are predicted agents
            of that window and so must not reappear as context.
        agent_class: class code given to predicted neighbours.
        dt: time step, s, for the velocities.
        context_radius: if set, drop context edges farther than this from the agent's own
            ground-truth position at that frame (units of the table). Dense overlapping windows
            (Social-GAN, stride 1) otherwise hold tens of millions of edges; pick a radius with
            margin above the model's interaction range, because at test time the agent's
            predicted position differs from its ground truth. Predicted neighbours are always
            kept (they move with the model).

    Returns:
        dict of numpy arrays ``positions [E, 2]``, ``velocities [E, 2]``, ``agent [E]``,
        ``frame [E]``, ``is_predicted [E]``, ``index [E]``, ``class [E]``, sorted by
        (agent, frame) with predicted neighbours first.
    """
    agent_window = np.asarray(agent_window, np.int64)
    agent_positions = np.asarray(agent_positions, np.float64)
    n_agents, n_t = agent_positions.shape[:2]
    t_ar = np.arange(n_t, dtype=np.int64)
    vel = np.zeros_like(agent_positions)
    vel[:, 1:] = (agent_positions[:, 1:] - agent_positions[:, :-1]) / dt

    # (1) predicted neighbours: all ordered pairs (a, b), a != b, of each window, x every frame.
    order = np.argsort(agent_window, kind="stable")
    n_win = int(agent_window.max()) + 1 if n_agents else 0
    size = np.bincount(agent_window, minlength=n_win)
    first = np.cumsum(size) - size
    reps = size[agent_window]
    a_pair = np.repeat(np.arange(n_agents, dtype=np.int64), reps)
    b_pair = order[np.repeat(first[agent_window], reps) + _ragged_arange(reps)]
    keep = a_pair != b_pair
    a_pair, b_pair = a_pair[keep], b_pair[keep]
    pa = np.repeat(a_pair, n_t)
    pb = np.repeat(b_pair, n_t)
    pt = np.tile(t_ar, a_pair.size)
    pred = {
        "positions": agent_positions[pb, pt],
        "velocities": vel[pb, pt],
        "agent": pa,
        "frame": pt,
        "is_predicted": np.ones(pa.size, bool),
        "index": pb,
        "class": np.full(pa.size, agent_class, np.int64),
    }
    if table is None or len(table) == 0 or n_agents == 0:
        return _sorted_edges([pred], n_t)

    # (2) context rows per (window, frame) group.
    window_start = np.asarray(window_start, np.int64)
    t_order, t_sorted = table.time_index()
    g_time = window_start[:, None] + t_ar[None, :]  # [W, T]
    lo = np.searchsorted(t_sorted, g_time, side="left").ravel()
    hi = np.searchsorted(t_sorted, g_time, side="right").ravel()
    hi = np.where(window_start.repeat(n_t) >= 0, hi, lo)  # unknown start: no context
    cnt = hi - lo
    g_of_row = np.repeat(np.arange(cnt.size, dtype=np.int64), cnt)
    rows = t_order[np.repeat(lo, cnt) + _ragged_arange(cnt)]
    if exclude_window is not None and len(exclude_window):
        ex = (np.asarray(exclude_window, np.int64) << 32) | np.asarray(exclude_track, np.int64)
        mine = ((g_of_row // n_t) << 32) | table.track[rows]
        keep = ~np.isin(mine, ex)
        g_of_row, rows = g_of_row[keep], rows[keep]
    cnt = np.bincount(g_of_row, minlength=n_win * n_t)
    g_first = np.cumsum(cnt) - cnt
    # Every (agent, frame) takes the rows of its (window, frame) group.
    a_slot = np.repeat(np.arange(n_agents, dtype=np.int64), n_t)
    t_slot = np.tile(t_ar, n_agents)
    g_slot = agent_window[a_slot] * n_t + t_slot
    reps = cnt[g_slot]
    c_rows = rows[np.repeat(g_first[g_slot], reps) + _ragged_arange(reps)]
    c_agent = np.repeat(a_slot, reps)
    c_frame = np.repeat(t_slot, reps)
    if context_radius is not None:
        near = (
            np.linalg.norm(table.xy[c_rows] - agent_positions[c_agent, c_frame], axis=1)
            <= context_radius
        )
        c_rows, c_agent, c_frame = c_rows[near], c_agent[near], c_frame[near]
    row_vel = table.velocities(dt)[c_rows]
    row_vel[c_frame == 0] = 0.0  # v_0 = 0: the window has no frame before 0 (spec 1.5)
    ctx = {
        "positions": table.xy[c_rows],
        "velocities": row_vel,
        "agent": c_agent,
        "frame": c_frame,
        "is_predicted": np.zeros(c_agent.size, bool),
        "index": np.full(c_agent.size, -1, np.int64),
        "class": table.label[c_rows],
    }
    return _sorted_edges([pred, ctx], n_t)


def window_neighbours(
    table: AgentTable, windows: TableWindows, context_radius: float | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The predicted agents' ``[A, T, 2]`` positions of ``windows`` and their packed neighbours
    (`build_neighbours`: the window's other predicted agents, then the video's other rows)."""
    positions = table.xy[windows.agent_rows]
    neighbours = build_neighbours(
        table,
        windows.start_time,
        windows.agent_window,
        positions,
        exclude_window=windows.agent_window,
        exclude_track=windows.agent_track,
        context_radius=context_radius,
    )
    return positions, neighbours


def _sorted_edges(parts: list[dict[str, np.ndarray]], n_t: int) -> dict[str, np.ndarray]:
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    key = (out["agent"] * n_t + out["frame"]) * 2 + (~out["is_predicted"]).astype(np.int64)
    order = np.argsort(key, kind="stable")
    return {k: v[order] for k, v in out.items()}


@dataclasses.dataclass(frozen=True)
class WindowMatch:
    """Frame recovery for windows that come without frame numbers (the NSP pickles).

    Attributes:
        start_time: ``[A]`` int64 recovered time step of frame 0 (-1 unmatched).
        matched_frames: ``[A]`` int64 how many of the T frames have a table row exactly at the
            agent's position at the recovered time (0 when unmatched).
        rows: ``[A, T]`` int64 the matched table row per frame (-1 where none).
        reliable: ``[A]`` bool the start was unambiguous on its own (a unique best candidate
            with at least ``reliable_frames`` matched frames).
    """

    start_time: np.ndarray
    matched_frames: np.ndarray
    rows: np.ndarray
    reliable: np.ndarray


def _assign_in_list_order(
    cand_agent: np.ndarray,
    cand_start: np.ndarray,
    score: np.ndarray,
    n_agents: int,
    min_gap: int,
) -> np.ndarray:
    """Pick at most one candidate start per agent, windows in list order (dynamic programme).

    Maximises the total matched-frame score subject to what the NSP pickles guarantee: windows
    appear in time order and the agents of one window are adjacent, so along the list the chosen
    starts never decrease and two different starts are at least ``min_gap`` (= 20) steps apart.
    An agent may stay unassigned. A tiny bonus for repeating the previous agent's start breaks
    ties (a pedestrian standing still matches several starts equally well) in favour of the
    window its list neighbours are in.

    The loop runs over agents (hundreds per video) with vectorised work over the candidate
    starts; candidates arrive sorted by (agent, start). Returns ``[A]`` candidate index or -1.
    """
    bonus = 1e-3
    states = np.array([-(1 << 40)], np.int64)  # sorted starts; the first is "nothing yet"
    value = np.zeros(1)
    # Update history per state for the backtrack: (agent, predecessor state) pairs.
    history: dict[int, tuple[list[int], list[int], list[int]]] = {}
    bounds = np.searchsorted(cand_agent, np.arange(n_agents + 1))
    for a in range(n_agents):
        lo, hi = bounds[a], bounds[a + 1]
        if lo == hi:
            continue
        c = cand_start[lo:hi]
        w = score[lo:hi].astype(np.float64)
        # Best predecessor with start <= c - min_gap (a new window) ...
        run_max = np.maximum.accumulate(value)
        is_new_max = np.ones(value.size, bool)
        is_new_max[1:] = value[1:] > run_max[:-1]
        run_arg = np.maximum.accumulate(np.where(is_new_max, np.arange(value.size), 0))
        k = np.searchsorted(states, c - min_gap, side="right") - 1  # >= 0: "nothing yet" state
        new_val = w + run_max[k]
        new_pred = states[run_arg[k]]
        # ... or the same start as the previous window (same window, with the tie bonus).
        j = np.searchsorted(states, c)
        same = (j < states.size) & (states[np.minimum(j, states.size - 1)] == c)
        same_val = np.where(same, value[np.minimum(j, states.size - 1)] + bonus, -np.inf) + w
        use_same = same_val > new_val
        new_val = np.where(use_same, same_val, new_val)
        new_pred = np.where(use_same, c, new_pred)
        # Write back: existing states are updated in place, new ones inserted.
        if same.any():
            value[j[same]] = new_val[same]
        if (~same).any():
            ins = np.searchsorted(states, c[~same])
            states = np.insert(states, ins, c[~same])
            value = np.insert(value, ins, new_val[~same])
        for s, p, ci in zip(c.tolist(), new_pred.tolist(), range(lo, hi), strict=True):
            h = history.setdefault(s, ([], [], []))
            h[0].append(a)
            h[1].append(p)
            h[2].append(ci)
    chosen = np.full(n_agents, -1, np.int64)
    s = int(states[int(np.argmax(value))])
    limit = n_agents  # the next assignment must come from an agent before this one
    while s in history:
        agents, preds, cands = history[s]
        k = bisect.bisect_left(agents, limit) - 1
        if k < 0:
            break
        chosen[agents[k]] = cands[k]
        limit = agents[k]
        s = preds[k]
    return chosen


def match_windows(
    table: AgentTable,
    positions: np.ndarray,
    reliable_frames: int = 10,
    ordered: bool = True,
) -> WindowMatch:
    """Find when each window of ``positions`` (``[A, T, 2]`` px) happened in ``table``.

    Positions are hashed on the half-pixel grid (SDD box centres; off-grid table rows, i.e.
    TrajNet's interpolated points, never match). The candidate starts of an agent are the times
    of every table row at its frame-0 position; candidate ``s`` scores the number of frames ``t``
    with a table row exactly at ``positions[a, t]`` at time ``s + t`` (matching is by position and
    time, not track, because TrajNet cuts one person into 20-frame segments).

    A pedestrian standing still has many equally good candidates. With ``ordered`` (the NSP
    pickles list their windows in time order, the agents of one window next to each other, and
    windows do not overlap) the starts of all agents are chosen together by
    `_assign_in_list_order`; without it the best score wins, earliest start on ties.
    ``reliable`` flags agents whose best candidate was unique and matched at least
    ``reliable_frames`` frames (a diagnostic).
    """
    positions = np.asarray(positions, np.float64)
    n_agents, n_t = positions.shape[:2]
    none = WindowMatch(
        np.full(n_agents, -1, np.int64),
        np.zeros(n_agents, np.int64),
        np.full((n_agents, n_t), -1, np.int64),
        np.zeros(n_agents, bool),
    )
    on = np.nonzero(on_half_pixel_grid(table.xy))[0]
    if on.size == 0 or n_agents == 0:
        return none
    pkey = position_key(table.xy[on])
    p_order = np.argsort(pkey, kind="stable")
    p_sorted = pkey[p_order]
    k0 = position_key(positions[:, 0])
    lo = np.searchsorted(p_sorted, k0, side="left")
    hi = np.searchsorted(p_sorted, k0, side="right")
    cnt = hi - lo
    cand_agent = np.repeat(np.arange(n_agents, dtype=np.int64), cnt)
    cand_row = on[p_order[np.repeat(lo, cnt) + _ragged_arange(cnt)]]
    # One candidate per (agent, start): several tracks at the same spot give the same start.
    ck = np.unique((cand_agent << 32) | table.time[cand_row])
    cand_agent, cand_start = ck >> 32, ck & 0xFFFFFFFF
    if cand_agent.size == 0:
        return none
    tkey = time_position_key(table.time[on], table.xy[on])
    t_order = np.argsort(tkey, kind="stable")
    t_sorted = tkey[t_order]
    t_ar = np.arange(n_t, dtype=np.int64)
    q = time_position_key(cand_start[:, None] + t_ar[None, :], positions[cand_agent])
    hit = _lookup(t_sorted, q)  # [C, T]; equal keys resolve to one row (same position)
    score = (hit >= 0).sum(axis=1)

    best = np.zeros(n_agents, np.int64)
    np.maximum.at(best, cand_agent, score)
    is_best = score == best[cand_agent]
    n_best = np.bincount(cand_agent[is_best], minlength=n_agents)
    # Earliest best candidate per agent (candidates are sorted by agent, then start).
    first_best = np.full(n_agents, -1, np.int64)
    idx_best = np.nonzero(is_best)[0]
    first_best[cand_agent[idx_best[::-1]]] = idx_best[::-1]

    reliable = (n_best == 1) & (best >= reliable_frames)
    if ordered:
        chosen = _assign_in_list_order(cand_agent, cand_start, score, n_agents, n_t)
        # A window of one agent that matched only partly is weak evidence (NSP windows hold at
        # least two pedestrians): drop it rather than attach wrong neighbours.
        ok = chosen >= 0
        starts = np.where(ok, cand_start[np.maximum(chosen, 0)], -1)
        u, inv, cnt = np.unique(starts, return_inverse=True, return_counts=True)
        alone = ok & (cnt[inv] == 1) & (score[np.maximum(chosen, 0)] < n_t)
        chosen[alone] = -1
    else:
        chosen = first_best
    ok = chosen >= 0
    a = np.nonzero(ok)[0]
    c = chosen[ok]
    out_start = none.start_time.copy()
    out_score = none.matched_frames.copy()
    out_rows = none.rows.copy()
    out_start[a] = cand_start[c]
    out_score[a] = score[c]
    h = hit[c]
    out_rows[a] = np.where(h >= 0, on[t_order[np.maximum(h, 0)]], -1)
    return WindowMatch(out_start, out_score, out_rows, reliable)
