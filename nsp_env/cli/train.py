"""``nsp-env train``: progressive NSP training and the goal samplers, resumable."""

from __future__ import annotations

import argparse
from pathlib import Path

from nsp_env.cli.arguments import positive_float, positive_int, seed_value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env train`` and its options."""
    p = sub.add_parser(
        "train",
        help="train NSP-SFM on SDD or an ETH/UCY fold (progressive stages, resumable)",
        description="Progressive training (paper section 3.3): stage 'goal' (Goal-Network, F_goal "
        "only, 8 dihedral augmentations), stage 'collision' (Collision-Network and k_env, "
        "Goal-Network frozen), stage 'cvae' (the CVAE on the frozen model's residuals). Each "
        "epoch writes a resumable checkpoint and a CSV row; the best epoch on the validation "
        "videos (held-out training videos, ground-truth goals) is kept.",
    )
    p.add_argument(
        "--stage",
        choices=["goal", "collision", "cvae", "all", "goals"],
        default="all",
        help="NSP stages 1-3 ('all': in order), or 'goals': the endpoint-CVAE goal sampler",
    )
    p.add_argument(
        "--dataset",
        choices=["sdd", "eth_ucy"],
        default="sdd",
        help="sdd: the NSP SDD windows; eth_ucy: one Social-GAN leave-one-out fold (--fold)",
    )
    p.add_argument(
        "--fold",
        choices=["eth", "hotel", "univ", "zara1", "zara2"],
        default=None,
        help="ETH/UCY: the held-out test scene (the hyperparameters are that fold's, spec 9.6)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/sdd"), help="run folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument("--epochs", type=positive_int, default=None, help="epochs per stage")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate")
    p.add_argument("--batch-agents", type=positive_int, default=None, help="agents per update")
    p.add_argument("--max-minutes", type=float, default=None, help="wall-time budget per stage")
    p.add_argument(
        "--goal-model",
        choices=["cvae", "unet"],
        default="cvae",
        help="--stage goals: the endpoint CVAE (run/goals) or the U-Net Goal Sampling Network "
        "(run/goals_unet)",
    )
    p.add_argument(
        "--goal-frame-m-per-px",
        type=positive_float,
        default=None,
        metavar="M",
        help="--stage goals, cvae: see every map at one resolution of M metres per model pixel "
        "(default: each scene's own pixels; docs/goals.md measures 0.0225 on ETH/UCY)",
    )
    p.add_argument(
        "--goal-recon-sigma-px",
        type=positive_float,
        default=None,
        metavar="S",
        help="--stage goals, cvae: sigma of the Gaussian likelihood of the goal, px (default 10, "
        "chosen on the SDD validation videos; it weighs reconstruction against the KL)",
    )
    p.add_argument(
        "--kl-weight",
        type=float,
        default=1.0,
        help="stage cvae: lambda of the KL term of l_cvae (the paper's 1 collapses the "
        "posterior with its 0.005 position scale; see docs/nsp.md)",
    )
    p.add_argument(
        "--collision-weight",
        type=float,
        default=None,
        help="stage 2: weight lambda_col of the intrusion loss beside l_traj (0: the paper's "
        "objective; default: the dataset's, see docs/nsp.md)",
    )
    p.add_argument(
        "--crowd-weight",
        type=float,
        default=None,
        help="stage 2: weight lambda_crowd of the overlap loss on crossing windows built from "
        "rotated training tracks (0: the paper's objective; see docs/nsp.md)",
    )
    p.add_argument(
        "--refit",
        action="store_true",
        help="stages goal / collision: train on the training and the validation videos "
        "together for exactly --epochs epochs and keep the last one (choose --epochs on a run "
        "that held the validation videos out; its validation columns are then in-sample)",
    )
    p.add_argument(
        "--seed",
        type=seed_value,
        default=0,
        help="seeds the initial weights, each epoch's shuffling and augmentation and the CVAE "
        "noise: the same command gives bitwise-identical weights at the same --threads",
    )
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming")
    p.add_argument(
        "--limit-agents",
        type=positive_int,
        default=None,
        help="use only about this many pedestrians per split (smoke tests)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env train``; returns the exit code."""
    from nsp_env.training.pipeline import run_training

    run_training(
        out=args.out,
        stage=args.stage,
        root=args.data,
        epochs=args.epochs,
        lr=args.lr,
        batch_agents=args.batch_agents,
        max_minutes=args.max_minutes,
        seed=args.seed,
        resume=not args.no_resume,
        limit_agents=args.limit_agents,
        dataset=args.dataset,
        fold=args.fold,
        collision_weight=args.collision_weight,
        crowd_weight=args.crowd_weight,
        goal_model=args.goal_model,
        command=args.command_line,
        kl_weight=args.kl_weight,
        refit=args.refit,
        goal_frame_m_per_px=args.goal_frame_m_per_px,
        goal_recon_sigma_px=args.goal_recon_sigma_px,
    )
    return 0
