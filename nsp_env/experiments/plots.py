"""Plots of experiment results (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_density(rows: list[dict], path: Path) -> Path:
    """Average collision rate (and its std over seeds) against N, one line per scene x model."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["model"]), []).append(r)
    for (scene, model), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["agents"])
        n = [r["agents"] for r in rs]
        mean = [r["mean_percent"][3] for r in rs]
        std = [r["std_percent"][3] for r in rs]
        ax.errorbar(n, mean, yerr=std, marker="o", capsize=3, label=f"{scene} - {model}")
        paper = [(r["agents"], r["paper_nsp_percent"][3]) for r in rs if r["paper_nsp_percent"]]
        if paper:
            ax.plot(
                *zip(*paper, strict=True),
                "k--",
                marker="x",
                alpha=0.6,
                label=f"{scene} - paper NSP",
            )
    ax.set_xlabel("number of agents N")
    ax.set_ylabel("collision rate, avg of 3 intervals (%)")
    ax.set_title("Density generalisation (paper supplement A.1)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
