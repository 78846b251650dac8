"""Train shared-parameter PPO (IPPO) for the learned pedestrians with TorchRL's PettingZooWrapper.

TorchRL's ``PettingZooWrapper`` turns the PettingZoo ``CrowdEnv`` into a TorchRL env whose
agents ``ped_<i>`` are stacked in one group, ``"ped"``: observations ``("ped", "observation")``
of shape ``[n_learned, D]``, actions ``("ped", "action")``, rewards and done flags per agent.
One ``MultiAgentMLP`` with ``share_params=True`` is the policy of every agent (and another the
critic), trained with ``ClipPPOLoss`` and GAE on batches from a ``Collector``
(``SyncDataCollector`` before torchrl 0.15).

Here the crowd runs with ``on_goal="respawn"``: an agent at its goal gets the goal bonus and
walks on to a new goal, so the group keeps all its agents for the whole episode. (With
``on_goal="leave"`` pass ``use_mask=True`` to the wrapper and mask out the finished agents,
``("ped", "mask")``, in the loss.) The env is `RLCrowd` from ``sb3_supersuit.py`` beside this
file: actions in [-1, 1] scaled to the acceleration box, and the learned agents' speed limit.

    pip install -e ".[torchrl]"
    python examples/torchrl_pettingzoo.py --iterations 20 --out torchrl_crowd

Writes ``<out>/policy.pt`` (the policy's state dict) and ``<out>/results.json`` (mean reward
per agent and step, and goals reached, per iteration).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import torch
from sb3_supersuit import default_background, rl_crowd

from nsp_env.cli.smoke import parse_with_smoke

GROUP = "ped"  # TorchRL groups PettingZoo agents by the name before "_": ped_0, ped_1, ...


#: The budget of ``--smoke``: every code path once, in seconds.
SMOKE = {"iterations": 1, "frames": 100, "n_agents": 12, "learned_agents": 4, "max_steps": 30}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=20, help="collection + PPO update rounds")
    p.add_argument("--frames", type=int, default=1000, help="env steps collected per iteration")
    p.add_argument("--out", type=Path, default=Path("torchrl_crowd"), help="output folder")
    p.add_argument("--scene", default="plaza", help="scene (default: plaza)")
    p.add_argument("--n-agents", type=int, default=40, help="pedestrians in the crowd")
    p.add_argument("--learned-agents", type=int, default=8, help="of them, trained by PPO")
    p.add_argument("--background", default=None, help="nsp, sf25, sf50 (default: nsp if shipped)")
    p.add_argument("--max-steps", type=int, default=200, help="episode limit, steps of 0.4 s")
    p.add_argument("--epochs", type=int, default=5, help="PPO epochs per iteration")
    p.add_argument("--seed", type=int, default=0, help="seed")
    return parse_with_smoke(p, argv, SMOKE)


def make_env(args: argparse.Namespace):
    from torchrl.envs import ObservationNorm, TransformedEnv
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    crowd = rl_crowd(
        scene=args.scene,
        n_agents=args.n_agents,
        learned_agents=args.learned_agents,
        background=args.background,
        max_steps=args.max_steps,
        on_goal="respawn",
    )
    env = PettingZooWrapper(env=crowd, use_mask=False, seed=args.seed)
    env = TransformedEnv(
        env, ObservationNorm(in_keys=[(GROUP, "observation")], standard_normal=True)
    )
    # Observation statistics from a short random rollout, over time and agents.
    env.transform.init_stats(num_iter=min(100, args.max_steps), reduce_dim=(0, 1), cat_dim=0)
    return env


def make_modules(env, n_agents: int):
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
    act_dim = env.full_action_spec[GROUP, "action"].shape[-1]
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * act_dim,
            n_agents=n_agents,
            centralised=False,
            share_params=True,  # one policy for every agent
            depth=2,
            num_cells=128,
            activation_class=torch.nn.Tanh,
        ),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(
            net, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "loc"), (GROUP, "scale")]
        ),
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},  # RLCrowd's unit action box
        return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    critic = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralised=False,
            share_params=True,
            depth=2,
            num_cells=128,
            activation_class=torch.nn.Tanh,
        ),
        in_keys=[(GROUP, "observation")],
        out_keys=[(GROUP, "state_value")],
    )
    return actor, critic


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    args.background = args.background or default_background()
    print(f"background crowd model: {args.background}")

    try:  # torchrl >= 0.15
        from torchrl.collectors import Collector

        collector_kwargs = {"auto_register_policy_transforms": False}  # not recurrent
    except ImportError:  # older torchrl
        from torchrl.collectors import SyncDataCollector as Collector

        collector_kwargs = {}
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    env = make_env(args)
    actor, critic = make_modules(env, args.learned_agents)
    collector = Collector(
        env,
        actor,
        frames_per_batch=args.frames,
        total_frames=args.frames * args.iterations,
        device="cpu",
        **collector_kwargs,
    )
    loss = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=1e-3,
        normalize_advantage=True,
    )
    loss.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        sample_log_prob=(GROUP, "action_log_prob"),
        value=(GROUP, "state_value"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    # Advantages are normalised over time and agents together (one shared policy).
    warnings.filterwarnings("ignore", message="You requested advantage normalization")
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimiser = torch.optim.Adam(loss.parameters(), lr=3e-4)
    minibatch = max(1, args.frames // 4)

    history = []
    start = time.perf_counter()
    for i, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params, target_params=None)
        flat = batch.reshape(-1)
        for _ in range(args.epochs):
            for index in torch.randperm(flat.shape[0]).split(minibatch):
                terms = loss(flat[index])
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optimiser.step()
        collector.update_policy_weights_()
        reward = batch["next", GROUP, "reward"]
        row = {
            "iteration": i + 1,
            "env_steps": (i + 1) * args.frames,
            "mean_reward_per_agent_step": float(reward.mean()),
            # a goal bonus (RewardConfig.goal = 10) marks an arrival
            "goals_reached": int((reward > 5.0).sum()),
            "seconds": time.perf_counter() - start,
        }
        history.append(row)
        print(
            f"iteration {row['iteration']}: reward/agent-step "
            f"{row['mean_reward_per_agent_step']:.3f}, {row['goals_reached']} goals, "
            f"{row['seconds']:.0f} s"
        )
    collector.shutdown()
    torch.save(actor.state_dict(), args.out / "policy.pt")
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "history": history,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
