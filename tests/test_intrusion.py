"""The stage-2 intrusion loss l_col (`nsp_env.training.trainer.intrusion_loss`): analytic values on
hand-made windows, zero for the ground truth, and a gradient that reaches the Collision-Network."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.datasets.windows import WindowBatch
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import Forces, rollout_windows
from nsp_env.training.trainer import StageConfig, intrusion_loss, mean_intrusion, train_stage

TWO_R = torch.tensor([30.0])  # px, one scene


def one_agent_beside_a_post(gt_distance: float) -> WindowBatch:
    """One pedestrian walking along y = gt_distance past a context neighbour standing at the
    origin's x-offset 0 (the same x as the pedestrian at every frame), 20 frames."""
    t = np.arange(20, dtype=np.float64)
    positions = np.stack([100 + 4 * t, np.full(20, gt_distance)], -1)[None]  # [1, 20, 2]
    neighbour = {
        # the post moves with the pedestrian's x, so the ground-truth distance is constant
        "positions": np.stack([100 + 4 * t, np.zeros(20)], -1),
        "velocities": np.zeros((20, 2)),
        "agent": np.zeros(20, np.int64),
        "frame": np.arange(20, dtype=np.int64),
        "is_predicted": np.zeros(20, bool),
        "index": np.full(20, -1, np.int64),
        "class": np.full(20, -1, np.int64),
    }
    return WindowBatch.from_numpy(
        positions,
        "px",
        ("toy",),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        neighbours=neighbour,
    )


def shifted_prediction(batch: WindowBatch, dy: float) -> torch.Tensor:
    pred = batch.positions[:, 8:].clone()
    pred[..., 1] += dy
    return pred


def test_ground_truth_scores_zero() -> None:
    batch = one_agent_beside_a_post(20.0)
    pred = batch.positions[:, 8:]
    assert float(intrusion_loss(pred, batch, TWO_R)) == pytest.approx(0.0, abs=1e-6)
    assert mean_intrusion(pred, batch, TWO_R) == pytest.approx(0.0, abs=1e-3)


def test_closer_than_the_ground_truth_inside_2r_is_penalised() -> None:
    batch = one_agent_beside_a_post(20.0)
    pred = shifted_prediction(batch, -5.0)  # 15 px from the neighbour instead of 20
    # 12 frames x 5^2 px^2 over 12 x 2 predicted coordinates
    assert float(intrusion_loss(pred, batch, TWO_R)) == pytest.approx(12 * 25 / 24, rel=1e-4)
    assert mean_intrusion(pred, batch, TWO_R) == pytest.approx(5.0, rel=1e-4)
    # moving away from the neighbour costs nothing here (l_traj sees it)
    assert float(intrusion_loss(shifted_prediction(batch, 5.0), batch, TWO_R)) == 0.0


def test_only_the_part_inside_2r_counts() -> None:
    batch = one_agent_beside_a_post(40.0)  # the real pedestrian kept 40 px > 2r = 30 px
    assert float(intrusion_loss(shifted_prediction(batch, -5.0), batch, TWO_R)) == 0.0
    pred = shifted_prediction(batch, -15.0)  # 25 px: 5 px inside 2r
    assert mean_intrusion(pred, batch, TWO_R) == pytest.approx(5.0, rel=1e-4)


def test_intrusion_gradient_reaches_the_collision_network() -> None:
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd"))
    t = np.arange(20, dtype=np.float64)
    # a pedestrian walking straight at a context neighbour that the real one kept 28 px from
    walker = np.stack([100 + 6 * t, np.full(20, 200.0)], -1)
    post = np.stack([np.full(20, 100 + 6 * 14.0), np.full(20, 228.0)], -1)
    batch = WindowBatch.from_numpy(
        walker[None],
        "px",
        ("toy",),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        neighbours={
            "positions": post,
            "velocities": np.zeros((20, 2)),
            "agent": np.zeros(20, np.int64),
            "frame": np.arange(20, dtype=np.int64),
            "is_predicted": np.zeros(20, bool),
            "index": np.full(20, -1, np.int64),
            "class": np.full(20, -1, np.int64),
        },
    )
    # goal on the far side of the post, straight through it
    goals = torch.tensor([[100 + 6 * 19.0, 228.0]])
    pred = rollout_windows(
        model,
        batch,
        goals,
        teacher_forced=True,
        fields=None,
        forces=Forces(collision=True, environment=False),
    )
    loss = intrusion_loss(pred, batch, TWO_R)
    assert float(loss.detach()) > 0
    loss.backward()
    grads = [p.grad for p in model.collision.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)


def test_positive_weight_needs_the_collision_distances(tmp_path) -> None:
    batch = one_agent_beside_a_post(20.0)
    cfg = StageConfig(stage="collision", epochs=1, collision_weight=1.0)
    with pytest.raises(ValueError, match="collision_distance"):
        train_stage(NSPModel(NSPConfig()), batch, batch, {}, cfg, tmp_path)
    with pytest.raises(ValueError, match=">= 0"):
        train_stage(
            NSPModel(NSPConfig()),
            batch,
            batch,
            {},
            StageConfig(stage="collision", collision_weight=-1.0),
            tmp_path,
        )


@pytest.mark.data
@pytest.mark.slow
def test_k_probe_smoke(data_root) -> None:
    """The k probe behind docs/nsp.md's table runs and ranks ADE by k on a few windows."""
    from nsp_env.experiments.k_probe import probe

    rows = probe("sdd", [0.01, 50.0], agents=60)
    by_k = {r["k"]: r for r in rows}
    assert by_k["ground truth"]["val_ade_px"] == 0.0
    assert by_k["50"]["val_ade_px"] > by_k["0.01"]["val_ade_px"]
