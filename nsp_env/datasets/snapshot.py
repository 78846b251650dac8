"""The crowd of a video at one moment: every agent observed over the last 8 frames.

A crowd can start from such a snapshot instead of random positions (the ``histories_px`` reset
option: each agent at its last observed position and velocity, NSP's LSTMs warmed up on its
8 frames), with destinations from a goal sampler (`nsp_env.goals.sampler.start_from_windows`).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from nsp_env.datasets.neighbours import AgentTable
from nsp_env.datasets.sgan import TEST_SCENE_FOLD
from nsp_env.datasets.windows import PEDESTRIAN


def scene_table(scene_name: str, root: str | os.PathLike | None = None) -> AgentTable:
    """The annotated crowd of a scene's video, in the scene map's pixels.

    ``sdd/<video>``: its raw annotations when present, else its TrajNet file. ``eth_ucy/<scene>``:
    the Social-GAN test file of that scene (metres, mapped to pixels with the homography).
    """
    from nsp_env.datasets.sdd_raw import load_raw_table, raw_dir
    from nsp_env.datasets.sgan import load_homography, read_sgan_file, sgan_files, sgan_scene
    from nsp_env.datasets.trajnet import load_trajnet_table

    dataset, _, name = scene_name.partition("/")
    if dataset == "sdd":
        if (raw_dir(root) / f"{name}.txt").is_file():
            return load_raw_table(name, root)
        return load_trajnet_table(name, root)
    if dataset == "eth_ucy" and name in TEST_SCENE_FOLD:
        files = [
            f for f in sgan_files(root, TEST_SCENE_FOLD[name], "test") if sgan_scene(f.stem) == name
        ]
        table = read_sgan_file(files[0])
        xy = np.asarray(load_homography(name, root).world_to_pixel(table.xy), dtype=np.float64)
        return dataclasses.replace(table, xy=xy, units="px")
    raise ValueError(
        f"no annotated crowd for scene {scene_name!r}: use sdd/<video> or eth_ucy/<scene> with "
        f"a scene in {', '.join(TEST_SCENE_FOLD)}"
    )


def goal_sampler_name(scene_name: str) -> str:
    """The shipped goal sampler for pedestrians of ``scene_name``: ``goals_sdd`` on SDD, the
    sampler of the leave-one-out fold that held the scene out on ETH/UCY."""
    dataset, _, name = scene_name.partition("/")
    if dataset != "eth_ucy":
        return "goals_sdd"
    if name not in TEST_SCENE_FOLD:
        raise ValueError(
            f"no goal sampler holds out ETH/UCY scene {name!r}; "
            f"scenes: {', '.join(TEST_SCENE_FOLD)}"
        )
    return f"goals_eth_ucy_{TEST_SCENE_FOLD[name]}"


def _window_ends(table: AgentTable, obs_len: int, classes: tuple[int, ...]) -> np.ndarray:
    """Rows that end ``obs_len`` consecutive steps of one track of the given classes.

    The table is sorted by (track, time) with unique (track, time), so row r ends such a run
    exactly when row r - obs_len + 1 is the same track ``obs_len - 1`` steps earlier.
    """
    lag = obs_len - 1
    if table.time.shape[0] <= lag:
        return np.zeros(0, dtype=np.int64)
    same = table.track[lag:] == table.track[:-lag]
    consecutive = table.time[lag:] - table.time[:-lag] == lag
    wanted = np.isin(table.label[lag:], classes)
    return np.flatnonzero(same & consecutive & wanted) + lag


def busiest_time(
    table: AgentTable, obs_len: int = 8, classes: tuple[int, ...] = (PEDESTRIAN,)
) -> int:
    """The time step (0.4 s units) at which the most agents have ``obs_len`` observed frames."""
    ends = _window_ends(table, obs_len, classes)
    if ends.size == 0:
        raise ValueError(
            f"{table.video}: no agent of classes {classes} is observed for {obs_len} "
            "consecutive frames"
        )
    times = table.time[ends]
    values, counts = np.unique(times, return_counts=True)
    return int(values[np.argmax(counts)])  # the earliest of the busiest


def observed_crowd(
    table: AgentTable,
    time: int,
    obs_len: int = 8,
    classes: tuple[int, ...] = (PEDESTRIAN,),
) -> tuple[np.ndarray, np.ndarray]:
    """``(histories [A, obs_len, 2], tracks [A])``: every agent of ``classes`` present at each
    of the steps ``time - obs_len + 1 .. time``, its positions in ``table.units``, by track id.
    """
    ends = _window_ends(table, obs_len, classes)
    ends = ends[table.time[ends] == time]
    if ends.size == 0:
        raise ValueError(
            f"{table.video}: nobody of classes {classes} is observed over the {obs_len} frames "
            f"ending at step {time}; try nsp_env.datasets.snapshot.busiest_time"
        )
    rows = ends[:, None] - np.arange(obs_len - 1, -1, -1)[None, :]  # [A, obs_len], time order
    return table.xy[rows], table.track[ends]
