"""Train / validation / test splits (spec "Decisions": model selection on held-out TRAIN videos).

SDD: the NSP test pickle is the test set; validation is a fixed list of NSP training videos,
one from each of five scene families, holding 1,011 of the 6,438 training pedestrians (15.7 %);
the remaining 22 training videos train. Videos, not windows, are held out so that validation
never sees a scene's other windows. ETH/UCY: the Social-GAN fold's own ``val`` folder.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch

from nsp_env.datasets.nsp_pickle import load_nsp_split
from nsp_env.datasets.sgan import load_sgan
from nsp_env.datasets.windows import WindowBatch

#: Held-out NSP training videos (pedestrians: 301 + 149 + 90 + 261 + 210 = 1,011). coupa_3, the
#: only coupa video in train, stays in train; the raw-annotated videos (gates_4..8, hyang_7,
#: nexus_3/4) stay in train too because they carry the richest (all-class) neighbours.
SDD_VAL_VIDEOS: tuple[str, ...] = (
    "bookstore_3",
    "deathCircle_3",
    "gates_3",
    "hyang_6",
    "nexus_8",
)


def split_by_videos(
    batch: WindowBatch, val_videos: Sequence[str]
) -> tuple[WindowBatch, WindowBatch]:
    """``(rest, held_out)``: whole videos of ``batch`` moved to the held-out batch."""
    missing = set(val_videos) - set(batch.scene_names)
    if missing:
        raise ValueError(f"validation videos {sorted(missing)} are not in the batch")
    held = torch.as_tensor(
        [i for i, n in enumerate(batch.scene_names) if n in set(val_videos)], dtype=torch.int64
    )
    mask = torch.isin(batch.scene_index, held)
    return batch.select(~mask), batch.select(mask)


def sdd_nsp_splits(
    root: str | os.PathLike | None = None,
    val_videos: Sequence[str] = SDD_VAL_VIDEOS,
    with_neighbours: bool = True,
    cache: bool | str | os.PathLike = True,
) -> dict[str, WindowBatch]:
    """``{"train", "val", "test"}`` NSP SDD windows in pixels; test carries ``goals_ynet``."""
    train_all = load_nsp_split(root, "train", with_neighbours=with_neighbours, cache=cache)
    train, val = split_by_videos(train_all, val_videos)
    test = load_nsp_split(root, "test", with_neighbours=with_neighbours, cache=cache)
    return {"train": train, "val": val, "test": test}


def sgan_splits(
    root: str | os.PathLike | None = None,
    fold: str = "eth",
    stride: int = 1,
    with_neighbours: bool = True,
    context_radius: float | None = None,
) -> dict[str, WindowBatch]:
    """``{"train", "val", "test"}`` of a Social-GAN fold, world metres (see `load_sgan`)."""
    return {
        split: load_sgan(
            root,
            fold,
            split,
            stride=stride,
            with_neighbours=with_neighbours,
            context_radius=context_radius,
        )
        for split in ("train", "val", "test")
    }
