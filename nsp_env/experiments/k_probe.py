"""How validation ADE, intrusion and collision rate move with a constant k_nj (docs/nsp.md,
"The Collision-Network learns k_nj -> 0 on SDD").

    python -m nsp_env.experiments.k_probe [--checkpoint sdd] [--k 0.01 5 25 50 90]

The checkpoint's Collision-Network output is replaced by a constant k (its last layer's weights
zeroed, its bias set to the logit of k / k_a); tau stays learned and k_env is the checkpoint's.
"""

from __future__ import annotations

import argparse
import math

import torch

from nsp_env.evaluation.metrics import window_collision_rate
from nsp_env.models.checkpoint import load_nsp
from nsp_env.models.registry import resolve_checkpoint
from nsp_env.models.window_rollout import rollout_windows
from nsp_env.training.data import SDD_COLLISION_DISTANCE_PX, first_windows, load_sdd
from nsp_env.training.trainer import displacement_errors, mean_intrusion


@torch.no_grad()
def probe(checkpoint: str, ks: list[float], agents: int | None = None) -> list[dict]:
    """One row per k (and one for the checkpoint as trained) on the SDD validation videos."""
    val, fields = load_sdd()["val"]
    if agents:
        val = first_windows(val, agents)
    two_r = torch.full((len(val.scene_names),), SDD_COLLISION_DISTANCE_PX)
    model, _, _ = load_nsp(resolve_checkpoint(checkpoint))
    model.eval()

    def row(label: str) -> dict:
        pred = rollout_windows(model, val, fields=fields)
        ade, fde = displacement_errors(pred, val.positions[:, 8:])
        m, pairs = window_collision_rate(pred, val.window_id, SDD_COLLISION_DISTANCE_PX)
        return {
            "k": label,
            "val_ade_px": ade,
            "val_fde_px": fde,
            "mean_intrusion_px": mean_intrusion(pred, val, two_r),
            "collision_rate": m / pairs if pairs else 0.0,
        }

    rows = [row("as trained")]
    last = model.collision.decoder[-1]
    last.weight.zero_()
    k_a = model.config.k_a
    for k in ks:
        last.bias.fill_(math.log(k / (k_a - k)))
        rows.append(row(f"{k:g}"))
    truth = val.positions[:, 8:]
    m, pairs = window_collision_rate(truth, val.window_id, SDD_COLLISION_DISTANCE_PX)
    rows.append(
        {
            "k": "ground truth",
            "val_ade_px": 0.0,
            "val_fde_px": 0.0,
            "mean_intrusion_px": 0.0,
            "collision_rate": m / pairs if pairs else 0.0,
        }
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="sdd")
    parser.add_argument("--k", type=float, nargs="+", default=[0.01, 5, 25, 50, 90])
    parser.add_argument("--agents", type=int, default=None, help="first N validation agents")
    args = parser.parse_args(argv)
    print("| k_nj (px/s^2) | val ADE px | val FDE px | mean intrusion px | R_col 2r=30 px |")
    print("| --- | --- | --- | --- | --- |")
    for r in probe(args.checkpoint, args.k, args.agents):
        print(
            f"| {r['k']} | {r['val_ade_px']:.2f} | {r['val_fde_px']:.2f} | "
            f"{r['mean_intrusion_px']:.3f} | {100 * r['collision_rate']:.2f} % |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
