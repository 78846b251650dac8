"""Train Stable-Baselines3 PPO on the CrowdNav task and compare it with crowd-model agents.

One learned pedestrian crosses a crowd driven by the background policy (NSP when its checkpoint
is shipped, else the hand-tuned social force sf25). PPO trains through the vector env: B
environments of ``nsp_env/CrowdNav-v0`` in one batched simulator step (`CrowdNavVectorEnv`,
handed to SB3 by `CrowdNavSB3VecEnv`), on `CrowdNavEnv`'s own task (world-axes observations,
the default `RewardConfig`; ``VecNormalize`` scales them, and a small wrapper maps PPO's
[-1, 1] actions to the acceleration box). After training, the PPO agent and agents driven by
the crowd models' own forces (NSP-SFM and the social force, through the same action path: the
a_max box and the speed limit) walk the same evaluation episodes of one `CrowdNavEnv` (same
seeds, so the same starts, goals and crowd), and a markdown table reports success rate,
collision rate and mean time to goal.

    pip install -e ".[rl]"
    python examples/sb3_crowdnav.py --background sf25  # docs/crowdnav.md's table
    python examples/sb3_crowdnav.py --smoke            # seconds, for tests

Writes ``<out>/learning_curve.png``, ``<out>/results.json``, ``<out>/results.md`` and the
trained model ``<out>/ppo_crowdnav.zip``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from nsp_env.cli.smoke import parse_with_smoke
from nsp_env.env import CrowdConfig, CrowdNavVectorEnv
from nsp_env.env.crowdnav import CrowdNavEnv, default_background_policy

Act = Callable[[np.ndarray, CrowdNavEnv], np.ndarray]


#: The budget of ``--smoke``: every code path once, in seconds.
SMOKE = {"timesteps": 256, "eval_episodes": 2, "n_background": 6, "max_steps": 40}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=80_000, help="PPO training steps")
    p.add_argument("--eval-episodes", type=int, default=30, help="evaluation episodes per agent")
    p.add_argument("--out", type=Path, default=Path("crowdnav_ppo"), help="output folder")
    p.add_argument("--scene", default="corridor", help="scene (default: corridor)")
    p.add_argument("--n-background", type=int, default=20, help="background pedestrians")
    p.add_argument(
        "--background",
        default=None,
        help="background crowd model: nsp, sf25, sf50 (default: nsp if shipped, else sf25)",
    )
    p.add_argument("--max-steps", type=int, default=150, help="episode limit, steps of 0.4 s")
    p.add_argument("--n-envs", type=int, default=16, help="B, training envs in one batched step")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation seed")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    return parse_with_smoke(p, argv, SMOKE)


def env_kwargs(args: argparse.Namespace) -> dict:
    """Training (vector env) and evaluation (single env) share these, so the task is one."""
    return {
        "scene": args.scene,
        "n_background": args.n_background,
        "background_policy": args.background,
        "max_steps": args.max_steps,
        # CrowdNavEnv's task (the vector env defaults to the egocentric social-navigation one)
        "config": CrowdConfig(on_goal="respawn"),
    }


def unit_action_venv(venv):
    """``venv`` with actions in [-1, 1]^2 (PPO's Gaussian policy works there) scaled to the
    env's acceleration box [-a, a] m/s^2: ``RescaleAction`` for a VecEnv."""
    import gymnasium
    from stable_baselines3.common.vec_env import VecEnvWrapper

    high = venv.action_space.high.astype(np.float32)
    unit = gymnasium.spaces.Box(-1.0, 1.0, high.shape, np.float32)

    class _UnitActions(VecEnvWrapper):
        def __init__(self) -> None:
            super().__init__(venv, action_space=unit)

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(np.clip(actions, -1.0, 1.0) * high)

        def step_wait(self):
            return self.venv.step_wait()

        def reset(self):
            return self.venv.reset()

    return _UnitActions()


class LearningCurve:
    """SB3 callback body: (timestep, return, success, collided) of each finished episode."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, float, float, float]] = []

    def make_callback(self):
        from stable_baselines3.common.callbacks import BaseCallback

        curve = self

        class _Callback(BaseCallback):
            def _on_step(self) -> bool:
                for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                    if done and "episode" in info:
                        curve.rows.append(
                            (
                                self.num_timesteps,
                                float(info["episode"]["r"]),
                                float(info.get("is_success", False)),
                                float(info.get("collision_count", 0) > 0),
                            )
                        )
                return True

        return _Callback()

    def plot(self, path: Path, title: str) -> None:
        from nsp_env.experiments.plots import plot_learning_curve

        plot_learning_curve(self.rows, path, title)


def train(args: argparse.Namespace, curve: LearningCurve):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv

    # B environments in one batched simulator step; PPO seeds environment i with seed + i.
    venv = CrowdNavSB3VecEnv(CrowdNavVectorEnv(args.n_envs, **env_kwargs(args)))
    venv = unit_action_venv(VecMonitor(venv))
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    n_steps = int(max(16, min(256, args.timesteps // args.n_envs)))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(256, n_steps * args.n_envs),
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.0,
        policy_kwargs={"net_arch": [128, 128]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=args.timesteps, callback=curve.make_callback())
    venv.training = False
    return model, venv


def ppo_actor(model, venv) -> Act:
    def act(obs: np.ndarray, env: CrowdNavEnv) -> np.ndarray:
        action, _ = model.predict(venv.normalize_obs(obs[None]), deterministic=True)
        high = env.action_space.high
        return (np.clip(action[0], -1.0, 1.0) * high).astype(np.float32)

    return act


def crowd_model_actor(name: str, env: CrowdNavEnv) -> Callable[[], Act]:
    """An agent that follows the crowd model ``name``'s own NSP-SFM forces (F_goal + F_col +
    F_env at the current state), sent as its action; a fresh model per episode."""
    from nsp_env.crowd_models import make_crowd_model
    from policies import ForceModelPolicy

    def new_episode() -> Act:
        source, _ = make_crowd_model(name, env.scene, env.config)
        policy = ForceModelPolicy(source)
        mask = torch.zeros(1, env.config.n_agents, dtype=torch.bool)
        mask[0, 0] = True
        policy.reset(env.sim, mask, env.sim.generator)
        mpp = env.scene.metres_per_pixel

        def act(obs: np.ndarray, env: CrowdNavEnv) -> np.ndarray:
            accel = policy.act(env.sim, mask)[0, 0].double().numpy() * mpp
            return np.clip(accel, env.action_space.low, env.action_space.high).astype(np.float32)

        return act

    return new_episode


def evaluate(env: CrowdNavEnv, new_actor: Callable[[], Act], seeds: list[int]) -> dict:
    successes, collided, times, min_gaps = [], [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        act = new_actor()
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs, env))
            if terminated or truncated:
                break
        successes.append(bool(info["is_success"]))
        collided.append(info["collision_count"] > 0)
        if info["is_success"]:
            times.append(info["time_to_goal"])
        min_gaps.append(info["episode_min_distance"])
    return {
        "episodes": len(seeds),
        "success_rate": float(np.mean(successes)),
        "collision_rate": float(np.mean(collided)),
        "mean_time_to_goal_s": float(np.mean(times)) if times else None,  # no success: None
        "mean_min_distance_m": float(np.mean(min_gaps)),
    }


def markdown_table(results: dict[str, dict | None]) -> str:
    lines = [
        "| agent | success rate | collision rate | mean time to goal (s) |",
        "| --- | --- | --- | --- |",
    ]
    for name, r in results.items():
        if r is None:
            lines.append(f"| {name} | n/a | n/a | n/a |")
            continue
        ttg = r["mean_time_to_goal_s"]
        ttg = "-" if ttg is None else f"{ttg:.1f}"
        lines.append(f"| {name} | {r['success_rate']:.2f} | {r['collision_rate']:.2f} | {ttg} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    background = args.background or default_background_policy()
    args.background = background
    start = time.perf_counter()

    curve = LearningCurve()
    model, venv = train(args, curve)
    train_s = time.perf_counter() - start
    model.save(args.out / "ppo_crowdnav.zip")
    curve.plot(
        args.out / "learning_curve.png",
        f"PPO on CrowdNav-v0: {args.scene}, {args.n_background} background ({background}), "
        f"{args.timesteps} steps",
    )

    env = CrowdNavEnv(**env_kwargs(args))
    seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
    actor = ppo_actor(model, venv)
    results: dict[str, dict | None] = {"PPO": evaluate(env, lambda: actor, seeds)}
    from nsp_env.models.registry import shipped_checkpoints

    if "sdd" in shipped_checkpoints():
        results["NSP-SFM agent"] = evaluate(env, crowd_model_actor("nsp", env), seeds)
    else:
        results["NSP-SFM agent (checkpoint not shipped yet)"] = None
    results["social-force agent (sf25)"] = evaluate(env, crowd_model_actor("sf25", env), seeds)
    wall = time.perf_counter() - start

    table = markdown_table(results)
    settings = (
        f"scene {args.scene}, {args.n_background} background pedestrians driven by {background}, "
        f"max {args.max_steps} steps of 0.4 s; PPO {args.timesteps} timesteps "
        f"({len(curve.rows)} training episodes, {train_s:.0f} s); "
        f"{args.eval_episodes} evaluation episodes, seeds {seeds[0]}..{seeds[-1]}; "
        f"wall time {wall:.0f} s"
    )
    print(settings)
    print(table)
    (args.out / "results.md").write_text(settings + "\n\n" + table + "\n")
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "train_seconds": train_s,
        "wall_seconds": wall,
        "training_episodes": len(curve.rows),
        "eval_seeds": seeds,
        "results": results,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
