"""Training data of one dataset: splits and the obstacle fields of their scenes.

Both datasets are served in the pixel space of their maps (spec 1.2): SDD natively, ETH/UCY
through Y-net's homographies (`nsp_env.datasets.sgan.sgan_to_pixels`), one fold of the
Social-GAN leave-one-out split at a time.
"""

from __future__ import annotations

import functools
import os

import torch

from nsp_env.datasets import sdd_nsp_splits
from nsp_env.datasets.sgan import SGAN_FOLDS, load_sgan, sgan_to_pixels
from nsp_env.datasets.windows import WindowBatch
from nsp_env.physics.environment import ObstacleField
from nsp_env.scenes import load_scene

#: Start a training / validation window every this many frames (1.6 s). Social-GAN's stride 1
#: repeats every pedestrian in up to 20 overlapping windows; 4 keeps a quarter of them, which
#: fits the 2-core training budget. Test windows always use stride 1 (the standard protocol).
ETH_UCY_TRAIN_STRIDE = 4
#: Context agents farther than this from the predicted pedestrian (at the same frame) are
#: dropped, metres. The largest neighbour radius, r_col = 75 px, is 3.8 m on eth's map (the
#: coarsest, 0.051 m/px); 6 m leaves room for the prediction to stray from the ground truth.
ETH_UCY_CONTEXT_RADIUS_M = 6.0

DATASETS = ("sdd", "eth_ucy")

#: 2r, the contact distance of the paper's collision rate (spec 8): 30 px on SDD (r = 15 px)
#: and 0.4 m on ETH/UCY (r = 0.2 m).
SDD_COLLISION_DISTANCE_PX = 30.0
ETH_UCY_COLLISION_DISTANCE_M = 0.4


@functools.cache
def _scene_field(scene: str, root: str | None) -> ObstacleField:
    return ObstacleField.from_scene(load_scene(scene, root=root))


def scene_fields(
    batch: WindowBatch, prefix: str, root: str | os.PathLike | None = None
) -> dict[int, ObstacleField]:
    """Obstacle tables keyed by ``batch.scene_index`` for the scenes ``<prefix>/<name>``
    (cached per scene)."""
    key = None if root is None else str(root)
    return {i: _scene_field(f"{prefix}/{name}", key) for i, name in enumerate(batch.scene_names)}


def sdd_fields(
    batch: WindowBatch, root: str | os.PathLike | None = None
) -> dict[int, ObstacleField]:
    """Obstacle tables of SDD videos keyed by ``batch.scene_index`` (cached per video)."""
    return scene_fields(batch, "sdd", root)


def first_windows(batch: WindowBatch, n_agents: int) -> WindowBatch:
    """The whole windows of the first ``n_agents`` agents (neighbours stay consistent)."""
    wanted = torch.unique(batch.window_id[:n_agents])
    return batch.select(torch.isin(batch.window_id, wanted))


def load_sdd(root: str | os.PathLike | None = None) -> dict[str, tuple[WindowBatch, dict]]:
    """``{"train" | "val" | "test": (windows, fields)}`` of the NSP SDD windows."""
    splits = sdd_nsp_splits(root)
    return {name: (batch, sdd_fields(batch, root)) for name, batch in splits.items()}


def load_eth_ucy(
    fold: str,
    root: str | os.PathLike | None = None,
    train_stride: int = ETH_UCY_TRAIN_STRIDE,
    context_radius_m: float = ETH_UCY_CONTEXT_RADIUS_M,
) -> dict[str, tuple[WindowBatch, dict]]:
    """``{"train" | "val" | "test": (windows in map pixels, fields)}`` of one leave-one-out
    fold: train and validation are the fold's own Social-GAN folders (the other four scenes),
    test is the held-out scene. Keep `load_sgan` for the same windows in metres."""
    if fold not in SGAN_FOLDS:
        raise ValueError(f"unknown ETH/UCY fold {fold!r}; choose one of {', '.join(SGAN_FOLDS)}")
    out = {}
    for split in ("train", "val", "test"):
        stride = 1 if split == "test" else train_stride
        metres = load_sgan(root, fold, split, stride=stride, context_radius=context_radius_m)
        batch = sgan_to_pixels(metres, root)
        out[split] = (batch, scene_fields(batch, "eth_ucy", root))
    return out


def load_eth_ucy_test(fold: str, root: str | os.PathLike | None = None) -> tuple[WindowBatch, dict]:
    """(test windows in map pixels, obstacle fields) of one fold, as `load_eth_ucy`'s "test"
    split (stride 1, the same context radius) without loading the training splits."""
    if fold not in SGAN_FOLDS:
        raise ValueError(f"unknown ETH/UCY fold {fold!r}; choose one of {', '.join(SGAN_FOLDS)}")
    metres = load_sgan(root, fold, "test", stride=1, context_radius=ETH_UCY_CONTEXT_RADIUS_M)
    batch = sgan_to_pixels(metres, root)
    del metres
    return batch, scene_fields(batch, "eth_ucy", root)


def load_training_data(
    dataset: str, fold: str | None = None, root: str | os.PathLike | None = None
) -> dict[str, tuple[WindowBatch, dict]]:
    """The splits of ``dataset`` ("sdd", or "eth_ucy" with a ``fold``), in map pixels."""
    if dataset == "sdd":
        if fold is not None:
            raise ValueError("SDD has one split; --fold is for eth_ucy")
        return load_sdd(root)
    if dataset == "eth_ucy":
        if fold is None:
            raise ValueError(f"eth_ucy needs a fold: one of {', '.join(SGAN_FOLDS)}")
        return load_eth_ucy(fold, root)
    raise ValueError(f"unknown dataset {dataset!r}; choose one of {', '.join(DATASETS)}")


def collision_distances(
    dataset: str, batches: list[WindowBatch], root: str | os.PathLike | None = None
) -> dict[str, float]:
    """2r in map pixels for every scene of ``batches``: 30 px on SDD; 0.4 m over each ETH/UCY
    map's metres per pixel."""
    names = sorted({n for b in batches for n in b.scene_names})
    if dataset == "sdd":
        return dict.fromkeys(names, SDD_COLLISION_DISTANCE_PX)
    return {
        n: ETH_UCY_COLLISION_DISTANCE_M / load_scene(f"eth_ucy/{n}", root=root).metres_per_pixel
        for n in names
    }


def scene_distances(collision_distance: dict[str, float], batch: WindowBatch) -> torch.Tensor:
    """2r per ``batch.scene_names`` entry, from a scene name -> 2r mapping (px)."""
    missing = sorted(set(batch.scene_names) - set(collision_distance))
    if missing:
        raise ValueError(f"collision_distance lacks the scenes {missing}")
    return torch.tensor([collision_distance[n] for n in batch.scene_names])
