"""Versioned public entry point, as in PettingZoo's ``pistonball_v6``.

from nsp_env import crowd_v0
env = crowd_v0.parallel_env(scene="plaza", n_agents=100, render_mode="rgb_array")
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from nsp_env.env.parallel_env import CrowdEnv


def parallel_env(**kwargs: Any) -> CrowdEnv:
    """The crowd as a PettingZoo ``ParallelEnv`` (arguments: `CrowdEnv`)."""
    return CrowdEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The crowd as an AEC env (agents act in turn; the step happens after the last one)."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """AEC env with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
