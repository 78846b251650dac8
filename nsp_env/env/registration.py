"""Gymnasium registration of the single-agent crowd navigation env (run on ``import nsp_env``).

    import gymnasium, nsp_env
    env = gymnasium.make("nsp_env/CrowdNav-v0", scene="corridor", n_background=20)

    envs = gymnasium.make_vec("nsp_env/CrowdNav-v0", num_envs=64,
                              vectorization_mode="vector_entry_point", scene="corridor")

gives `CrowdNavVectorEnv` (B environments in one batched simulator step). Without importing
nsp_env first, ``gymnasium.make("nsp_env:nsp_env/CrowdNav-v0")`` imports it.
"""

from __future__ import annotations

import gymnasium

from nsp_env.env.crowdnav import CrowdNavEnv

__all__ = ["CROWDNAV_ID", "CrowdNavEnv", "register_envs"]

CROWDNAV_ID = "nsp_env/CrowdNav-v0"


def register_envs() -> None:
    """Register ``nsp_env/CrowdNav-v0`` with its vector entry point (idempotent). The env
    truncates at its own ``max_steps``, so no TimeLimit wrapper is added."""
    if CROWDNAV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=CROWDNAV_ID,
        entry_point="nsp_env.env.crowdnav:CrowdNavEnv",
        vector_entry_point="nsp_env.env.vector_env:CrowdNavVectorEnv",
        disable_env_checker=False,
    )


register_envs()
