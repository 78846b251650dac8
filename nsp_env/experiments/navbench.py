"""``nsp-env navbench``: controllers of CrowdNav-v0's agent over fixed seeds, scored with the
social navigation metrics (`nsp_env.metrics.episode`), summarised per (scene, controller) as the
mean and a 95 % interval (Wilson score for rates, Student t for the rest).

Every controller walks the same episodes: the seeds ``first_seed .. first_seed + episodes - 1``
give the start, the goal and the crowd's start, the same for all controllers (the crowd then
reacts to what the agent does). Two tasks:

* ``social`` (default): the social-navigation task that RL trains on (`CrowdNavVectorEnv`'s
  default: egocentric goal-frame observations and actions, `RewardConfig.crowdnav`, the
  background keeps its density). All episodes of a cell run as one batch of B environments in
  one tensor step; environment i starts from seed ``first_seed + i`` (the vector env's seeds),
  whatever the batch. Controllers that act in world axes have their actions turned into the
  goal frame (`nsp_env.env.observation.to_frame`).
* ``classic``: one `CrowdNavEnv` (world-axes observations and actions) per scene,
  ``reset(seed=s)`` episode after episode.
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
    ("collision", "contact (any)", "{:.2f}"),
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
    task: str = "social"  # or "classic" (module docstring)
    batch: int = 100  # social task: episodes per batched step (memory, not results)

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


def evaluation_env(num_envs: int, **kwargs: Any) -> Any:
    """A `CrowdNavVectorEnv` of ``num_envs`` environments that does not autoreset: an ended
    episode's environment keeps its final state in ``sim.state`` after the step (navbench
    records that frame), and its later steps are ignored."""
    from nsp_env.env.vector_env import CrowdNavVectorEnv

    class EvaluationVectorEnv(CrowdNavVectorEnv):
        _resetting = False

        def reset(self, **kw: Any):  # type: ignore[override]
            self._resetting = True
            try:
                return super().reset(**kw)
            finally:
                self._resetting = False

        def _restart(self, done):  # only reset() starts episodes
            if self._resetting:
                super()._restart(done)

    return EvaluationVectorEnv(num_envs, **kwargs)


def run_social_episodes(
    env: Any, controller: Any, seeds: Sequence[int], on_step: Callable[[], None] | None = None
) -> list[dict[str, float]]:
    """The social task's metrics of ``len(seeds)`` episodes run as one batch of
    ``env.num_envs`` (= len(seeds)) environments of an `evaluation_env`; environment i starts
    from ``seeds[i]``. World-axes controllers' actions are turned into the goal frame."""
    import numpy as np
    import torch

    from nsp_env.env.observation import goal_frame, to_frame
    from nsp_env.metrics.recorder import EpisodeRecorder

    seeds = [int(s) for s in seeds]
    if env.num_envs != len(seeds):
        raise ValueError(f"{len(seeds)} seeds for an env of {env.num_envs} environments")
    obs, _ = env.reset(seed=seeds)
    controller.reset_batch(env, seeds)
    recorder = EpisodeRecorder(0)
    recorder.start(env.sim)
    b, n = env.num_envs, env.config.n_agents
    running = np.ones(b, bool)
    success = np.zeros(b, bool)
    truncated_at_end = np.zeros(b, bool)
    contact = torch.zeros(b, n, dtype=torch.bool)
    while running.any():
        action = np.asarray(controller.act_batch(obs, env), dtype=np.float32)
        if controller.frame == "world":
            axis = goal_frame(env.sim.state, 0)
            action = to_frame(torch.as_tensor(action, device=env.device), axis).cpu().numpy()
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated | truncated
        contact[:, 0] = torch.as_tensor(info["collision"])
        recorder.record(env.sim, contact, torch.as_tensor(done & running))
        success |= running & terminated & info["arrived"]
        truncated_at_end |= running & truncated
        running &= ~done
        if on_step is not None:
            on_step()
    rows = recorder.finish(torch.as_tensor(success), torch.as_tensor(truncated_at_end))
    return [{"seed": s, **row} for s, row in zip(seeds, rows, strict=True)]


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
    from nsp_env.errors import ConfigError
    from nsp_env.experiments.controllers import controller_label, make_controller

    if settings.task not in ("social", "classic"):
        raise ConfigError(f"unknown navbench task {settings.task!r}; choose social or classic")
    controllers = {name: make_controller(name) for name in settings.controllers}  # fail early
    background = settings.background or default_background_policy()
    seeds = settings.seeds
    social = settings.task == "social"
    budget = len(settings.scenes) * len(controllers) * len(seeds) * settings.max_steps
    bar = tqdm(total=budget, desc="navbench steps (at most)", disable=not progress, leave=False)
    results = []
    chunks = [seeds[i : i + settings.batch] for i in range(0, len(seeds), settings.batch)]
    for scene in settings.scenes:
        common = {
            "scene": scene,
            "n_background": settings.n_background,
            "background_policy": background,
            "max_steps": settings.max_steps,
            "data_root": settings.data_root,
        }
        if social:
            env = {len(c): evaluation_env(len(c), **common) for c in chunks}
        else:
            env = CrowdNavEnv(**common)
        for name, controller in controllers.items():
            bar.set_postfix_str(f"{scene} {name}")
            start = time.perf_counter()
            done_before = bar.n
            if social:
                rows = []
                for chunk in chunks:
                    per_step = len(chunk)
                    rows += run_social_episodes(
                        env[len(chunk)], controller, chunk, lambda k=per_step: bar.update(k)
                    )
            else:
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
        for e in env.values() if social else [env]:
            e.close()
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
