"""The NSP paper's own SDD windows: ``sdd/nsp/{train,test}.pickle`` and ``goals_Ynet.pickle``.

Structure (inspected; spec 1.4 "Released data"):

* ``{train,test}.pickle`` is a list of three parallel lists over the non-empty videos, sorted by
  name: ``[0]`` float64 ``[n, 20, 2]`` absolute pixel positions of the predicted pedestrians of
  the video, ``[1]`` int32 ``[n]`` running agent numbers over the whole split (``arange`` from 0,
  continuing from video to video: a global agent id, *not* a window index), ``[2]`` the video
  names (``"coupa_0"``). Train: 27 videos, 6,438 agents; test: 16 videos, 2,123 agents.
* ``goals_Ynet.pickle`` is ``[oracle [n, 2], goals [20, n, 2], file names]`` over the 16 test
  videos, absolute pixels; the file names read ``"coupavideo0.pickle"``. ``oracle`` is the one
  of the 20 closest to the ground-truth endpoint.

The pickles carry no frame numbers and no window index. Windows are recovered by matching every
agent to the per-frame SDD tables (`nsp_env.datasets.neighbours.match_windows`): the raw
annotations where shipped (all classes), else the TrajNet files (pedestrians only). The agents
of one window are adjacent in the list and windows come in time order, which the matcher uses
to resolve pedestrians standing still. Recovered windows and neighbours are cached on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import re
import tempfile
from pathlib import Path

import numpy as np

from nsp_env.datasets.errors import DatasetError, dataset_root, require_file
from nsp_env.datasets.neighbours import AgentTable, build_neighbours, match_windows
from nsp_env.datasets.sdd_raw import read_raw_file
from nsp_env.datasets.trajnet import SDD_FRAME_STEP, read_sdd_ratios, read_trajnet_file
from nsp_env.datasets.windows import WINDOW_LEN, WindowBatch, empty_neighbours

CACHE_ENV_VAR = "NSP_CACHE"
#: Bump when the recovery algorithm changes so stale cache files are not reused.
RECOVERY_VERSION = "nsp-neighbours-v1"

_FIX_PICKLE = "re-download sdd/nsp/*.pickle from the NSP release; the files must not be edited"


def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """Cache folder: ``path``, else ``$NSP_CACHE``, else ``~/.cache/nsp_env``."""
    if path is not None:
        return Path(path).expanduser()
    env = os.environ.get(CACHE_ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nsp_env"


def _load_pickle(path: Path) -> object:
    require_file(path, "NSP pickle")
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)  # noqa: S301 - trusted research release, documented input
    except Exception as exc:  # corrupt / truncated files raise many different types
        raise DatasetError(f"cannot unpickle: {exc}", path, fix=_FIX_PICKLE) from None


def read_nsp_pickle(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{video: float64 [n, 20, 2] pixels}`` from an NSP ``train``/``test`` pickle, in file order.

    Checks the three-list structure, shapes and that the index arrays are the running agent
    numbers described in the module docstring.
    """
    path = Path(path)
    obj = _load_pickle(path)
    if not (isinstance(obj, list | tuple) and len(obj) == 3):
        raise DatasetError("expected a list [positions, indices, names]", path, fix=_FIX_PICKLE)
    arrays, indices, names = obj
    if not (len(arrays) == len(indices) == len(names)):
        raise DatasetError("the three lists differ in length", path, fix=_FIX_PICKLE)
    out: dict[str, np.ndarray] = {}
    running = 0
    for k, (arr, idx, name) in enumerate(zip(arrays, indices, names, strict=True)):
        arr = np.asarray(arr, dtype=np.float64)
        if arr.ndim != 3 or arr.shape[1:] != (WINDOW_LEN, 2):
            raise DatasetError(
                f"entry {k} ({name}): positions shape {arr.shape}, expected [n, 20, 2]",
                path,
                fix=_FIX_PICKLE,
            )
        if not np.isfinite(arr).all():
            raise DatasetError(f"entry {k} ({name}): non-finite positions", path, fix=_FIX_PICKLE)
        idx = np.asarray(idx)
        if not np.array_equal(idx, np.arange(running, running + len(arr))):
            raise DatasetError(
                f"entry {k} ({name}): index array is not the running agent number",
                path,
                fix=_FIX_PICKLE,
            )
        running += len(arr)
        if str(name) in out:
            raise DatasetError(f"video {name} appears twice", path, fix=_FIX_PICKLE)
        out[str(name)] = arr
    return out


def _goal_file_to_video(name: str) -> str:
    """``"coupavideo0.pickle"`` -> ``"coupa_0"``."""
    m = re.fullmatch(r"([A-Za-z]+)video(\d+)(?:\.pickle)?", Path(name).name)
    if not m:
        raise ValueError(name)
    return f"{m.group(1)}_{m.group(2)}"


def read_ynet_goals(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{video: (oracle [n, 2], goals [20, n, 2])}`` absolute pixels, keyed by video NAME."""
    path = Path(path)
    obj = _load_pickle(path)
    if not (isinstance(obj, list | tuple) and len(obj) == 3):
        raise DatasetError("expected a list [oracle, goals, names]", path, fix=_FIX_PICKLE)
    oracle, goals, names = obj
    if not (len(oracle) == len(goals) == len(names)):
        raise DatasetError("the three lists differ in length", path, fix=_FIX_PICKLE)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for k, (o, g, n) in enumerate(zip(oracle, goals, names, strict=True)):
        try:
            video = _goal_file_to_video(str(n))
        except ValueError:
            raise DatasetError(
                f"entry {k}: file name {n!r} is not '<scene>video<k>.pickle'", path, fix=_FIX_PICKLE
            ) from None
        o = np.asarray(o, np.float64)
        g = np.asarray(g, np.float64)
        if o.ndim != 2 or o.shape[1] != 2 or g.ndim != 3 or g.shape[1:] != (len(o), 2):
            raise DatasetError(
                f"entry {k} ({video}): oracle {o.shape} / goals {g.shape}, expected [n, 2] and "
                "[K, n, 2]",
                path,
                fix=_FIX_PICKLE,
            )
        out[video] = (o, g)
    return out


def check_goal_alignment(
    positions: np.ndarray, oracle: np.ndarray, goals: np.ndarray, tol: float = 1e-6
) -> np.ndarray:
    """``[n]`` bool: the oracle goal equals the goal (of the K) closest to the GT endpoint.

    This holds for every agent exactly when the goal file is aligned agent for agent with the
    windows (spec 5: "I verified that it equals the argmin of the 20").
    """
    end = positions[:, -1]
    d = np.linalg.norm(goals - end[None], axis=-1)  # [K, n]
    nearest = goals[np.argmin(d, axis=0), np.arange(goals.shape[1])]
    return np.linalg.norm(nearest - oracle, axis=-1) <= tol


# --------------------------------------------------------------------- neighbour recovery


def _sdd_sources(root: Path, video: str) -> tuple[str | None, list[Path]]:
    """Which per-frame table serves ``video``: ``"raw"`` annotations (all classes) when shipped,
    else ``"trajnet"`` (pedestrians only), else None; with the files it is read from."""
    raw = root / "sdd" / "raw" / f"{video}.txt"
    if raw.is_file():
        return "raw", [raw]
    base = root / "sdd" / "trajnet"
    for split in ("train", "test"):
        p = base / split / f"{video}.txt"
        if p.is_file():
            return "trajnet", [p, base / "H_SDD.txt"]
    return None, []


def sdd_table(root: str | os.PathLike | None, video: str) -> AgentTable | None:
    """The best per-frame `AgentTable` of an SDD ``video`` in pixels (see `_sdd_sources`)."""
    base = dataset_root(root)
    kind, files = _sdd_sources(base, video)
    if kind == "raw":
        return read_raw_file(files[0], video)
    if kind == "trajnet":
        ratios = read_sdd_ratios(files[1])
        if video not in ratios:
            raise DatasetError(f"no 'A' ratio for video {video!r}", files[1], fix="re-download it")
        return read_trajnet_file(files[0], ratios[video], video)
    return None


def recover_video(positions: np.ndarray, table: AgentTable | None) -> dict[str, np.ndarray]:
    """Windows and neighbours of one video's NSP agents (numpy, pixels).

    Returns ``start_time [n]`` (time step of frame 0, -1 unmatched), ``matched_frames [n]``,
    ``window [n]`` (local window index; unmatched agents get windows of their own),
    ``has_neighbours [n]``, ``track [n]`` (table track at frame 0, -1) and the packed
    ``nb_*`` neighbour arrays of `build_neighbours`.
    """
    n = len(positions)
    if table is None or n == 0:
        start = np.full(n, -1, np.int64)
        matched = np.zeros(n, np.int64)
        rows = np.full((n, WINDOW_LEN), -1, np.int64)
    else:
        m = match_windows(table, positions)
        start, matched, rows = m.start_time, m.matched_frames, m.rows
    ok = start >= 0
    # Windows: one per recovered start; every unmatched agent alone in a window of its own (we
    # cannot tell which window it was in, and a wrong guess would invent interactions).
    u, inv = np.unique(start[ok], return_inverse=True)
    window = np.empty(n, np.int64)
    window[ok] = inv
    window[~ok] = u.size + np.arange(int((~ok).sum()))
    win_start = np.concatenate([u, np.full(int((~ok).sum()), -1, np.int64)])
    track = np.full(n, -1, np.int64)
    if table is not None:
        r0 = rows[:, 0]
        track[r0 >= 0] = table.track[r0[r0 >= 0]]
    if table is None or not ok.any():
        nb = empty_neighbours()
    else:
        # Exclude, per window, every table track that matched one of its agents at any frame:
        # TrajNet splits one person into several ids, all of which are that agent, not context.
        flat = rows[ok]
        hit = flat >= 0
        ex_w = np.repeat(window[ok], WINDOW_LEN)[hit.ravel()]
        ex_t = table.track[flat[hit]]
        sub = np.nonzero(ok)[0]
        nb = build_neighbours(table, win_start[: u.size], window[ok], positions[ok], ex_w, ex_t)
        nb["agent"] = sub[nb["agent"]]
        nb["index"] = np.where(nb["index"] >= 0, sub[np.maximum(nb["index"], 0)], -1)
    out = {
        "start_time": start,
        "matched_frames": matched,
        "window": window,
        "has_neighbours": ok,
        "track": track,
    }
    out.update({f"nb_{k}": v for k, v in nb.items()})
    return out


def _cache_key(positions: np.ndarray, files: list[Path]) -> str:
    h = hashlib.sha1(RECOVERY_VERSION.encode())
    h.update(np.ascontiguousarray(positions, np.float64).tobytes())
    for f in files:
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


def _write_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write to a temporary file in the same folder, then ``os.replace``: readers never see a
    half-written cache file, and concurrent writers simply race to the same content."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def recover_video_cached(
    root: Path,
    video: str,
    positions: np.ndarray,
    cache: bool | str | os.PathLike = True,
) -> dict[str, np.ndarray]:
    """`recover_video` with the per-frame table of ``video``, cached under `cache_dir`.

    ``cache``: True (default folder), False (no cache), or a folder. The cache key covers the
    positions, the source files' size and mtime, and `RECOVERY_VERSION`.
    """
    _, files = _sdd_sources(root, video)
    path = None
    if cache is not False:
        folder = cache_dir(None if cache is True else cache) / "nsp_neighbours"
        path = folder / f"{video}_{_cache_key(positions, files)}.npz"
        if path.is_file():
            try:
                with np.load(path) as z:
                    return {k: z[k] for k in z.files}
            except (OSError, ValueError):
                pass  # unreadable cache file: recompute and overwrite it
    table = sdd_table(root, video)
    out = recover_video(positions, table)
    if path is not None:
        # A read-only cache folder must not break loading.
        with contextlib.suppress(OSError):
            _write_npz_atomic(path, out)
    return out


def load_nsp_split(
    root: str | os.PathLike | None = None,
    split: str = "test",
    with_neighbours: bool = True,
    with_goals: bool | None = None,
    cache: bool | str | os.PathLike = True,
) -> WindowBatch:
    """The NSP SDD windows of ``split`` (``"train"`` or ``"test"``) as a `WindowBatch`, pixels.

    Args:
        root: data root (see `nsp_env.paths.data_root`).
        split: which pickle.
        with_neighbours: recover windows and neighbours (spec 1.4); otherwise every agent is
            its own window without neighbours.
        with_goals: attach the 20 Y-net goals as ``goals_ynet [20, A, 2]`` (default: for test).
            They are paired by video name and checked agent for agent.
        cache: see `recover_video_cached`.

    Agent rows keep the pickle order, so row ``i`` is NSP agent number ``i`` (the pickle's
    index arrays). Agents whose window could not be recovered (hyang_3, nexus_0 and hyang_4
    have no matching per-frame table) have ``has_neighbours`` False and a window of their own.

    Units: positions in SDD image pixels (box centres), velocities px/s at dt = 0.4 s.
    """
    base = dataset_root(root)
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    videos = read_nsp_pickle(base / "sdd" / "nsp" / f"{split}.pickle")
    if with_goals is None:
        with_goals = split == "test"
    goals = read_ynet_goals(base / "sdd" / "nsp" / "goals_Ynet.pickle") if with_goals else {}
    if with_goals:
        goal_path = base / "sdd" / "nsp" / "goals_Ynet.pickle"
        nonempty = {v for v, p in videos.items() if len(p)}
        if set(goals) != nonempty:
            raise DatasetError(
                f"goal videos {sorted(set(goals) ^ nonempty)} do not pair with the {split} "
                "pickle's videos",
                goal_path,
                fix="use goals_Ynet.pickle with the NSP test split only",
            )
    batches = []
    for video, pos in videos.items():
        if len(pos) == 0:
            continue
        g = None
        if with_goals:
            oracle, gl = goals[video]
            goal_path = base / "sdd" / "nsp" / "goals_Ynet.pickle"
            if len(oracle) != len(pos) or not check_goal_alignment(pos, oracle, gl).all():
                raise DatasetError(
                    f"goals of {video} are not aligned with its windows (agent count or oracle "
                    "goal != nearest of the 20)",
                    goal_path,
                    fix="use the goals_Ynet.pickle released with this test.pickle",
                )
            g = gl
        n = len(pos)
        if with_neighbours:
            rec = recover_video_cached(base, video, pos, cache)
            nb = {k[3:]: v for k, v in rec.items() if k.startswith("nb_")}
            start_frame = np.where(rec["start_time"] >= 0, rec["start_time"] * SDD_FRAME_STEP, -1)
            b = WindowBatch.from_numpy(
                positions=pos,
                units="px",
                scene_names=[video],
                scene_index=np.zeros(n, np.int64),
                window_id=rec["window"],
                start_frame=start_frame,
                track_id=rec["track"],
                has_neighbours=rec["has_neighbours"],
                neighbours=nb,
                goals_ynet=g,
                frame_step=SDD_FRAME_STEP,
            )
        else:
            b = WindowBatch.from_numpy(
                positions=pos,
                units="px",
                scene_names=[video],
                scene_index=np.zeros(n, np.int64),
                window_id=np.arange(n),
                goals_ynet=g,
                frame_step=SDD_FRAME_STEP,
            )
        batches.append(b)
    return WindowBatch.concat(batches)
