"""The U-Net goal sampler (`nsp_env.goals.unet`): its pieces analytically, and end to end on a
tiny synthetic scene (loss falls, goals are walkable and seeded, checkpoint round trip)."""

from __future__ import annotations

import numpy as np
import torch

from nsp_env.goals.checkpoint import load_goal_sampler, save_goal_sampler
from nsp_env.goals.sampler import GoalSampler
from nsp_env.goals.unet import (
    GoalUNet,
    GoalUNetConfig,
    cell_offsets,
    distance_heatmaps,
    goal_target,
)
from nsp_env.scenes.scene import LabelSpec, Scene, Terrain

SMALL = GoalUNetConfig(cell_px=8.0, grid=16, ahead_px=32.0, channels=(8, 16), candidates=64)


def striped_scene() -> Scene:
    """400 x 400 px, free except an obstacle band at rows 0..99."""
    labels = np.zeros((400, 400), np.uint8)
    labels[:100] = 1
    specs = {
        0: LabelSpec(0, "free", Terrain.FREE, (200, 200, 200)),
        1: LabelSpec(1, "wall", Terrain.OBSTACLE, (0, 0, 0)),
    }
    free = labels == 0
    return Scene("striped", labels, specs, 0.04, free, free)


def walkers(n: int, seed: int = 0) -> torch.Tensor:
    """[n, 20, 2] straight walks along +x at 6 px / frame in the free half."""
    g = torch.Generator().manual_seed(seed)
    start = torch.stack(
        [torch.rand(n, generator=g) * 100 + 50, torch.rand(n, generator=g) * 150 + 200], -1
    )
    return start[:, None] + torch.tensor([6.0, 0.0]) * torch.arange(20.0)[None, :, None]


def test_target_is_a_normalised_gaussian_peaked_at_the_goal() -> None:
    offsets = cell_offsets(SMALL)
    goal = offsets[37][None]
    target = goal_target(goal, offsets, SMALL.sigma_goal_px)
    assert torch.allclose(target.sum(-1), torch.ones(1))
    assert int(target.argmax()) == 37


def test_heatmaps_follow_the_spec_formula() -> None:
    offsets = cell_offsets(SMALL)
    pos = torch.tensor([[[0.0, 0.0]]])
    hm = distance_heatmaps(pos, offsets, SMALL.grid)
    d = offsets.norm(dim=-1)
    assert torch.allclose(hm.flatten(), 2 * d / d.max())


def test_unet_trains_and_samples_walkable_seeded_goals(tmp_path) -> None:
    torch.manual_seed(0)
    model = GoalUNet(SMALL)
    sampler = GoalSampler(model, [striped_scene()])
    track = walkers(32)
    history, goal = track[:, :8], track[:, 19]
    index = torch.zeros(32, dtype=torch.int64)
    mirror = torch.zeros(32, dtype=torch.bool)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(model.batch_loss(sampler, history, goal, index, mirror).detach())
    for _ in range(30):
        loss = model.batch_loss(sampler, history, goal, index, mirror)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert float(loss.detach()) < 0.7 * first
    model.eval()
    goals = sampler.sample(history, index, 5, torch.Generator().manual_seed(1))
    again = sampler.sample(history, index, 5, torch.Generator().manual_seed(1))
    assert goals.shape == (5, 32, 2) and torch.equal(goals, again)
    assert (goals[..., 1] >= 100).float().mean() > 0.95  # k-means centres of walkable draws
    # trained on +x walks: the goals lie ahead of the last observed position
    assert float((goals[..., 0] - history[None, :, -1, 0]).median()) > 0
    path = save_goal_sampler(tmp_path / "unet.safetensors", model, {"note": "test"})
    loaded, card = load_goal_sampler(path)
    assert isinstance(loaded, GoalUNet) and card == {"note": "test"}
    reloaded = GoalSampler(loaded, [striped_scene()])
    assert torch.equal(reloaded.sample(history, index, 5, torch.Generator().manual_seed(1)), goals)
