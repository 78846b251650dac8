"""Plots of experiment results (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _density_panels(
    rows: list[dict],
) -> list[tuple[str, Callable[[dict], tuple[float, float] | None], bool]]:
    """(y label, row -> (mean, std) or None, draw the paper's NSP) for each panel row."""

    def rate(r: dict):
        return r["mean_percent"][-1], r["std_percent"][-1]

    def small(r: dict):
        sd = r.get("small_disc")
        return (sd["mean_percent"][-1], sd["std_percent"][-1]) if sd else None

    def pairs(r: dict):
        if not r.get("mean_colliding_pairs"):
            return None
        return r["mean_colliding_pairs"][-1], r["std_colliding_pairs"][-1]

    panels = [("collision rate, discs r (%)", rate, True)]
    scales = sorted({r["small_disc"]["scale"] for r in rows if "small_disc" in r})
    if scales:
        label = "/".join(f"{v:g}" for v in scales)
        panels.append((f"collision rate, discs {label} r (%)", small, True))
    if any(r.get("mean_colliding_pairs") for r in rows):
        panels.append(("colliding pairs per interval", pairs, False))
    return panels


def plot_density(rows: list[dict], path: Path) -> Path:
    """Against N, one column per scene: the average collision rate of the three intervals (and
    its std over seeds) with discs of radius r, the same with the small discs, and the number of
    colliding pairs per interval. One colour per model (the same in every panel), open-loop
    predictors dashed, the paper's NSP in black."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["model"], r.get("mode", "closed")), []).append(r)
    scenes = sorted({scene for scene, _, _ in groups})
    models = sorted({model for _, model, _ in groups})
    colour = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(models)}
    panels = _density_panels(rows)
    fig, axes = plt.subplots(
        len(panels),
        len(scenes),
        figsize=(4.5 * len(scenes) + 1.5, 3.4 * len(panels) + 0.6),
        dpi=120,
        squeeze=False,
    )
    for row_axes, (y_label, value, with_paper) in zip(axes, panels, strict=True):
        for ax, scene in zip(row_axes, scenes, strict=True):
            paper = {}
            for (s, model, mode), rs in sorted(groups.items()):
                points = [(r["agents"], value(r)) for r in sorted(rs, key=lambda r: r["agents"])]
                points = [(n, v) for n, v in points if v is not None]
                if s != scene or not points:
                    continue
                open_loop = mode == "open"
                ax.errorbar(
                    [n for n, _ in points],
                    [v[0] for _, v in points],
                    yerr=[v[1] for _, v in points],
                    color=colour[model],
                    linestyle="--" if open_loop else "-",
                    marker="s" if open_loop else "o",
                    capsize=3,
                    label=model + (" (open loop)" if open_loop else ""),
                )
                paper.update(
                    (r["agents"], r["paper_nsp_percent"][-1]) for r in rs if r["paper_nsp_percent"]
                )
            if paper and with_paper:
                n = sorted(paper)
                ax.plot(n, [paper[k] for k in n], "k:", marker="x", label="paper NSP")
            ax.set_title(scene, fontsize=9)
            ax.set_xlabel("number of agents N")
            ax.set_ylim(bottom=0)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        row_axes[0].set_ylabel(y_label, fontsize=8)
    fig.suptitle("Density generalisation (paper supplement A.1), average of the 3 intervals")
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
