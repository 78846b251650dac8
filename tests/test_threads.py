"""``CrowdConfig(deterministic=True)``: the same seeded episode is bitwise identical under 1
and 2 torch threads (issue 23, item 9), and the caller's thread count is left as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env import crowd_v0
from nsp_env.env import CrowdConfig

# plaza, 50 agents, 4 learned, these actions: without the option, 1 and 2 threads first
# differed at step 72 on the 2-core development machine (an addmm in an NSP network layer).
STEPS = 76


def episode(threads: int, config: CrowdConfig) -> list[np.ndarray]:
    """The global state after every step, with torch on ``threads`` threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        env = crowd_v0.parallel_env(scene="plaza", n_agents=50, learned_agents=4, config=config)
        observations, _ = env.reset(seed=0)
        rng = np.random.default_rng(1)
        record = [np.concatenate([observations[a] for a in env.agents])]
        for _ in range(STEPS):
            actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            observations, rewards, *_ = env.step(actions)
            assert torch.get_num_threads() == threads  # restored after each call
            record.append(env.state().copy())
            record.append(np.asarray([rewards[a] for a in sorted(rewards)]))
            record.extend(observations[a] for a in sorted(observations))
        return record
    finally:
        torch.set_num_threads(before)


def test_deterministic_episode_does_not_depend_on_the_thread_count() -> None:
    config = CrowdConfig(n_agents=50, deterministic=True)
    one, two = episode(1, config), episode(2, config)
    assert len(one) == len(two)
    for i, (a, b) in enumerate(zip(one, two, strict=True)):
        assert np.array_equal(a, b), i


@pytest.mark.parametrize("value", [1, "yes", None])
def test_deterministic_must_be_a_bool(value) -> None:
    with pytest.raises(ValueError, match="deterministic must be True or False"):
        CrowdConfig(deterministic=value)


def test_steps_run_on_one_thread_and_restore_the_callers_count(monkeypatch) -> None:
    env = crowd_v0.parallel_env(
        scene="plaza", n_agents=6, config=CrowdConfig(n_agents=6, deterministic=True)
    )
    seen = []
    source = env.sim.crowd_model
    original = source.parameters

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return original(*args, **kwargs)

    monkeypatch.setattr(source, "parameters", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        env.reset(seed=0)
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert seen and set(seen) == {1} and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
