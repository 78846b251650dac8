"""Crossing windows (`nsp_env.training.crossings`): real tracks rotated onto a common meeting point,
the overlap loss on hand-made pairs, and the stage-2 term wired into `train_stage`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.datasets.windows import WindowBatch
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import FixedTheta, rollout_windows
from nsp_env.physics.environment import ObstacleField
from nsp_env.training.crossings import (
    CROSSING_FORCES,
    MEET_FRAMES,
    crossing_windows,
    moving_agents,
    overlap_depths,
    overlap_loss,
    pair_collision_rate,
)
from nsp_env.training.trainer import StageConfig, train_stage

TWO_R = torch.tensor([30.0])  # px, one scene


def straight_tracks(n: int = 12, seed: int = 0) -> WindowBatch:
    """``n`` lone pedestrians on straight lines at 20-60 px/s, plus one standing still."""
    rng = np.random.default_rng(seed)
    t = np.arange(20)[:, None] * 0.4
    rows = []
    for _ in range(n):
        start = rng.uniform(0, 500, 2)
        heading = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(20, 60)
        rows.append(start + t * speed * np.array([np.cos(heading), np.sin(heading)]))
    rows.append(np.full((20, 2), 250.0))  # standing: never used
    positions = np.stack(rows).astype(np.float32)
    a = positions.shape[0]
    return WindowBatch.from_numpy(positions, "px", ("toy",), np.zeros(a, np.int64), np.arange(a))


def test_only_moving_tracks_are_used() -> None:
    source = straight_tracks()
    assert moving_agents(source, 10.0).tolist() == list(range(12))


def test_crossing_windows_meet_and_keep_the_tracks_shape() -> None:
    source = straight_tracks()
    jitter = 20.0
    batch = crossing_windows(source, 50, 3, torch.Generator().manual_seed(0), jitter, 10.0)
    assert batch.num_agents == 150 and batch.num_windows == 50
    # A rotation and a shift keep every step length of the source track.
    steps = torch.linalg.vector_norm(torch.diff(batch.positions, dim=1), dim=-1)
    source_steps = torch.linalg.vector_norm(torch.diff(source.positions, dim=1), dim=-1)
    match = (steps[:, None] - source_steps[None, :12]).abs().amax(-1).amin(1)
    assert float(match.max()) < 1e-3
    # The agents of a window are within 2 x jitter of each other at some meeting frame.
    p = batch.positions.view(50, 3, 20, 2)
    gaps = torch.linalg.vector_norm(p[:, :, None] - p[:, None], dim=-1)  # [W, M, M, T]
    spread = gaps.amax((1, 2))  # [W, T]
    meets = spread[:, MEET_FRAMES[0] : MEET_FRAMES[1] + 1].amin(1)
    assert float(meets.max()) <= 2 * jitter + 1e-3


def test_crossing_edges_are_the_window_mates_at_every_frame() -> None:
    batch = crossing_windows(straight_tracks(), 4, 3, torch.Generator().manual_seed(1), 20.0, 10.0)
    assert batch.num_edges == 12 * 20 * 2
    assert bool(batch.neighbour_is_predicted.all())
    same_window = batch.window_id[batch.neighbour_agent] == batch.window_id[batch.neighbour_index]
    assert bool(same_window.all())
    assert bool((batch.neighbour_agent != batch.neighbour_index).all())
    truth = batch.positions[batch.neighbour_index, batch.neighbour_frame]
    assert torch.equal(batch.neighbour_positions, truth)
    assert torch.equal(batch.neighbour_counts(), torch.full((12, 20), 2))


def test_crossing_windows_are_seeded() -> None:
    source = straight_tracks()
    a = crossing_windows(source, 5, 3, torch.Generator().manual_seed(3), 20.0, 10.0)
    b = crossing_windows(source, 5, 3, torch.Generator().manual_seed(3), 20.0, 10.0)
    assert torch.equal(a.positions, b.positions)


def two_agents(distance_px: float) -> tuple[WindowBatch, torch.Tensor]:
    """A window of two predicted agents and a prediction holding them ``distance_px`` apart."""
    positions = np.zeros((2, 20, 2), np.float32)
    positions[1, :, 0] = 100.0
    neighbours = {
        "positions": np.zeros((40, 2)),
        "velocities": np.zeros((40, 2)),
        "agent": np.repeat([0, 1], 20),
        "frame": np.tile(np.arange(20), 2),
        "is_predicted": np.ones(40, bool),
        "index": np.repeat([1, 0], 20),
        "class": np.ones(40, np.int64),
    }
    batch = WindowBatch.from_numpy(
        positions,
        "px",
        ("toy",),
        np.zeros(2, np.int64),
        np.zeros(2, np.int64),
        neighbours=neighbours,
    )
    pred = torch.zeros(2, 12, 2)
    pred[1, :, 0] = distance_px
    return batch, pred


def test_overlap_loss_analytic() -> None:
    batch, pred = two_agents(20.0)
    # 2 edges x 12 frames x (30 - 20)^2 over 2 x 12 x 2 coordinates
    assert float(overlap_loss(pred, batch, TWO_R)) == pytest.approx(2 * 12 * 100 / 48, rel=1e-5)
    assert float(overlap_depths(pred, batch, TWO_R).max()) == pytest.approx(10.0, rel=1e-5)
    assert pair_collision_rate(pred, batch, TWO_R) == 1.0
    far_batch, far = two_agents(31.0)
    assert float(overlap_loss(far, far_batch, TWO_R)) == 0.0
    assert pair_collision_rate(far, far_batch, TWO_R) == 0.0


def test_repulsion_lowers_the_crossing_collision_rate() -> None:
    """The crossings are a collision course: constant k_nj = 100 collides less than k_nj = 0."""
    batch = crossing_windows(
        straight_tracks(40), 80, 3, torch.Generator().manual_seed(0), 60.0, 10.0
    )
    config = NSPConfig.for_dataset("sdd")
    rates = []
    for k in (0.0, 100.0):
        pred = rollout_windows(
            FixedTheta(0.5, k, 0.0), batch, forces=CROSSING_FORCES, config=config
        )
        rates.append(pair_collision_rate(pred, batch, TWO_R))
    assert rates[0] > 0.3
    assert rates[1] < 0.8 * rates[0]


def test_crowd_weight_trains_and_logs_the_crossings(tmp_path) -> None:
    source = straight_tracks(40)
    model = NSPModel(NSPConfig.for_dataset("sdd"))
    cfg = StageConfig(
        stage="collision", epochs=1, batch_agents=64, crowd_weight=1.0, crowd_windows=4
    )
    fields = {0: ObstacleField(np.zeros((600, 600), bool), np.zeros((600, 600), bool))}
    best = train_stage(
        model, source, source, fields, cfg, tmp_path, collision_distance={"toy": 30.0}
    )
    assert best["epoch"] == 0
    header = (tmp_path / "log.csv").read_text().splitlines()[0]
    assert "val_crossing_overlap_px" in header and "val_crossing_rcol" in header
