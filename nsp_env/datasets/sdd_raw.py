"""Original Stanford Drone Dataset annotations: ``sdd/raw/<video>.txt`` (spec 1.1, 1.4).

Each line is ``track xmin ymin xmax ymax frame lost occluded generated "label"``: pixels of the
original-resolution image, frames at 30 fps, label one of Pedestrian, Biker, Skater, Cart, Car,
Bus. Following the official NSP preprocessing, positions are box centres (multiples of 0.5 px),
frames are subsampled with ``frame % 12 == 0`` (2.5 fps, time step ``frame // 12``) and rows
with ``lost == 1`` are dropped; every class is kept (non-pedestrians are context agents).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from nsp_env.datasets.errors import DatasetError, dataset_root, require_dir
from nsp_env.datasets.neighbours import (
    AgentTable,
    TableWindows,
    window_neighbours,
    windows_from_table,
)
from nsp_env.datasets.textio import check_integer, check_unique_and_ordered, read_table
from nsp_env.datasets.trajnet import SDD_FRAME_STEP
from nsp_env.datasets.windows import DT, PEDESTRIAN, SDD_CLASSES, WINDOW_LEN, WindowBatch

_FIX = (
    "each line must be 'track xmin ymin xmax ymax frame lost occluded generated \"Label\"' with "
    f"a label in {', '.join(SDD_CLASSES)}, each track's frames increasing"
)

#: Outlier filter of the official preprocessing (spec 1.4), px/s and px/s^2.
MAX_SPEED = 300.0
SLOW_SPEED = 100.0
MAX_ACCEL = 150.0


def raw_dir(root: str | os.PathLike | None = None) -> Path:
    """``<data root>/sdd/raw``."""
    return dataset_root(root) / "sdd" / "raw"


def raw_videos(root: str | os.PathLike | None = None) -> list[str]:
    """Sorted names of the videos that have raw annotations (23 in the shipped data)."""
    d = raw_dir(root)
    require_dir(d, "SDD raw annotations")
    return sorted(p.stem for p in d.glob("*_*.txt") if not p.stem.startswith("LICENSE"))


def read_raw_file(path: str | os.PathLike, video: str | None = None) -> AgentTable:
    """One raw annotation file as an `AgentTable` in pixels on the 2.5 fps grid.

    Raises `DatasetError` with file and line for a malformed line, an unknown label, an empty
    file, duplicate ``(frame, track)`` rows or a track's frames out of order.
    """
    path = Path(path)
    what = "SDD raw annotation file"
    # Class names become their integer codes so the whole file parses on numpy's fast path.
    repl = {f'"{name}"': str(code) for name, code in SDD_CLASSES.items()}
    data, lines = read_table(path, 10, what, _FIX, replacements=repl)
    track = check_integer(data[:, 0], lines, path, what, "track id", _FIX)
    frame = check_integer(data[:, 5], lines, path, what, "frame", _FIX)
    label = check_integer(data[:, 9], lines, path, what, "label", _FIX)
    bad = label > max(SDD_CLASSES.values())
    if bad.any():
        k = int(np.argmax(bad))
        raise DatasetError(f"unknown label code {label[k]}", path, line=int(lines[k]), fix=_FIX)
    check_unique_and_ordered(frame, track, lines, path, what, _FIX, order="per_id")
    keep = (frame % SDD_FRAME_STEP == 0) & (data[:, 6] == 0)
    centre = np.stack(
        [(data[keep, 1] + data[keep, 3]) / 2.0, (data[keep, 2] + data[keep, 4]) / 2.0], axis=1
    )
    return AgentTable.build(
        video=video or path.stem,
        time=frame[keep] // SDD_FRAME_STEP,
        frame=frame[keep],
        track=track[keep],
        xy=centre,
        label=label[keep],
        units="px",
        frame_step=SDD_FRAME_STEP,
        source="raw",
    )


def load_raw_table(video: str, root: str | os.PathLike | None = None) -> AgentTable:
    """The raw annotations of ``video`` (e.g. ``"gates_2"``) as an `AgentTable`."""
    return read_raw_file(raw_dir(root) / f"{video}.txt", video)


def _window_outliers(table: AgentTable, start_time: np.ndarray) -> np.ndarray:
    """``[W]`` bool: the window fails the speed / acceleration filter (spec 1.4).

    Over every pedestrian track inside the window (predicted or context): speeds are backward
    differences between rows one step apart (px/s), accelerations differences of two such
    consecutive velocities (px/s^2). A window goes when its maximum speed is > 300 px/s, or in
    (100, 300] with a maximum acceleration > 150 px/s^2. Steps next to an absent frame give no
    velocity (rather than a jump from 0), which is what reproduces the released windows.
    """
    n_win = start_time.size
    rows = np.nonzero(table.label == PEDESTRIAN)[0]
    t = table.time[rows]
    # Window of each pedestrian row: windows do not overlap (stride >= length), so one lookup.
    w = np.searchsorted(start_time, t, side="right") - 1
    inside = (w >= 0) & (t < start_time[np.maximum(w, 0)] + WINDOW_LEN)
    rows, w = rows[inside], w[inside]
    trk, tt, xy = table.track[rows], table.time[rows], table.xy[rows]
    # Rows are sorted by (track, time): consecutive rows one step apart give a velocity.
    same = (trk[1:] == trk[:-1]) & (tt[1:] == tt[:-1] + 1) & (w[1:] == w[:-1])
    v = (xy[1:] - xy[:-1]) / DT
    speed = np.where(same, np.linalg.norm(v, axis=1), 0.0)
    both = same[1:] & same[:-1]
    acc = np.where(both, np.linalg.norm(v[1:] - v[:-1], axis=1) / DT, 0.0)
    max_speed = np.zeros(n_win)
    np.maximum.at(max_speed, w[1:], speed)
    max_acc = np.zeros(n_win)
    np.maximum.at(max_acc, w[2:], acc)
    return (max_speed > MAX_SPEED) | ((max_speed > SLOW_SPEED) & (max_acc > MAX_ACCEL))


def rank_table(table: AgentTable) -> tuple[AgentTable, np.ndarray]:
    """The table with ``time`` replaced by the rank of its step among the video's distinct steps.

    The official preprocessing windows the list of distinct kept frames (stride 20), so a stretch
    where nobody is annotated does not shift later windows off its grid; this reproduces its
    window starts exactly. Returns the new table and ``[R']`` the real time step of every rank.
    """
    steps, rank = np.unique(table.time, return_inverse=True)
    return dataclasses.replace(table, time=rank.astype(np.int64)), steps


def raw_windows(
    table: AgentTable,
    stride: int = WINDOW_LEN,
    min_pedestrians: int = 2,
    outlier_filter: bool = True,
    with_neighbours: bool = True,
    grid: str = "rank",
) -> WindowBatch:
    """Spec 1.4 windows of one raw video (pixels).

    Args:
        table: the video (`read_raw_file`).
        stride: steps between window starts (20: non-overlapping, the official choice).
        min_pedestrians: windows need this many pedestrian tracks present at all 20 steps
            (spec 1.4 keeps >= 2); those are the predicted agents.
        outlier_filter: drop windows over the speed / acceleration limits (`_window_outliers`).
        with_neighbours: build the packed neighbours: the other predicted pedestrians and every
            other row (any class, complete or not) at each frame.
        grid: ``"rank"`` windows the video's distinct annotated 2.5 fps frames like the official
            script (on the shipped videos this reproduces 438 of the 441 released pedestrians,
            see the project notes); ``"time"`` windows contiguous 0.4 s steps from the first
            annotated one.
    """
    if grid == "rank":
        work, steps = rank_table(table)
    elif grid == "time":
        work, steps = table, None
    else:
        raise ValueError(f"grid must be 'rank' or 'time', got {grid!r}")
    if outlier_filter and stride < WINDOW_LEN:
        raise ValueError("the outlier filter assumes non-overlapping windows (stride >= 20)")
    if len(work) == 0:
        starts = np.zeros(0, np.int64)
    else:
        starts = np.arange(int(work.time.min()), int(work.time.max()) + 1, stride, dtype=np.int64)
    win = windows_from_table(work, starts, WINDOW_LEN, PEDESTRIAN, min_pedestrians)
    if outlier_filter and win.start_time.size:
        bad = _window_outliers(work, win.start_time)
        keep_agent = ~bad[win.agent_window]
        new_id = np.cumsum(~bad) - 1
        win = TableWindows(
            start_time=win.start_time[~bad],
            agent_window=new_id[win.agent_window[keep_agent]],
            agent_track=win.agent_track[keep_agent],
            agent_rows=win.agent_rows[keep_agent],
        )
    if with_neighbours:
        pos, nb = window_neighbours(work, win)
    else:
        pos, nb = work.xy[win.agent_rows], None
    start_step = win.start_time if steps is None else steps[win.start_time]
    return WindowBatch.from_numpy(
        positions=pos,
        units="px",
        scene_names=[table.video],
        scene_index=np.zeros(len(pos), np.int64),
        window_id=win.agent_window,
        start_frame=start_step[win.agent_window] * table.frame_step,
        track_id=win.agent_track,
        has_neighbours=np.full(len(pos), with_neighbours),
        neighbours=nb,
        frame_step=table.frame_step,
    )


def load_sdd_raw(
    root: str | os.PathLike | None = None,
    videos: list[str] | None = None,
    **kwargs: object,
) -> WindowBatch:
    """Spec 1.4 windows of the raw videos (all shipped ones by default), pixels.

    ``kwargs`` go to `raw_windows` (stride, min_pedestrians, outlier_filter,
    with_neighbours, grid).
    """
    names = videos if videos is not None else raw_videos(root)
    return WindowBatch.concat([raw_windows(load_raw_table(v, root), **kwargs) for v in names])
