"""NSPCrowdModel.reset(env_mask): an autoreset re-warms the LSTMs of the restarted
environments' agents only; the other environments run on as if nothing had happened."""

from __future__ import annotations

import torch

from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.models.config import NSPConfig
from nsp_env.models.crowd_model import NSPCrowdModel
from nsp_env.models.networks import NSPModel
from nsp_env.scenes import load_scene

N = 6


def _simulator(model: NSPModel) -> CrowdSimulator:
    config = CrowdConfig(n_agents=N, on_goal="respawn", max_steps=1000)
    return CrowdSimulator(
        load_scene("plaza"),
        config,
        n_envs=3,
        crowd_model=NSPCrowdModel(model),
        force_config=model.config.force_config(),
    )


def test_restarting_one_environment_leaves_the_others_untouched() -> None:
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd"))  # random weights: the checkpoint is not needed
    a, b = _simulator(model), _simulator(model)
    a.reset(seed=1)
    b.reset(seed=1)
    for _ in range(5):  # mid-window: the LSTMs carry 5 steps of memory
        a.step()
        b.step()
    generators = [torch.Generator().manual_seed(s) for s in (7, 8, 9)]
    a.reset_envs(torch.tensor([False, True, False]), generators)
    restarted = a.state.position[1].clone()
    for _ in range(4):
        a.step()
        b.step()
    # Environments 0 and 2 are bit for bit (to float rounding) the run without the restart:
    # before, every agent's LSTMs were re-warmed on its history and lost their memory.
    for e in (0, 2):
        torch.testing.assert_close(a.state.position[e], b.state.position[e], atol=1e-4, rtol=0)
    # Environment 1 restarted from new starts, warmed on straight histories at them, as a full
    # reset warms every agent.
    assert (a.state.position[1] - restarted).norm(dim=-1).max() > 1.0
    fresh = NSPCrowdModel(model)
    state = a.crowd_model  # the partially reset model, after its steps
    assert isinstance(state, NSPCrowdModel) and state._history.shape == (3 * N, 8, 2)
    sim = _simulator(model)
    sim.reset(seed=1)
    sim.state = sim.state.replace(
        position=a.state.position.clone(), velocity=a.state.velocity.clone()
    )
    fresh.reset(sim.state)
    mask = torch.tensor([False, True, False])
    state.reset(sim.state, mask)
    rows = mask.repeat_interleave(N)
    for mine, full in zip(state.encoder_state, fresh.encoder_state, strict=True):
        torch.testing.assert_close(mine[:, rows], full[:, rows])
        assert not torch.allclose(mine[:, ~rows], full[:, ~rows])
