"""A video's crowd at one moment (`nsp_env.datasets.snapshot`) and the demo started from it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nsp_env.datasets.neighbours import AgentTable
from nsp_env.datasets.snapshot import busiest_time, observed_crowd, scene_table
from nsp_env.datasets.windows import PEDESTRIAN, SDD_CLASSES


def _table() -> AgentTable:
    """Track 1: steps 0-9; track 2: steps 2-12; track 3 (a biker): 0-12; track 4: 5-8, 10-14."""
    rows = []
    for track, steps, label in [
        (1, range(0, 10), PEDESTRIAN),
        (2, range(2, 13), PEDESTRIAN),
        (3, range(0, 13), SDD_CLASSES["Biker"]),
        (4, [*range(5, 9), *range(10, 15)], PEDESTRIAN),
    ]:
        rows += [(track, t, 100.0 * track + t, 7.0 * t, label) for t in steps]
    track, time, x, y, label = (np.array(c) for c in zip(*rows, strict=True))
    shuffle = np.random.default_rng(0).permutation(len(time))  # build() sorts the rows
    return AgentTable.build(
        "toy",
        time[shuffle],
        12 * time[shuffle],
        track[shuffle],
        np.stack([x, y], 1)[shuffle],
        label[shuffle],
        "px",
        12,
        "raw",
    )


def test_observed_crowd_takes_tracks_seen_over_all_eight_frames() -> None:
    table = _table()
    histories, tracks = observed_crowd(table, 9)
    assert tracks.tolist() == [1, 2]  # 3 is a biker; 4 has a gap at step 9
    assert histories.shape == (2, 8, 2)
    np.testing.assert_array_equal(histories[0, :, 0], 100.0 + np.arange(2, 10))
    np.testing.assert_array_equal(histories[1, :, 1], 7.0 * np.arange(2, 10))
    _, with_bikers = observed_crowd(table, 9, classes=(PEDESTRIAN, SDD_CLASSES["Biker"]))
    assert with_bikers.tolist() == [1, 2, 3]
    # Only the window ending at step 9 holds two fully observed pedestrians.
    assert busiest_time(table) == 9
    with pytest.raises(ValueError, match="nobody of classes .* ending at step 5"):
        observed_crowd(table, 5)


@pytest.mark.data
@pytest.mark.parametrize(
    "scene, sampler", [("sdd/coupa_0", "goals_sdd"), ("eth_ucy/zara2", "goals_eth_ucy_zara2")]
)
def test_demo_starts_from_a_real_crowd(
    data_root: Path, tmp_path: Path, scene: str, sampler: str
) -> None:
    command = [sys.executable, "-m", "nsp_env.cli", "demo", "--scene", scene, "--from-data"]
    options = ["--steps", "5", "--no-video", "--data", str(data_root), "--out", str(tmp_path)]
    result = subprocess.run([*command, *options], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    start = summary["start"]
    assert start["goal_sampler"] == sampler
    assert summary["agents"] == len(start["tracks"]) >= 5


@pytest.mark.data
def test_scene_table_is_in_map_pixels(data_root: Path) -> None:
    """The zara2 crowd of the Social-GAN file lies on the zara2 map (through the homography)."""
    from nsp_env.scenes import load_scene

    table = scene_table("eth_ucy/zara2", data_root)
    assert table.units == "px" and table.source == "sgan"
    scene = load_scene("eth_ucy/zara2", root=data_root)
    height, width = scene.labels.shape
    inside = (table.xy >= 0).all(1) & (table.xy[:, 0] < width) & (table.xy[:, 1] < height)
    assert inside.mean() > 0.99
    assert scene.is_walkable(table.xy[inside]).mean() > 0.95
    with pytest.raises(ValueError, match="no annotated crowd for scene 'plaza'"):
        scene_table("plaza", data_root)


def test_demo_from_data_refuses_a_scene_without_annotations() -> None:
    refused = subprocess.run(
        [sys.executable, "-m", "nsp_env.cli", "demo", "--scene", "plaza", "--from-data"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert refused.returncode == 2 and "no annotated crowd for scene 'plaza'" in refused.stderr
    assert "Traceback" not in refused.stderr
