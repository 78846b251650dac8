"""Train TorchRL multi-agent PPO (MAPPO or IPPO) on `CrowdTensorEnv`: B crowds x k learned agents.

`CrowdTensorTorchRLEnv` exposes the B crowds as one TorchRL env of batch size [B] with a group
``"agents"`` of k learned pedestrians each (one batched simulator step per collector step). The
task is continuing: an agent that reaches its goal is ``terminated`` for that sub-episode and
walks on to a new goal, so every slot holds a live agent every step, and TorchRL's fixed-size
multi-agent recipe runs as is, with no black-death padding and no mask. TorchRL's MAPPO/IPPO
recipe: a ``MultiAgentMLP`` policy shared by the k agents (TanhNormal on the acceleration box),
a ``MultiAgentMLP`` critic (centralised over the group for MAPPO, per agent for IPPO),
``ClipPPOLoss`` on ``("agents", ...)`` keys, GAE, a ``Collector``. Observations are the
egocentric task's, in [-1, 1], so no normaliser is needed.

Each iteration prints and records the success rate (sub-episodes ended at the goal, of all that
ended: arrivals plus time-outs), arrivals per agent-minute, and the contact share (agent-steps
in contact with another pedestrian).

    pip install -e ".[torchrl]"
    python examples/torchrl_mappo_tensor.py --out torchrl_mappo            # a few minutes
    python examples/torchrl_mappo_tensor.py --critic ippo --out torchrl_ippo
    python examples/torchrl_mappo_tensor.py --smoke                        # seconds, for CI

Writes ``<out>/policy.pt`` (the policy's state dict) and ``<out>/results.json`` (settings and
the per-iteration history).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import torch

from nsp_env.cli.smoke import parse_with_smoke

GROUP = "agents"

#: The --smoke budget (CI); the defaults are the documented run.
SMOKE = {
    "n_envs": 3,
    "n_learned": 2,
    "n_background": 4,
    "steps": 8,
    "iterations": 2,
    "epochs": 1,
    "max_steps": 10,
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-envs", type=int, default=32, help="B, crowds in one batched step")
    p.add_argument("--n-learned", type=int, default=4, help="k, learned agents per crowd")
    p.add_argument("--n-background", type=int, default=16, help="background pedestrians")
    p.add_argument("--background", default="sf25", help="background policy: nsp, sf25, sf50")
    p.add_argument("--scene", default="plaza")
    p.add_argument("--max-steps", type=int, default=150, help="crowd episode, steps of 0.4 s")
    p.add_argument("--steps", type=int, default=32, help="collector steps per batch")
    p.add_argument(
        "--iterations", type=int, default=60, help="PPO iterations (the curve peaks by ~60)"
    )
    p.add_argument("--epochs", type=int, default=4, help="passes over each batch")
    p.add_argument("--minibatches", type=int, default=4, help="minibatches per pass")
    p.add_argument("--critic", choices=("mappo", "ippo"), default="mappo",
                   help="mappo: critic sees the whole group; ippo: each agent's own")  # fmt: skip
    p.add_argument(
        "--lr", type=float, default=1e-4, help="Adam step (3e-4 collapsed after ~35 iterations)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=Path, default=Path("torchrl_mappo"))
    return parse_with_smoke(p, argv, SMOKE)


def make_env(args: argparse.Namespace):
    from nsp_env.env.tensor_env import CrowdTensorEnv
    from nsp_env.env.torchrl_tensor_env import CrowdTensorTorchRLEnv

    env = CrowdTensorTorchRLEnv(
        CrowdTensorEnv(
            args.n_envs,
            args.n_learned,
            scene=args.scene,
            n_background=args.n_background,
            background_policy=args.background,
            max_steps=args.max_steps,
        )
    )
    env.set_seed(args.seed)
    return env


def make_modules(env, critic: str = "mappo"):
    """The shared policy and the critic (centralised for MAPPO, per agent for IPPO)."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

    k = env.n_agents
    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
    high = float(env.full_action_spec[GROUP, "action"].space.high.reshape(-1)[0])
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=4,  # loc and scale of the 2-d acceleration
            n_agents=k,
            centralised=False,  # each agent acts on its own observation
            share_params=True,  # one policy for k interchangeable agents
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
        distribution_kwargs={"low": -high, "high": high},
        return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    value = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=k,
            centralised=critic == "mappo",  # MAPPO: every agent's value sees the group
            share_params=True,
            depth=2,
            num_cells=128,
            activation_class=torch.nn.Tanh,
        ),
        in_keys=[(GROUP, "observation")],
        out_keys=[(GROUP, "state_value")],
    )
    return actor, value


def batch_metrics(batch) -> dict:
    """Success rate, arrivals per agent-minute and contact share of one collected batch."""
    nxt = batch["next", GROUP]
    arrived, ended = nxt["is_success"], nxt["done"]
    n_ended = int(ended.sum())
    agent_steps = arrived.numel()
    return {
        "sub_episodes": n_ended,
        "success_rate": float(arrived.sum()) / n_ended if n_ended else None,
        "arrivals_per_agent_minute": float(arrived.sum()) / agent_steps * 60 / 0.4,
        "contact_share": float(nxt["collision"].float().mean()),
        "mean_reward": float(nxt["reward"].mean()),
    }


def main(argv: list[str] | None = None) -> dict:
    from torchrl.collectors import Collector
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    env = make_env(args)
    actor, critic = make_modules(env, args.critic)
    frames = args.n_envs * args.steps  # env steps (batch [B] x time) per iteration
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames,
        total_frames=frames * args.iterations,
        device="cpu",
        auto_register_policy_transforms=False,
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
    optimiser = torch.optim.Adam(loss.parameters(), lr=args.lr)
    history, start = [], time.perf_counter()
    for i, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params, target_params=None)
        flat = batch.reshape(-1)  # [B x T] transitions, each with its k agents
        size = max(1, flat.shape[0] // args.minibatches)
        for _ in range(args.epochs):
            for index in torch.randperm(flat.shape[0]).split(size):
                terms = loss(flat[index])
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optimiser.step()
        collector.update_policy_weights_()
        row = {
            "iteration": i + 1,
            "env_steps": (i + 1) * frames,
            "agent_steps": (i + 1) * frames * args.n_learned,
            **batch_metrics(batch),
            "seconds": round(time.perf_counter() - start, 1),
        }
        history.append(row)
        print(json.dumps(row), flush=True)
    collector.shutdown()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(actor.state_dict(), args.out / "policy.pt")
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "history": history,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
