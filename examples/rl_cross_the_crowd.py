"""Cross the crowd: a shared PPO policy for a few learned pedestrians in an NSP crowd of 100.

On the ``plaza`` scene, 100 pedestrians walk from the boundary to far goals; the first
``--learned-agents`` (4) are trained with Stable-Baselines3 PPO through SuperSuit (black death,
one vector slot per agent, ``concat_vec_envs_v1`` copies in-process; one ``MlpPolicy`` shared
by the four, see ``sb3_supersuit.py``), the other 96 are the background crowd driven by NSP
(when its checkpoint is shipped, else the hand-tuned social force sf25).

After training, the same evaluation seeds (same starts, goals and crowd) are run three ways:

* **PPO**: the four slots follow the trained policy: its mean action (deterministic), and
  actions sampled from it, as in training;
* **crowd model in the simulator**: nobody is learned (``learned_agents=0``), so the four slots
  are ordinary crowd members, driven by the background policy like everyone else;
* **crowd-model forces as actions**: the four slots send the crowd model's own NSP-SFM force
  (F_goal + F_col + F_env at the current state) as their action, through the learned agents'
  action path (the 5 m/s^2 box and the 2.5 m/s speed limit of `RLCrowd`).

A markdown table reports, per agent-episode of the four slots: success rate (goal reached
before the step limit), collision rate (share of agent-episodes with any contact), mean time
to goal (over successes) and mean steps in contact.

    pip install -e ".[rl]"
    python examples/rl_cross_the_crowd.py --timesteps 130000 --eval-episodes 10 --out crossing

Writes ``<out>/learning_curve.png``, ``<out>/results.md``, ``<out>/results.json``,
``<out>/ppo_shared.zip`` and ``<out>/vecnormalize.pkl``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from sb3_supersuit import (
    RLCrowd,
    evaluate,
    make_crowd_env,
    markdown_table,
    ppo_actor,
    summarise,
    train_shared_ppo,
)

from nsp_env.cli.smoke import parse_with_smoke

#: The budget of ``--smoke``: every code path once, in seconds.
SMOKE = {"timesteps": 256, "eval_episodes": 1, "n_agents": 20, "max_steps": 40}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=130_000, help="PPO timesteps (agent steps)")
    p.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes (seeds)")
    p.add_argument("--out", type=Path, default=Path("cross_the_crowd"), help="output folder")
    p.add_argument("--scene", default="plaza", help="scene (default: plaza)")
    p.add_argument("--n-agents", type=int, default=100, help="pedestrians, learned ones included")
    p.add_argument("--learned-agents", type=int, default=4, help="pedestrians trained by PPO")
    p.add_argument("--background", default=None, help="nsp, sf25, sf50 (default: nsp if shipped)")
    p.add_argument("--max-steps", type=int, default=300, help="episode limit, steps of 0.4 s")
    p.add_argument("--n-copies", type=int, default=2, help="crowd copies stepped in training")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation seed")
    return parse_with_smoke(p, argv, SMOKE)


def evaluate_in_crowd(env_kwargs: dict, slots: list[int], seeds: list[int]) -> dict:
    """The same slots as ordinary crowd members: ``learned_agents=0``, the background policy
    drives everyone; metrics as `evaluate` (contact and arrival while the agent is in the scene:
    a slot's episode ends at its first arrival, as a learned agent's does, although the crowd
    member walks on to a new goal, ``background_on_goal="respawn"``)."""
    env = make_crowd_env(**{**env_kwargs, "learned_agents": 0})
    sim, dt = env.sim, env.config.dt
    index = torch.tensor(slots)
    success, contact_steps, times = [], [], []
    for seed in seeds:
        env.reset(seed=seed)
        arrived_at = np.full(len(slots), np.nan)
        contact = np.zeros(len(slots), int)
        step = 0
        while True:
            alive = sim.state.alive[0, index].numpy() & np.isnan(arrived_at)
            if not alive.any():
                break
            outcome = sim.step()
            step += 1
            contact += alive & outcome.colliding[0, index].numpy()
            arrived = alive & outcome.arrived[0, index].numpy()
            arrived_at[arrived] = step * dt
            if bool(outcome.truncated[0]):
                break
        success.extend(np.isfinite(arrived_at).tolist())
        contact_steps.extend(contact.tolist())
        times.extend(arrived_at[np.isfinite(arrived_at)].tolist())
    return summarise(success, contact_steps, times, len(seeds))


def crowd_force_actor(name: str, env: RLCrowd):
    """An actor (fresh per episode) whose action is the crowd model's own NSP-SFM force for each
    learned agent, in the unit action box (the RLCrowd then applies a_max and the speed limit)."""
    from nsp_env.crowd_models import make_crowd_model
    from policies import ForceModelPolicy

    crowd = env.unwrapped
    mpp = crowd.scene.metres_per_pixel

    def new_episode():
        source, _ = make_crowd_model(name, crowd.scene, crowd.config)
        policy = ForceModelPolicy(source)
        mask = torch.zeros(1, crowd.config.n_agents, dtype=torch.bool)
        mask[0, torch.tensor(list(crowd.agent_name_mapping.values()))] = True
        policy.reset(crowd.sim, mask, crowd.sim.generator)

        def act(observations, env: RLCrowd) -> dict[str, np.ndarray]:
            accel = policy.act(crowd.sim, mask)[0].double().numpy() * mpp  # every step, once
            return {
                agent: np.clip(accel[crowd.agent_name_mapping[agent]] / env.a_max, -1.0, 1.0)
                for agent in observations
            }

        return act

    return new_episode


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    run = train_shared_ppo(args, "Cross the crowd: PPO")
    env_kwargs, make_env, model, venv = run.env_kwargs, run.make_env, run.model, run.venv
    episodes, start, train_s = run.episodes, run.start, run.train_s

    seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
    slots = list(range(args.learned_agents))
    env = make_env()
    actor = ppo_actor(model, venv)
    sampled = ppo_actor(model, venv, deterministic=False)

    def sampling_actor():
        torch.manual_seed(args.seed)  # the samples repeat from run to run
        return sampled

    results = {
        "PPO (shared policy)": evaluate(env, lambda: actor, seeds),
        "PPO, sampled actions": evaluate(env, sampling_actor, seeds),
        f"crowd model ({args.background}) in the simulator": evaluate_in_crowd(
            env_kwargs, slots, seeds
        ),
        f"crowd-model ({args.background}) forces as actions": evaluate(
            env, crowd_force_actor(args.background, env), seeds
        ),
    }
    wall = time.perf_counter() - start

    table = markdown_table(results)
    settings = (
        f"scene {args.scene}, {args.n_agents} pedestrians: {args.learned_agents} learned, "
        f"{args.n_agents - args.learned_agents} background driven by {args.background}; "
        f"episodes of at most {args.max_steps} steps of 0.4 s; PPO {args.timesteps} timesteps "
        f"({len(episodes.rows)} training agent-episodes, {args.n_copies} crowd copies, "
        f"{train_s:.0f} s); {args.eval_episodes} evaluation episodes x {len(slots)} slots, "
        f"seeds {seeds[0]}..{seeds[-1]}; wall time {wall:.0f} s"
    )
    print(settings)
    print(table)
    (args.out / "results.md").write_text(settings + "\n\n" + table + "\n")
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "train_seconds": train_s,
        "wall_seconds": wall,
        "training_agent_episodes": len(episodes.rows),
        "eval_seeds": seeds,
        "results": results,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
