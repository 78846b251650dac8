"""The receding-window re-warm fed frame by frame equals the one-shot re-warm, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.scenes.builtin import FLOOR, FLOOR_WALL_LABELS
from nsp_env.scenes.scene import Scene
from policies.nsp import NSPParameterSource


def _scene() -> Scene:
    # A 12 m x 12 m floor: 24 agents meet, so there are neighbour pairs (k_nj) to compare.
    labels = np.full((300, 300), FLOOR, dtype=np.uint8)
    everywhere = np.ones(labels.shape, dtype=bool)
    return Scene("floor", labels, FLOOR_WALL_LABELS, 0.04, everywhere, everywhere)


def _run(incremental: bool, steps: int = 50, resets: tuple[int, ...] = (20, 30, 47)):
    """Per-step (tau, k, positions) and the LSTM steps each `parameters` call ran."""
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd")).eval()
    source = NSPParameterSource(model, incremental_warm=incremental)
    lstm_steps = [0]  # [0]: the warm-ups before the first step, not counted
    counting = [False]  # inside `sim.step` only (not the warm-ups of reset / reset_agents)
    step_fn = source.inference.encoders.step

    def counted(*args):
        lstm_steps[-1] += counting[0]
        return step_fn(*args)

    source.inference.encoders.step = counted
    sim = CrowdSimulator(_scene(), CrowdConfig(n_agents=24, max_steps=10**6), crowd_model=source)
    sim.reset(seed=3)
    out = []
    for t in range(steps):
        if t in resets:  # per-agent resets with 2, 0 and 5 frames of the shadow warm-up fed
            agents = torch.zeros(1, 24, dtype=torch.bool)
            agents[0, ::5] = True
            source.reset_agents(sim.state, agents)
        lstm_steps.append(0)
        counting[0] = True
        o = sim.step()
        counting[0] = False
        out.append((o.physics.parameters.tau, o.physics.parameters.k_pair, sim.state.position))
    return out, lstm_steps[1:]


def test_incremental_rewarm_is_bit_identical_and_spreads_the_work():
    fast, fast_steps = _run(True)
    slow, slow_steps = _run(False)
    for t, (a, b) in enumerate(zip(fast, slow, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y), f"step {t} differs"
    # One-shot: 7 LSTM steps every 12th step; incremental: at most 2 on any step, same total.
    assert max(slow_steps) == 7 and max(fast_steps) <= 2
    assert sum(fast_steps) == sum(slow_steps)


def test_short_window_falls_back_to_the_one_shot_warm():
    model = NSPModel(NSPConfig.for_dataset("sdd")).eval()
    # The next window's first frame must be known before the window ends: window >= obs_len.
    assert not NSPParameterSource(model, window=4).incremental_warm
    assert NSPParameterSource(model, window=8).incremental_warm


@pytest.mark.parametrize("window", [8, 12])
def test_incremental_rewarm_matches_for_other_windows(window):
    def run(incremental):
        torch.manual_seed(0)
        model = NSPModel(NSPConfig.for_dataset("sdd")).eval()
        source = NSPParameterSource(model, window=window, incremental_warm=incremental)
        sim = CrowdSimulator(
            _scene(), CrowdConfig(n_agents=10, max_steps=10**6), crowd_model=source
        )
        sim.reset(seed=1)
        return [sim.step().physics.parameters.tau for _ in range(2 * window + 3)]

    for a, b in zip(run(True), run(False), strict=True):
        assert torch.equal(a, b)


def _run_env_resets(incremental: bool, steps: int = 40, restarts: tuple[int, ...] = (6, 9, 23)):
    """Positions of 3 crowds where one environment restarts (a vector env's autoreset) at
    steps with 1, 4 and 6 frames of the next window's warm-up fed."""
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd")).eval()
    source = NSPParameterSource(model, incremental_warm=incremental)
    sim = CrowdSimulator(
        _scene(), CrowdConfig(n_agents=8, max_steps=10**6), n_envs=3, crowd_model=source
    )
    sim.reset(seed=5)
    out = []
    for t in range(steps):
        if t in restarts:
            which = torch.tensor([t % 3 == 0, t % 3 == 1, t % 3 == 2])
            sim.reset_envs(which, [torch.Generator().manual_seed(t + e) for e in range(3)])
        sim.step()
        out.append(sim.state.position.clone())
    return out


def test_incremental_rewarm_follows_environment_restarts_bit_for_bit():
    """Autoresets replace some environments' histories mid-window (`NSPCrowdModel.reset` with
    an env mask, and the step where they skip a frame): the shadow warm-up is recomputed from
    the history, so the run equals the one-shot re-warm's."""
    fast, slow = _run_env_resets(True), _run_env_resets(False)
    for t, (a, b) in enumerate(zip(fast, slow, strict=True)):
        assert torch.equal(a, b), f"step {t} differs"
