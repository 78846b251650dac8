"""Plots of experiment results (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_density(rows: list[dict], path: Path) -> Path:
    """Average collision rate (and its std over seeds) against N, one line per scene x model x
    mode (closed loop, or open loop for predictors)."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["model"], r.get("mode", "closed")), []).append(r)
    drawn_paper = set()
    for (scene, model, mode), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["agents"])
        n = [r["agents"] for r in rs]
        mean = [r["mean_percent"][3] for r in rs]
        std = [r["std_percent"][3] for r in rs]
        label = f"{scene} - {model}" + (" (open loop)" if mode == "open" else "")
        ax.errorbar(n, mean, yerr=std, marker="o", capsize=3, label=label)
        paper = [(r["agents"], r["paper_nsp_percent"][3]) for r in rs if r["paper_nsp_percent"]]
        if paper and scene not in drawn_paper:
            drawn_paper.add(scene)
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


def plot_learning_curve(
    rows: list[tuple[float, float, float, float]],
    path: Path,
    title: str,
    episode_label: str = "episode",
    contact_label: str = "collided",
    x_label: str = "timesteps",
    max_window: int = 50,
) -> Path:
    """RL learning curve: episode return and running success / contact rates.

    ``rows`` holds one (timestep, return, success 0/1, any contact 0/1) tuple per episode.
    """
    import numpy as np

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    w = 1
    if rows:
        t, ret, success, contact = (np.asarray(c) for c in zip(*rows, strict=True))
        w = max(1, min(max_window, len(t) // 10))
        kernel = np.ones(w) / w

        def smooth(x: np.ndarray) -> np.ndarray:
            return np.convolve(x, kernel, mode="valid") if len(x) >= w else x

        ts = t[w - 1 :] if len(t) >= w else t
        ax1.plot(t, ret, ".", alpha=0.25, color="tab:blue", label=episode_label)
        ax1.plot(ts, smooth(ret), color="tab:blue", label=f"mean of {w}")
        ax2.plot(ts, smooth(success), color="tab:green", label="success")
        ax2.plot(ts, smooth(contact), color="tab:red", label=contact_label)
    ax1.set(xlabel=x_label, ylabel="episode return", title="PPO return")
    ax2.set(xlabel=x_label, ylabel=f"rate (running mean of {w})")
    ax2.set(ylim=(-0.05, 1.05), title="success / collision")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        if rows:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
