"""Training throughput: one epoch of stage 1 (Goal-Network) and stage 2 (Collision-Network).

The same code path as ``nsp-env train`` (`nsp_env.training.trainer.train_stage`) on the NSP SDD
training windows (validation videos held out), one epoch each into a temporary folder, with
the stage defaults of `nsp_env.training.pipeline.STAGE_DEFAULTS`. The epoch time includes the
validation pass and the checkpoint writes, as in a real run.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path


def epoch_times(root: str | None = None) -> list[dict]:
    """Seconds per epoch and agent-windows per second for stages 1 and 2 (needs SDD data)."""
    from nsp_env.models.config import NSPConfig
    from nsp_env.models.networks import NSPModel
    from nsp_env.training.data import load_sdd
    from nsp_env.training.pipeline import STAGE_DEFAULTS
    from nsp_env.training.trainer import train_stage

    data = load_sdd(root)
    (train, fields), (val, val_fields) = data["train"], data["val"]
    windows = int(train.window_id.unique().numel())
    rows = []
    model = NSPModel(NSPConfig.for_dataset("sdd"))
    with tempfile.TemporaryDirectory() as folder:
        for stage in ("goal", "collision"):
            config = dataclasses.replace(STAGE_DEFAULTS[stage], epochs=1, max_minutes=math.inf)
            start = time.perf_counter()
            train_stage(
                model,
                train,
                val,
                fields,
                config,
                Path(folder) / stage,
                resume=False,
                val_fields=val_fields,
            )
            seconds = time.perf_counter() - start
            rows.append(
                {
                    "stage": stage,
                    "seconds_per_epoch": round(seconds, 1),
                    "train_agents": train.num_agents,
                    "train_windows": windows,
                    "agents_per_second": round(train.num_agents / seconds, 1),
                    "windows_per_second": round(windows / seconds, 1),
                }
            )
    return rows
