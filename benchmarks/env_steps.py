"""Env-steps per second of the RL edges: what a training loop sees, observations included.

single  = `CrowdNavEnv` (one crowd per ``step``);
vector  = `CrowdNavVectorEnv` (B crowds in one batched simulator step, SAME_STEP autoreset);
sb3     = `CrowdNavSB3VecEnv` over the vector env (``step_async`` + ``step_wait``);
tensor  = `CrowdTensorEnv`, B crowds x 4 learned agents (rate counts crowd steps; x 4 for
          agent steps).

Scene corridor, 20 background pedestrians (the issue's set-up), episodes of at most 150
steps, uniform random actions from a seeded generator (finished episodes restart inside the
timed loop, as in training). Rate = B x steps / wall time, after a warm-up of 5 steps.
"""

from __future__ import annotations

import time

import numpy as np

APIS = ("single", "vector", "sb3", "tensor")
SETUP = {"scene": "corridor", "n_background": 20, "max_steps": 150}


def measure_env_steps(
    api: str, model: str, n_envs: int = 1, min_seconds: float = 2.0, min_steps: int = 20
) -> dict:
    """Env-steps/s of ``api`` with the ``model`` background ("sf25", "nsp", ...)."""
    from nsp_env.env import CrowdNavVectorEnv
    from nsp_env.env.crowdnav import CrowdNavEnv

    rng = np.random.default_rng(0)
    if api == "single":
        env = CrowdNavEnv(background_policy=model, **SETUP)
        env.reset(seed=0)
        n_envs = 1

        def step() -> None:
            _, _, terminated, truncated, _ = env.step(rng.uniform(-5, 5, 2).astype(np.float32))
            if terminated or truncated:
                env.reset()

    elif api in ("vector", "sb3"):
        envs = CrowdNavVectorEnv(n_envs, background_policy=model, **SETUP)
        if api == "vector":
            envs.reset(seed=0)

            def step() -> None:
                envs.step(rng.uniform(-5, 5, (n_envs, 2)).astype(np.float32))

        else:
            from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv

            venv = CrowdNavSB3VecEnv(envs)
            venv.seed(0)
            venv.reset()

            def step() -> None:
                venv.step_async(rng.uniform(-5, 5, (n_envs, 2)).astype(np.float32))
                venv.step_wait()

    elif api == "tensor":
        import torch

        from nsp_env.env import CrowdTensorEnv

        tensor = CrowdTensorEnv(
            n_envs, 4, background_policy=model, scene=SETUP["scene"],
            n_background=SETUP["n_background"] - 3, max_steps=SETUP["max_steps"],
        )  # fmt: skip
        tensor.reset(seed=0)
        generator = torch.Generator().manual_seed(0)

        def step() -> None:
            tensor.step(10 * torch.rand(n_envs, 4, 2, generator=generator) - 5)

    else:
        raise ValueError(f"api must be one of {APIS}, got {api!r}")
    for _ in range(5):
        step()
    steps, start = 0, time.perf_counter()
    while steps < min_steps or time.perf_counter() - start < min_seconds:
        step()
        steps += 1
    seconds = time.perf_counter() - start
    return {
        "api": api,
        "model": model,
        "B": n_envs,
        "steps": steps,
        "env_steps_per_s": round(n_envs * steps / seconds, 1),
        "ms_per_step": round(1e3 * seconds / steps, 3),
    }
