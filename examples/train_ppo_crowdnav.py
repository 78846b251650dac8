"""The shipped PPO baseline's recipe: SB3 PPO through `CrowdNavVectorEnv` (B crowds in one
batched step) on the social-navigation task, checkpointed and resumable.

Writes into ``--out``: ``<name>.safetensors`` (the actor's weights for navbench's ``ppo:``
controller; no SB3 pickle needed to evaluate), ``<name>.md`` (model card), ``learning_curve.png``
and ``curve.json`` (mean episode return and success per rollout vs env steps),
``checkpoints/ppo_<steps>_steps.zip`` (SB3 saves every ``--checkpoint-every`` steps; ``--resume``
continues from the latest) and ``results.json``.

Seeds: training starts from ``--seed`` (environment b: seed + b); hyperparameters were chosen on
the validation seeds ``--val-seed`` .. (20000 ..); navbench's test seeds are 10000 .. 10099.

    pip install -e ".[rl]"
    python examples/train_ppo_crowdnav.py --threads 2 --out runs/ppo_plaza   # the shipped run
    python examples/train_ppo_crowdnav.py --out runs/ppo_plaza --resume      # after a stop
    python examples/train_ppo_crowdnav.py --smoke                            # seconds (CI)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from nsp_env.cli.smoke import parse_with_smoke
from nsp_env.env import CrowdNavVectorEnv
from nsp_env.env.config import RewardConfig
from nsp_env.env.vector_env import default_vector_config

#: The --smoke budget (CI); the defaults are the shipped recipe.
SMOKE = {
    "timesteps": 256,
    "n_envs": 4,
    "n_steps": 32,
    "batch_size": 64,
    "n_epochs": 1,
    "val_episodes": 4,
    "n_background": 4,
    "max_steps": 20,
    "checkpoint_every": 128,
    "background": "sf25",
    "navbench_episodes": 0,
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--timesteps", type=int, default=589_824, help="PPO env steps (all envs; 9 x 65536)"
    )
    p.add_argument("--n-envs", type=int, default=64, help="B, crowds in one batched step")
    p.add_argument("--scene", default="plaza")
    p.add_argument("--n-background", type=int, default=24)
    p.add_argument("--background", default="nsp", help="nsp, sf25, sf50")
    p.add_argument("--max-steps", type=int, default=150, help="episode limit, steps of 0.4 s")
    p.add_argument(
        "--terminate-on-collision",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="training episodes end at the first contact (CrowdNav's choice); evaluation "
        "never terminates on contact",
    )
    p.add_argument("--collision", type=float, default=-0.25, help="RewardConfig.collision")
    p.add_argument("--goal", type=float, default=1.0, help="RewardConfig.goal")
    p.add_argument("--n-steps", type=int, default=128, help="PPO rollout steps per env")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--hidden", default="64,64", help="actor and critic hidden sizes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-seed", type=int, default=20_000, help="first validation seed")
    p.add_argument("--val-episodes", type=int, default=100)
    p.add_argument(
        "--navbench-episodes",
        type=int,
        default=100,
        help="episodes of the card's navbench run (test seeds 10000..; 0: skip)",
    )
    p.add_argument("--checkpoint-every", type=int, default=65_536, help="env steps")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--name", default="ppo_crowdnav_plaza")
    p.add_argument("--out", type=Path, default=Path("runs/ppo_crowdnav_plaza"))
    p.add_argument("--no-progress", action="store_true")
    return parse_with_smoke(p, argv, SMOKE)


def reward_config(args: argparse.Namespace) -> RewardConfig:
    import dataclasses

    return dataclasses.replace(RewardConfig.crowdnav(), collision=args.collision, goal=args.goal)


def make_envs(args: argparse.Namespace, n_envs: int, training: bool) -> CrowdNavVectorEnv:
    import dataclasses

    config = dataclasses.replace(default_vector_config(), reward=reward_config(args))
    return CrowdNavVectorEnv(
        n_envs,
        scene=args.scene,
        n_background=args.n_background,
        background_policy=args.background,
        config=config,
        max_steps=args.max_steps,
        terminate_on_collision=training and args.terminate_on_collision,
    )


def validate(model, args: argparse.Namespace) -> dict:
    """Deterministic policy on the validation seeds (one episode each, never the test seeds)."""
    envs = make_envs(args, args.val_episodes, training=False)
    obs, _ = envs.reset(seed=args.val_seed)
    running = np.ones(args.val_episodes, bool)
    success = np.zeros(args.val_episodes, bool)
    contact = np.zeros(args.val_episodes, bool)
    while running.any():
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = envs.step(action)
        contact |= running & info["collision"]
        done = terminated | truncated
        success |= running & done & info["is_success"]
        running &= ~done
    return {
        "episodes": args.val_episodes,
        "seeds": f"{args.val_seed}..{args.val_seed + args.val_episodes - 1}",
        "success": float(success.mean()),
        "episodes_with_human_contact": float(contact.mean()),
    }


def _callbacks(args: argparse.Namespace, curve: list[dict]):
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        """Mean return / success / contact of the episodes that ended in each rollout; SB3
        checkpoints every ``checkpoint_every`` steps (with the curve so far)."""

        def __init__(self):
            super().__init__()
            self.returns, self.success, self.contact = [], [], []
            self.next_save = (curve[-1]["steps"] if curve else 0) + args.checkpoint_every
            self.bar = None

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(
                total=args.timesteps,
                initial=self.num_timesteps,
                unit="step",
                desc="PPO",
                disable=args.no_progress,
            )

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.returns.append(info["episode"]["r"])
                    self.success.append(bool(info.get("is_success", False)))
                    self.contact.append(info["collision_count"] > 0)
            self.bar.update(self.training_env.num_envs)
            if self.num_timesteps >= self.next_save:
                self.next_save += args.checkpoint_every
                save_checkpoint(self.model, args, curve)
            return True

        def _on_rollout_end(self) -> None:
            if self.returns:
                curve.append(
                    {
                        "steps": int(self.num_timesteps),
                        "episodes": len(self.returns),
                        "return": float(np.mean(self.returns)),
                        "success": float(np.mean(self.success)),
                        "contact": float(np.mean(self.contact)),
                    }
                )
            self.returns, self.success, self.contact = [], [], []

        def _on_training_end(self) -> None:
            self.bar.close()

    return Curve()


def save_checkpoint(model, args: argparse.Namespace, curve: list[dict]) -> Path:
    folder = args.out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"ppo_{model.num_timesteps}_steps.zip"
    model.save(path)
    (folder / f"curve_{model.num_timesteps}_steps.json").write_text(json.dumps(curve))
    return path


def latest_checkpoint(out: Path) -> tuple[Path, int] | None:
    found = []
    for p in (out / "checkpoints").glob("ppo_*_steps.zip"):
        m = re.fullmatch(r"ppo_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        return None
    steps, path = max(found)
    return path, steps


def plot_curve(curve: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [c["steps"] for c in curve]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(steps, [c["return"] for c in curve])
    ax[0].set(xlabel="env steps", ylabel="mean episode return", title=title)
    ax[1].plot(steps, [c["success"] for c in curve], label="success")
    ax[1].plot(steps, [c["contact"] for c in curve], label="contact (ends the episode)")
    ax[1].set(xlabel="env steps", ylabel="share of training episodes", ylim=(0, 1))
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True)
        return out + (" (uncommitted changes)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def card_text(result: dict, curve: list[dict], navbench: str | None) -> str:
    s = result["settings"]
    every = max(1, len(curve) // 12)
    rows = "\n".join(
        f"| {c['steps']} | {c['episodes']} | {c['return']:.2f} | {c['success']:.2f} | "
        f"{c['contact']:.2f} |"
        for c in curve[::every] + ([curve[-1]] if curve and (len(curve) - 1) % every else [])
    )
    v = result["validation"]
    return f"""# {s["name"]}: PPO baseline for the social-navigation task

The actor (SB3 `MlpPolicy`, hidden {s["hidden"]}, tanh) of Stable-Baselines3 PPO trained through
`CrowdNavVectorEnv` (B = {s["n_envs"]} crowds per batched step): scene `{s["scene"]}`,
{s["n_background"]} background pedestrians driven by `{s["background"]}`, episodes of at most
{s["max_steps"]} steps of 0.4 s, the vector env's default task (egocentric goal-frame observations
in [-1, 1] and goal-frame accelerations, m/s^2; `RewardConfig.crowdnav()` with collision
{s["collision"]} and goal {s["goal"]}; background keeps its density; no robot preset: the agent is
a visible pedestrian-sized disc limited to 2.5 m/s and 5 m/s^2). Training episodes end at the
first contact: {s["terminate_on_collision"]}. **Trained on the plaza only**; other scenes are
out of distribution. Evaluate with `nsp-env navbench --task social --controllers ppo` (or
`ppo:<this file>`); it needs no SB3 (`nsp_env.experiments.ppo_policy`).

* command: `{result["command"]}`
* git commit: {result["git_commit"]}
* env steps: {result["timesteps"]}; wall time {result["wall_s"]:.0f} s ({result["machine"]})
* sha256 of the weights: `{result["sha256"]}` (SB3 PPO on CPU with a fixed seed and thread
  count is deterministic: rerunning the command gives this file again; a run resumed from a
  checkpoint is not bit-identical to an uninterrupted one)
* PPO: n_steps {s["n_steps"]}, batch {s["batch_size"]}, epochs {s["n_epochs"]}, lr {s["lr"]},
  ent_coef {s["ent_coef"]}, gamma {s["gamma"]}, seed {s["seed"]}, torch threads {s["threads"]}

## Learning curve (training episodes that ended in each rollout; `learning_curve.png`)

| env steps | episodes | mean return | success | contact |
| --- | --- | --- | --- | --- |
{rows}

## Validation (deterministic actions, seeds {v["seeds"]}, not navbench's)

success {v["success"]:.2f}, episodes with a human contact {v["episodes_with_human_contact"]:.2f}
({v["episodes"]} episodes).

## navbench (test seeds 10000.., social task)

{navbench or "not run (--navbench-episodes 0)"}
"""


def main(argv: list[str] | None = None) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv
    from nsp_env.experiments.ppo_policy import PPOPolicyConfig, actor_tensors, save_ppo_policy

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    hidden = [int(h) for h in args.hidden.split(",")]
    venv = VecMonitor(CrowdNavSB3VecEnv(make_envs(args, args.n_envs, training=True)))
    curve: list[dict] = []
    latest = latest_checkpoint(args.out) if args.resume else None
    if latest is not None:
        path, steps = latest
        model = PPO.load(path, env=venv, device="cpu")
        curve_file = path.with_name(f"curve_{steps}_steps.json")
        if curve_file.is_file():
            curve = json.loads(curve_file.read_text())
        venv.seed(args.seed + steps)  # fresh starts, not a replay of the first episodes
        print(f"resuming from {path} ({steps} steps)")
    else:
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=args.n_steps,
            batch_size=args.batch_size,
            n_epochs=args.n_epochs,
            learning_rate=args.lr,
            ent_coef=args.ent_coef,
            gamma=args.gamma,
            policy_kwargs={"net_arch": {"pi": hidden, "vf": hidden}},
            seed=args.seed,
            device="cpu",
            verbose=0,
        )
    start = time.perf_counter()
    remaining = max(0, args.timesteps - model.num_timesteps)
    if remaining:
        model.learn(
            total_timesteps=remaining,
            callback=_callbacks(args, curve),
            reset_num_timesteps=latest is None,
        )
    wall = time.perf_counter() - start
    save_checkpoint(model, args, curve)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config = PPOPolicyConfig(
        obs_dim=int(venv.observation_space.shape[0]),
        hidden=tuple(hidden),
        action_low=tuple(float(x) for x in venv.action_space.low),
        action_high=tuple(float(x) for x in venv.action_space.high),
    )
    task = {
        k: settings[k]
        for k in ("scene", "n_background", "background", "max_steps", "collision", "goal")
    }
    weights = args.out / f"{args.name}.safetensors"
    tensors = actor_tensors(model.policy.state_dict(), config)
    save_ppo_policy(weights, tensors, config, card={"task": task, "timesteps": model.num_timesteps})
    sha = hashlib.sha256(weights.read_bytes()).hexdigest()
    result = {
        "command": "python "
        + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "git_commit": git_commit(),
        "timesteps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "machine": f"torch {torch.__version__}, {args.threads} threads",
        "sha256": sha,
        "settings": settings,
        "validation": validate(model, args),
    }
    navbench = None
    if args.navbench_episodes > 0:
        from nsp_env.experiments.navbench import NavbenchSettings, format_table, run_navbench

        report = run_navbench(
            NavbenchSettings(
                scenes=(args.scene,),
                controllers=(f"ppo:{weights}", "p", "orca"),
                episodes=args.navbench_episodes,
                n_background=args.n_background,
                background=args.background,
                max_steps=args.max_steps,
                task="social",
            ),
            progress=not args.no_progress,
        )
        navbench = format_table(report)
        result["navbench"] = {r["controller"]: r["summary"] for r in report["results"]}
    (args.out / "curve.json").write_text(json.dumps(curve, indent=1))
    if curve:
        plot_curve(curve, args.out / "learning_curve.png", f"PPO, {args.scene}")
    (args.out / f"{args.name}.md").write_text(card_text(result, curve, navbench))
    (args.out / "results.json").write_text(json.dumps(result, indent=2, default=str))
    print(json.dumps({k: result[k] for k in ("timesteps", "wall_s", "sha256", "validation")}))
    return result


if __name__ == "__main__":
    main()
