"""Train Stable-Baselines3 PPO through `CrowdNavVectorEnv`: B crowds in one batched step.

The social-navigation task (egocentric goal-frame observations in [-1, 1], CrowdNav's reward
values) needs no ``VecNormalize``; `CrowdNavSB3VecEnv` hands the vector env to SB3 as a
``VecEnv``. After training, the deterministic policy walks ``--eval-episodes`` episodes per
environment slot of a fresh vector env (seeds ``--eval-seed + b``) and a line reports success
rate, share of episodes with a contact and mean time to goal.

    pip install -e ".[rl]"
    python examples/sb3_vector_crowdnav.py --n-envs 64 --timesteps 200000 --out crowdnav_vec
    python examples/sb3_vector_crowdnav.py --smoke          # seconds: a CI check
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from nsp_env.cli.smoke import parse_with_smoke
from nsp_env.env import CrowdNavVectorEnv
from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv

#: The --smoke budget (CI); the defaults are the documented run.
SMOKE = {"timesteps": 256, "n_envs": 4, "eval_episodes": 4, "n_background": 6, "max_steps": 20}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=200_000, help="PPO env steps (all envs)")
    p.add_argument("--n-envs", type=int, default=64, help="B, crowds in one batched step")
    p.add_argument("--eval-episodes", type=int, default=100, help="evaluation episodes")
    p.add_argument("--scene", default="corridor")
    p.add_argument("--n-background", type=int, default=20)
    p.add_argument("--background", default="sf25", help="nsp, sf25, sf50")
    p.add_argument("--max-steps", type=int, default=150, help="episode limit, steps of 0.4 s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-seed", type=int, default=10_000)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=Path, default=Path("crowdnav_vec"))
    return parse_with_smoke(p, argv, SMOKE)


def make_envs(args: argparse.Namespace, n_envs: int) -> CrowdNavVectorEnv:
    return CrowdNavVectorEnv(
        n_envs,
        scene=args.scene,
        n_background=args.n_background,
        background_policy=args.background,
        max_steps=args.max_steps,
    )


def evaluate(model, args: argparse.Namespace) -> dict:
    """Deterministic policy over ``eval_episodes`` episodes (the first that end per slot)."""
    n = min(args.n_envs, args.eval_episodes)
    envs = make_envs(args, n)
    obs, _ = envs.reset(seed=args.eval_seed)
    successes, contacts, times = [], [], []
    while len(successes) < args.eval_episodes:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = envs.step(action)
        for i in np.flatnonzero(terminated | truncated):
            final = info["final_info"]
            successes.append(bool(final["is_success"][i]))
            contacts.append(int(final["collision_count"][i]) > 0)
            if successes[-1]:
                times.append(float(final["elapsed"][i]))
    return {
        "episodes": len(successes),
        "success_rate": float(np.mean(successes)),
        "episodes_with_contact": float(np.mean(contacts)),
        "mean_time_to_goal_s": float(np.mean(times)) if times else None,
    }


def main(argv: list[str] | None = None) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    venv = VecMonitor(CrowdNavSB3VecEnv(make_envs(args, args.n_envs)))
    n_steps = int(max(8, min(128, args.timesteps // args.n_envs)))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(1024, n_steps * args.n_envs),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - start
    result = {"timesteps": model.num_timesteps, "train_s": round(train_s, 1)}
    result.update(evaluate(model, args))
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "ppo_crowdnav_vec.zip")
    (args.out / "results.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
