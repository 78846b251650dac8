"""Checks of the options of ``nsp-env train`` / `run_training`, run before any data is loaded
or any file is written, so that a bad value costs no data load and leaves no run folder."""

from __future__ import annotations

import math
from pathlib import Path

from nsp_env.datasets.sgan import SGAN_FOLDS
from nsp_env.errors import ConfigError

STAGE_CHOICES = ("goal", "collision", "cvae", "all", "goals")
GOAL_MODELS = ("cvae", "unet")
DATASET_CHOICES = ("sdd", "eth_ucy")
#: torch.Generator's seed range.
SEED_LIMIT = 2**63


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_count(option: str, value) -> None:
    if value is None:
        return
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(f"{option} must be a positive integer, got {value!r}")


def _check_positive(option: str, value, allow_inf: bool = False) -> None:
    if value is None:
        return
    ok = _is_number(value) and value > 0 and (math.isfinite(value) or allow_inf)
    if not ok:
        bound = "a number > 0 (inf: no limit)" if allow_inf else "a finite number > 0"
        raise ConfigError(f"{option} must be {bound}, got {value!r}")


def _check_weight(option: str, value) -> None:
    if value is None:
        return
    if not (_is_number(value) and math.isfinite(value) and value >= 0):
        raise ConfigError(f"{option} must be a finite number >= 0, got {value!r}")


def check_training_options(
    out: Path,
    stage: str,
    dataset: str,
    fold: str | None,
    epochs: int | None,
    lr: float | None,
    batch_agents: int | None,
    max_minutes: float | None,
    seed: int,
    limit_agents: int | None,
    collision_weight: float | None,
    crowd_weight: float | None,
    goal_model: str,
    kl_weight: float,
) -> None:
    """Raise ValueError (FileNotFoundError for a missing earlier stage) naming the option and
    its valid range for the first bad value; every check is cheap and touches no file."""
    if stage not in STAGE_CHOICES:
        raise ConfigError(f"--stage must be one of {', '.join(STAGE_CHOICES)}, got {stage!r}")
    if dataset not in DATASET_CHOICES:
        raise ConfigError(
            f"unknown dataset {dataset!r}; choose one of {', '.join(DATASET_CHOICES)}"
        )
    if dataset == "sdd" and fold is not None:
        raise ConfigError("SDD has one split; --fold is for eth_ucy")
    if dataset == "eth_ucy" and fold not in SGAN_FOLDS:
        raise ConfigError(f"eth_ucy needs a fold: one of {', '.join(SGAN_FOLDS)}, got {fold!r}")
    if goal_model not in GOAL_MODELS:
        raise ConfigError(
            f"--goal-model must be one of {', '.join(GOAL_MODELS)}, got {goal_model!r}"
        )
    _check_count("--epochs", epochs)
    _check_count("--batch-agents", batch_agents)
    _check_count("--limit-agents", limit_agents)
    _check_positive("--lr (Adam learning rate)", lr)
    _check_positive("--max-minutes (wall-time budget per stage)", max_minutes, allow_inf=True)
    _check_weight("--kl-weight (lambda of l_cvae)", kl_weight)
    _check_weight("--collision-weight (lambda_col)", collision_weight)
    _check_weight("--crowd-weight (lambda_crowd)", crowd_weight)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < SEED_LIMIT):
        raise ConfigError(f"--seed must be an integer 0 <= seed < 2**63, got {seed!r}")
    # A stage that starts from an earlier one's checkpoint needs it before the data load.
    needs = {"collision": "goal", "cvae": "collision"}.get(stage)
    if needs is not None and not (out / needs / "best.safetensors").exists():
        raise FileNotFoundError(
            f"{out / needs / 'best.safetensors'} is missing: run "
            f"`nsp-env train --stage {needs} --out {out}` first"
        )
