"""Train a shared PPO policy for the learned pedestrians with RLlib (``ParallelPettingZooEnv``).

RLlib's ``ParallelPettingZooEnv`` exposes the PettingZoo ``CrowdEnv`` as an RLlib
``MultiAgentEnv``; ``policy_mapping_fn`` maps every agent to one RLModule, ``"shared"``
(parameter sharing), trained by PPO on RLlib's new API stack (RLModule / Learner / EnvRunner).
Agents that reach their goal leave the episode (RLlib handles agents that finish early); a
``MeanStdFilter`` connector normalises the observations. The env is `RLCrowd` (from
``sb3_supersuit.py`` beside this file): actions in [-1, 1] scaled to the acceleration box, and
the learned agents' speed limit.

    python -m venv --system-site-packages .venv-rllib && . .venv-rllib/bin/activate
    pip install -e ".[rllib]"        # ray[rllib], in its own virtualenv (see below)
    python examples/rllib_parallel.py --iterations 20 --out rllib_crowd
    python examples/rllib_parallel.py --ray-address auto ...   # join a running Ray cluster

RLlib pins its own gymnasium (ray 2.61: gymnasium 1.2.2), which would downgrade the project's, so
install the ``rllib`` extra in a virtual environment of its own (the ``ray`` extra, Ray core for
the experiment sweeps, does not pin gymnasium). Writes ``<out>/checkpoint/`` (the
algorithm, ``Algorithm.from_checkpoint`` restores it) and ``<out>/results.json`` (return per
iteration).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from sb3_supersuit import default_background, rl_crowd

from nsp_env.cli.smoke import parse_with_smoke

ENV_NAME = "nsp_crowd_parallel"


#: The budget of ``--smoke``: every code path once, in seconds.
SMOKE = {"iterations": 1, "train_batch": 200, "n_agents": 12, "learned_agents": 4, "max_steps": 30}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=20, help="PPO training iterations")
    p.add_argument("--train-batch", type=int, default=2000, help="env steps per iteration")
    p.add_argument("--out", type=Path, default=Path("rllib_crowd"), help="output folder")
    p.add_argument("--scene", default="plaza", help="scene (default: plaza)")
    p.add_argument("--n-agents", type=int, default=40, help="pedestrians in the crowd")
    p.add_argument("--learned-agents", type=int, default=8, help="of them, trained by PPO")
    p.add_argument("--background", default=None, help="nsp, sf25, sf50 (default: nsp if shipped)")
    p.add_argument("--max-steps", type=int, default=200, help="episode limit, steps of 0.4 s")
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument(
        "--ray-address",
        default=None,
        help="join this Ray cluster (e.g. auto or ray://host:10001); default: a local instance",
    )
    return parse_with_smoke(p, argv, SMOKE)


def _float(value) -> float | None:
    return None if value is None else float(value)


def make_rllib_env(env_config: dict):
    """RLlib env creator: the crowd as an RLlib ``MultiAgentEnv``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(rl_crowd(**env_config))


def build_config(args: argparse.Namespace, env_config: dict):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import MeanStdFilter
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    minibatch = max(32, min(256, args.train_batch // 4))
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=0,  # sample in this process (set > 0 for remote EnvRunner actors)
            rollout_fragment_length="auto",
            env_to_module_connector=lambda env, spaces=None, device=None: MeanStdFilter(
                multi_agent=True
            ),
        )
        .learners(num_learners=0)  # learn in this process
        .multi_agent(
            policies={"shared"},
            policy_mapping_fn=lambda agent_id, episode, **kwargs: "shared",
        )
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}),
            model_config=DefaultModelConfig(fcnet_hiddens=[128, 128]),
        )
        .training(
            train_batch_size_per_learner=args.train_batch,
            minibatch_size=minibatch,
            num_epochs=5,
            lr=3e-4,
            gamma=0.99,
        )
        .debugging(seed=args.seed, log_level="ERROR")
    )


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    args.background = args.background or default_background()
    print(f"background crowd model: {args.background}")

    import ray
    from ray.tune.registry import register_env

    env_config = {
        "scene": args.scene,
        "n_agents": args.n_agents,
        "learned_agents": args.learned_agents,
        "background": args.background,
        "max_steps": args.max_steps,
    }
    if args.ray_address:
        ray.init(address=args.ray_address, log_to_driver=False, ignore_reinit_error=True)
    else:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        register_env(ENV_NAME, make_rllib_env)
        algo = build_config(args, env_config).build_algo()
        history = []
        start = time.perf_counter()
        for i in range(args.iterations):
            result = algo.train()
            runners = result.get("env_runners", {})
            row = {
                "iteration": i + 1,
                "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                "agent_steps": int(
                    runners.get("num_module_steps_sampled_lifetime", {}).get("shared", 0)
                ),
                "episode_return_mean": _float(runners.get("episode_return_mean")),
                "episode_len_mean": _float(runners.get("episode_len_mean")),
                "seconds": time.perf_counter() - start,
            }
            history.append(row)
            print(
                f"iteration {row['iteration']}: mean episode return (all agents) "
                f"{row['episode_return_mean']}, {row['env_steps']} env steps, "
                f"{row['agent_steps']} agent steps, {row['seconds']:.0f} s"
            )
        checkpoint = algo.save_to_path(str((args.out / "checkpoint").resolve()))
        algo.stop()
    finally:
        ray.shutdown()
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "checkpoint": str(checkpoint),
        "history": history,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
