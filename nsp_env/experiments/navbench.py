"""``nsp-env navbench``: controllers of CrowdNav-v0's agent over fixed seeds, scored with the
social navigation metrics (`nsp_env.metrics.episode`), summarised per (scene, controller) as the
mean and a 95 % interval (Wilson score for rates, Student t for the rest).

Every controller walks the same episodes: one env per scene, ``reset(seed=s)`` for the seeds
``first_seed .. first_seed + episodes - 1``, so the start, the goal and the crowd's start are
the same for all controllers (the crowd then reacts to what the agent does).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from nsp_env.metrics.episode import METRIC_NAMES
from nsp_env.metrics.summary import mean_interval, rate_interval

#: Columns of the printed table: (metric, header, format).
TABLE_COLUMNS = (
    ("success", "success", "{:.2f}"),
    ("human_collision", "collision (human)", "{:.2f}"),
    ("obstacle_collision", "collision (obstacle)", "{:.2f}"),
    ("timeout", "timeout", "{:.2f}"),
    ("failure_to_progress", "fail. to progress", "{:.2f}"),
    ("time_to_goal_s", "time to goal s", "{:.1f}"),
    ("path_length_m", "path m", "{:.1f}"),
    ("spl", "SPL", "{:.2f}"),
    ("stalled_time_s", "stalled s", "{:.1f}"),
    ("speed_mps", "speed m/s", "{:.2f}"),
    ("acceleration_mps2", "accel. m/s^2", "{:.2f}"),
    ("jerk_mps3", "jerk m/s^3", "{:.1f}"),
    ("clearance_m", "clearance m", "{:.2f}"),
    ("personal_space_compliance", "pers. space", "{:.2f}"),
    ("min_human_distance_m", "min dist. m", "{:.2f}"),
    ("min_time_to_collision_s", "min TTC s", "{:.2f}"),
)


@dataclasses.dataclass(frozen=True)
class NavbenchSettings:
    """What ``nsp-env navbench`` runs (CrowdNav-v0 arguments and the seeds)."""

    scenes: tuple[str, ...] = ("corridor", "plaza")
    controllers: tuple[str, ...] = ("p", "orca", "sf25", "nsp", "random")
    episodes: int = 20
    first_seed: int = 10_000
    n_background: int = 20
    background: str | None = None  # None: nsp when shipped, else sf25
    max_steps: int = 150
    data_root: str | None = None

    @property
    def seeds(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.episodes))


def run_episodes(
    env: Any, controller: Any, seeds: Sequence[int], on_step: Callable[[], None] | None = None
) -> list[dict[str, float]]:
    """``info["episode_metrics"]`` of one episode per seed, with ``controller`` acting."""
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        controller.reset(env, seed)
        while True:
            obs, _, terminated, truncated, info = env.step(controller(obs, env))
            if on_step is not None:
                on_step()
            if terminated or truncated:
                break
        rows.append({"seed": seed, **info["episode_metrics"]})
    return rows


#: Metrics that are 0/1 per episode: their interval is Wilson's.
RATE_METRICS = (
    "success",
    "collision",
    "human_collision",
    "obstacle_collision",
    "timeout",
    "failure_to_progress",
)
INTERVALS = (
    "95 % intervals over episodes: Wilson score for the rates "
    f"({', '.join(RATE_METRICS)}), Student t of the mean for the others (finite values only)"
)


def summarise(rows: Sequence[dict[str, float]]) -> dict[str, dict[str, float | int]]:
    """``{metric: {"mean", "low", "high", "n"}}`` over episodes (`INTERVALS`)."""
    return {
        name: (rate_interval if name in RATE_METRICS else mean_interval)(r[name] for r in rows)
        for name in METRIC_NAMES
    }


def run_navbench(
    settings: NavbenchSettings, progress: bool = True, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run every (scene, controller) over the seeds; returns settings, per-episode rows and
    summaries (the JSON that ``nsp-env navbench`` writes)."""
    from tqdm import tqdm

    from nsp_env.env.crowdnav import CrowdNavEnv, default_background_policy
    from nsp_env.experiments.controllers import controller_label, make_controller

    controllers = {name: make_controller(name) for name in settings.controllers}  # fail early
    background = settings.background or default_background_policy()
    seeds = settings.seeds
    budget = len(settings.scenes) * len(controllers) * len(seeds) * settings.max_steps
    bar = tqdm(total=budget, desc="navbench steps (at most)", disable=not progress, leave=False)
    results = []
    for scene in settings.scenes:
        env = CrowdNavEnv(
            scene=scene,
            n_background=settings.n_background,
            background_policy=background,
            max_steps=settings.max_steps,
            data_root=settings.data_root,
        )
        for name, controller in controllers.items():
            bar.set_postfix_str(f"{scene} {name}")
            start = time.perf_counter()
            done_before = bar.n
            rows = run_episodes(env, controller, seeds, on_step=lambda: bar.update(1))
            # The bar counts the step budget; episodes that end early skip their rest.
            bar.update(len(seeds) * settings.max_steps - (bar.n - done_before))
            wall = time.perf_counter() - start
            steps = sum(r["steps"] for r in rows)
            results.append(
                {
                    "scene": scene,
                    "controller": name,
                    "label": controller_label(name),
                    "wall_s": wall,
                    "steps_per_s": steps / wall if wall > 0 else math.nan,
                    "summary": summarise(rows),
                    "episodes": rows,
                }
            )
            if not progress:
                log(f"{scene} {name}: {len(rows)} episodes, {wall:.0f} s")
        env.close()
    bar.close()
    return {
        "settings": {**dataclasses.asdict(settings), "background": background, "seeds": seeds},
        "interval": INTERVALS,
        "results": results,
    }


def _cell(stats: dict[str, float | int], fmt: str, with_interval: bool) -> str:
    mean, low, high = stats["mean"], stats["low"], stats["high"]
    if not math.isfinite(mean):
        return "-"
    text = fmt.format(mean)
    if with_interval and math.isfinite(low):
        text += f" [{fmt.format(low)}, {fmt.format(high)}]"
    return text


def format_table(
    report: dict[str, Any],
    with_interval: bool = False,
    columns: Sequence[tuple[str, str, str]] = TABLE_COLUMNS,
) -> str:
    """Markdown table: one row per (scene, controller), the means of ``columns`` ((metric,
    header, format) triples; ``with_interval``: each followed by its 95 % interval)."""
    header = ["scene", "controller", *(h for _, h, _ in columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for r in report["results"]:
        cells = [r["scene"], r["label"]]
        for metric, _, fmt in columns:
            cells.append(_cell(r["summary"][metric], fmt, with_interval))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_csv(report: dict[str, Any]) -> str:
    """One row per (scene, controller): ``<metric>_mean/_low/_high/_n`` for every metric."""
    out = io.StringIO()
    fields = ["scene", "controller", "wall_s", "steps_per_s"]
    for name in METRIC_NAMES:
        fields += [f"{name}_{k}" for k in ("mean", "low", "high", "n")]
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in report["results"]:
        row = {k: r[k] for k in ("scene", "controller", "wall_s", "steps_per_s")}
        for name, stats in r["summary"].items():
            row.update({f"{name}_{k}": v for k, v in stats.items()})
        writer.writerow(row)
    return out.getvalue()


def episodes_csv(report: dict[str, Any]) -> str:
    """One row per episode: scene, controller, seed and every metric."""
    out = io.StringIO()
    writer = csv.DictWriter(
        out, fieldnames=["scene", "controller", "seed", *METRIC_NAMES], lineterminator="\n"
    )
    writer.writeheader()
    for r in report["results"]:
        for row in r["episodes"]:
            writer.writerow({"scene": r["scene"], "controller": r["controller"], **row})
    return out.getvalue()


def json_safe(value: Any) -> Any:
    """NaN -> None and +-inf -> "inf" / "-inf", recursively (strict JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
