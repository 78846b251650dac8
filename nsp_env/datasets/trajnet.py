"""SDD in the TrajNet split (Y-net's benchmark split): ``sdd/trajnet/{train,test}/<video>.txt``.

Each line is ``frame ped x y``: frame number at 30 fps (steps of 12, i.e. 2.5 fps), a pedestrian
id that names one 20-frame TrajNet segment, and the position in **metres** = pixel * ratio. The
per-video ratios are the "A" rows of ``sdd/trajnet/H_SDD.txt``; ``pixel = metres / ratio``
reproduces Y-net's (and NSP's) pixel coordinates exactly, on the half-pixel grid of box centres.
About 3-6 % of the rows are interpolated and lie off that grid.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nsp_env.datasets.errors import DatasetError, dataset_root, require_dir, require_file
from nsp_env.datasets.neighbours import AgentTable, window_neighbours, windows_from_table
from nsp_env.datasets.textio import check_integer, check_unique_and_ordered, read_table
from nsp_env.datasets.windows import PEDESTRIAN, WINDOW_LEN, WindowBatch

#: Source frames per 2.5 fps step in SDD (30 fps / 12), spec 1.1.
SDD_FRAME_STEP = 12

_FIX = "each line must be 'frame ped x y' (integers, then metres), each ped's frames increasing"


def trajnet_dir(root: str | os.PathLike | None = None) -> Path:
    """``<data root>/sdd/trajnet``."""
    return dataset_root(root) / "sdd" / "trajnet"


def read_sdd_ratios(path: str | os.PathLike) -> dict[str, float]:
    """Metres-per-pixel ratio of every SDD video from ``H_SDD.txt`` (the "A" rows), m/px.

    Keys are video names such as ``"gates_2"``.
    """
    path = Path(path)
    require_file(path, "SDD ratio file H_SDD.txt")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if not lines or not lines[0].strip():
        raise DatasetError("SDD ratio file is empty", path, line=1, fix="re-download H_SDD.txt")
    header = [c.strip() for c in lines[0].split("\t")]
    try:
        i_file, i_ver, i_ratio = (header.index(k) for k in ("File", "Version", "Ratio"))
    except ValueError:
        raise DatasetError(
            "header lacks the File / Version / Ratio columns", path, line=1, fix="re-download it"
        ) from None
    out: dict[str, float] = {}
    for n, line in enumerate(lines[1:], 2):
        cells = [c.strip() for c in line.split("\t")]
        if len(cells) <= i_ratio or cells[i_ver] != "A":
            continue
        try:
            ratio = float(cells[i_ratio])
        except ValueError:
            raise DatasetError(
                f"ratio {cells[i_ratio]!r} is not a number", path, line=n, fix="re-download it"
            ) from None
        if not ratio > 0:
            raise DatasetError(f"ratio {ratio} must be > 0", path, line=n, fix="re-download it")
        out[Path(cells[i_file]).stem] = ratio
    return out


def read_trajnet_file(
    path: str | os.PathLike, ratio: float, video: str | None = None
) -> AgentTable:
    """One TrajNet file as an `AgentTable` in **pixels** (``metres / ratio``).

    Raises `DatasetError` naming the file and line for a malformed line, an empty file, a frame
    not on the 12-frame grid, duplicate ``(frame, ped)`` rows or a ped's frames out of order.
    """
    path = Path(path)
    what = "TrajNet SDD file"
    data, lines = read_table(path, 4, what, _FIX)
    frame = check_integer(data[:, 0], lines, path, what, "frame", _FIX)
    ped = check_integer(data[:, 1], lines, path, what, "ped id", _FIX)
    off = frame % SDD_FRAME_STEP != 0
    if off.any():
        k = int(np.argmax(off))
        raise DatasetError(
            f"frame {frame[k]} is not a multiple of {SDD_FRAME_STEP} (2.5 fps grid)",
            path,
            line=int(lines[k]),
            fix=_FIX,
        )
    check_unique_and_ordered(frame, ped, lines, path, what, _FIX, order="per_id")
    return AgentTable.build(
        video=video or path.stem,
        time=frame // SDD_FRAME_STEP,
        frame=frame,
        track=ped,
        xy=data[:, 2:4] / ratio,
        label=np.full(len(frame), PEDESTRIAN),  # TrajNet keeps pedestrians only
        units="px",
        frame_step=SDD_FRAME_STEP,
        source="trajnet",
    )


def trajnet_videos(root: str | os.PathLike | None = None, split: str = "train") -> list[str]:
    """Sorted video names of a TrajNet split (``"train"``: 30 videos, ``"test"``: 17)."""
    d = trajnet_dir(root) / split
    require_dir(d, f"TrajNet {split}")
    return sorted(p.stem for p in d.glob("*.txt"))


def load_trajnet_table(
    video: str, root: str | os.PathLike | None = None, split: str | None = None
) -> AgentTable:
    """The TrajNet rows of ``video`` (pixels), looked up in ``split`` or in train then test."""
    base = trajnet_dir(root)
    ratios = read_sdd_ratios(base / "H_SDD.txt")
    if video not in ratios:
        raise DatasetError(
            f"no 'A' ratio for video {video!r}", base / "H_SDD.txt", fix="check the video name"
        )
    splits = [split] if split else ["train", "test"]
    for s in splits:
        p = base / s / f"{video}.txt"
        if p.is_file():
            return read_trajnet_file(p, ratios[video], video)
    raise DatasetError(
        f"TrajNet file for video {video!r} not found in {', '.join(splits)}",
        base,
        fix="check the video name and the data root",
    )


def trajnet_windows(table: AgentTable, with_neighbours: bool = True) -> WindowBatch:
    """TrajNet segments of one video as 20-frame windows (pixels).

    Every TrajNet pedestrian id is one 20-frame segment; segments that start at the same time
    share a window. Neighbours at each frame: the other segments of the window (predicted) and
    every other TrajNet row at that time (context; TrajNet has pedestrians only).
    """
    starts = np.unique(table.time)
    win = windows_from_table(table, starts, WINDOW_LEN, predicted_label=None, min_agents=1)
    # Only keep windows that start where a segment starts (a segment present at all 20 frames of
    # a later window is impossible: segments are exactly 20 frames long).
    if with_neighbours:
        pos, nb = window_neighbours(table, win)
    else:
        pos, nb = table.xy[win.agent_rows], None
    start_time = win.start_time[win.agent_window]
    return WindowBatch.from_numpy(
        positions=pos,
        units="px",
        scene_names=[table.video],
        scene_index=np.zeros(len(pos), np.int64),
        window_id=win.agent_window,
        start_frame=start_time * table.frame_step,
        track_id=win.agent_track,
        has_neighbours=np.full(len(pos), with_neighbours),
        neighbours=nb,
        frame_step=table.frame_step,
    )


def load_sdd_trajnet(
    root: str | os.PathLike | None = None,
    split: str = "test",
    videos: list[str] | None = None,
    with_neighbours: bool = True,
) -> WindowBatch:
    """The TrajNet split of SDD as a `WindowBatch` in pixels (all videos of ``split`` by default).

    Units: positions in image pixels (``metres / ratio``), velocities px/s at dt = 0.4 s.
    """
    names = videos if videos is not None else trajnet_videos(root, split)
    batches = [trajnet_windows(load_trajnet_table(v, root, split), with_neighbours) for v in names]
    return WindowBatch.concat(batches)
