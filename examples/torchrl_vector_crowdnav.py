"""Train TorchRL PPO on `CrowdNavTorchRLEnv`: B CrowdNav crowds as one batched ``EnvBase``.

The env's batch size is [B] (one batched simulator step per collector step); an MLP policy
(TanhNormal on the acceleration box) and critic are trained with ``ClipPPOLoss`` and GAE on
batches from a ``Collector``. The social-navigation task is bounded ([-1, 1] observations), so
no ``ObservationNorm`` is needed.

    pip install -e ".[torchrl]"
    python examples/torchrl_vector_crowdnav.py --n-envs 32 --iterations 50 --out torchrl_vec
    python examples/torchrl_vector_crowdnav.py --smoke      # seconds: a CI check
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from nsp_env.cli.smoke import parse_with_smoke

#: The --smoke budget (CI); the defaults are the documented run.
SMOKE = {"n_envs": 4, "steps": 8, "iterations": 2, "epochs": 1, "n_background": 6, "max_steps": 10}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-envs", type=int, default=32, help="B, crowds in one batched step")
    p.add_argument("--steps", type=int, default=64, help="collector steps per batch")
    p.add_argument("--iterations", type=int, default=50, help="PPO iterations")
    p.add_argument("--epochs", type=int, default=4, help="passes over each batch")
    p.add_argument("--scene", default="corridor")
    p.add_argument("--n-background", type=int, default=20)
    p.add_argument("--background", default="sf25", help="nsp, sf25, sf50")
    p.add_argument("--max-steps", type=int, default=150, help="episode limit, steps of 0.4 s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("torchrl_vec"))
    return parse_with_smoke(p, argv, SMOKE)


def make_modules(env):
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

    obs_dim = env.observation_spec["observation"].shape[-1]
    high = float(env.action_spec.space.high.reshape(-1)[0])
    net = torch.nn.Sequential(
        MLP(in_features=obs_dim, out_features=4, depth=2, num_cells=128),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -high, "high": high},
        return_log_prob=True,
    )
    critic = TensorDictModule(
        MLP(in_features=obs_dim, out_features=1, depth=2, num_cells=128),
        in_keys=["observation"],
        out_keys=["state_value"],
    )
    return actor, critic


def main(argv: list[str] | None = None) -> dict:
    from torchrl.collectors import Collector
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    from nsp_env.env import CrowdNavVectorEnv
    from nsp_env.env.torchrl_env import CrowdNavTorchRLEnv

    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    env = CrowdNavTorchRLEnv(
        CrowdNavVectorEnv(
            args.n_envs,
            scene=args.scene,
            n_background=args.n_background,
            background_policy=args.background,
            max_steps=args.max_steps,
        )
    )
    env.set_seed(args.seed)
    actor, critic = make_modules(env)
    frames = args.n_envs * args.steps
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames,
        total_frames=frames * args.iterations,
        device="cpu",
        auto_register_policy_transforms=False,
    )
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimiser = torch.optim.Adam(loss.parameters(), lr=3e-4)
    history, start = [], time.perf_counter()
    for i, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params, target_params=None)
        flat = batch.reshape(-1)
        for _ in range(args.epochs):
            for index in torch.randperm(flat.shape[0]).split(max(1, frames // 4)):
                terms = loss(flat[index])
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optimiser.step()
        collector.update_policy_weights_()
        done = batch["next", "done"]
        row = {
            "iteration": i + 1,
            "env_steps": (i + 1) * frames,
            "episodes": int(done.sum()),
            "success_rate": float(batch["next", "is_success"][done].float().mean())
            if bool(done.any())
            else None,
            "mean_reward": float(batch["next", "reward"].mean()),
            "seconds": round(time.perf_counter() - start, 1),
        }
        history.append(row)
        print(json.dumps(row))
    collector.shutdown()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(actor.state_dict(), args.out / "policy.pt")
    summary = {"history": history}
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
