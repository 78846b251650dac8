"""Plots of experiment results (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_density(rows: list[dict], path: Path) -> Path:
    """Average collision rate (and its std over seeds) against N: one panel per scene, one
    colour per model (the same in every panel), open-loop predictors dashed, the paper's NSP in
    black."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["model"], r.get("mode", "closed")), []).append(r)
    scenes = sorted({scene for scene, _, _ in groups})
    models = sorted({model for _, model, _ in groups})
    colour = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(models)}
    fig, axes = plt.subplots(
        1, len(scenes), figsize=(4.5 * len(scenes) + 1.5, 4), dpi=120, squeeze=False
    )
    for ax, scene in zip(axes[0], scenes, strict=True):
        paper = {}
        for (s, model, mode), rs in sorted(groups.items()):
            if s != scene:
                continue
            rs = sorted(rs, key=lambda r: r["agents"])
            open_loop = mode == "open"
            ax.errorbar(
                [r["agents"] for r in rs],
                [r["mean_percent"][3] for r in rs],
                yerr=[r["std_percent"][3] for r in rs],
                color=colour[model],
                linestyle="--" if open_loop else "-",
                marker="s" if open_loop else "o",
                capsize=3,
                label=model + (" (open loop)" if open_loop else ""),
            )
            paper.update(
                (r["agents"], r["paper_nsp_percent"][3]) for r in rs if r["paper_nsp_percent"]
            )
        if paper:
            n = sorted(paper)
            ax.plot(n, [paper[k] for k in n], "k:", marker="x", label="paper NSP")
        ax.set_title(scene)
        ax.set_xlabel("number of agents N")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("collision rate, avg of 3 intervals (%)")
    fig.suptitle("Density generalisation (paper supplement A.1)")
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
