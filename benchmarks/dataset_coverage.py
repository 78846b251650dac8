"""Coverage of the dataset loaders: windows, pedestrians and recovered neighbours per split.

Usage::

    python benchmarks/dataset_coverage.py [--root DATA] [--cache DIR | --no-cache]
                                          [--trajnet] [--sgan FOLD]

By default the NSP SDD splits (train / val / test, `nsp_env.datasets.sdd_nsp_splits`) are built
with a fresh temporary cache, so the times include the neighbour recovery itself. Columns:
videos, windows, pedestrians (predicted agents), pedestrians with neighbour information,
mean neighbours per agent-frame (over agents with neighbours; "ctx" counts context agents only),
and the seconds taken (val is split off the train load, so its time is included in train's).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

from nsp_env.datasets import (
    SDD_VAL_VIDEOS,
    WindowBatch,
    load_nsp_split,
    load_sdd_trajnet,
    sgan_splits,
    split_by_videos,
)
from nsp_env.paths import data_root


def _row(name: str, b: WindowBatch, seconds: float | None) -> str:
    has = b.has_neighbours
    n_has = int(has.sum())
    counts = b.neighbour_counts()
    ctx = torch.bincount(
        b.neighbour_segment[~b.neighbour_is_predicted], minlength=b.num_agents * b.num_frames
    ).view(b.num_agents, b.num_frames)
    mean_nb = float(counts[has].float().mean()) if n_has else 0.0
    mean_ctx = float(ctx[has].float().mean()) if n_has else 0.0
    pct = 100.0 * n_has / max(b.num_agents, 1)
    secs = "  (in train)" if seconds is None else f"{seconds:12.2f}"
    return (
        f"{name:<8}{len(b.scene_names):>7}{b.num_windows:>9}{b.num_agents:>8}"
        f"{n_has:>9}{pct:>7.1f}%{mean_nb:>9.2f}{mean_ctx:>8.2f}{secs}"
    )


HEADER = (
    f"{'split':<8}{'videos':>7}{'windows':>9}{'peds':>8}{'w/ nbrs':>9}{'%':>8}"
    f"{'nb/a-f':>9}{'ctx':>8}{'seconds':>12}"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=None, help="data root (default: NSP_DATA or ../shared/data)")
    ap.add_argument("--cache", default=None, help="cache folder (default: a fresh temp folder)")
    ap.add_argument("--no-cache", action="store_true", help="recover without any cache")
    ap.add_argument("--trajnet", action="store_true", help="also the TrajNet SDD split")
    ap.add_argument("--sgan", default=None, metavar="FOLD", help="also a Social-GAN fold")
    args = ap.parse_args()
    root = data_root(args.root)

    with tempfile.TemporaryDirectory() as tmp:
        cache: bool | str = False if args.no_cache else (args.cache or tmp)
        print(f"NSP SDD windows (pixels); validation videos: {', '.join(SDD_VAL_VIDEOS)}")
        print(HEADER)
        t0 = time.perf_counter()
        train_all = load_nsp_split(root, "train", cache=cache)
        train, val = split_by_videos(train_all, SDD_VAL_VIDEOS)
        t_train = time.perf_counter() - t0
        t0 = time.perf_counter()
        test = load_nsp_split(root, "test", cache=cache)
        t_test = time.perf_counter() - t0
        print(_row("train", train, t_train))
        print(_row("val", val, None))
        print(_row("test", test, t_test))
        print(_row("all-trn", train_all, None))
        print("\nper test video (pedestrians, with neighbours):")
        for name, sb in test.per_scene():
            print(f"  {name:<14}{sb.num_agents:>6}{int(sb.has_neighbours.sum()):>6}")

    if args.trajnet:
        print("\nSDD TrajNet split (pixels, one agent per 20-frame segment)")
        print(HEADER)
        for split in ("train", "test"):
            t0 = time.perf_counter()
            b = load_sdd_trajnet(root, split)
            print(_row(split, b, time.perf_counter() - t0))

    if args.sgan:
        print(f"\nETH/UCY Social-GAN fold {args.sgan} (metres, stride 1)")
        print(HEADER)
        t0 = time.perf_counter()
        splits = sgan_splits(root, args.sgan)
        dt = time.perf_counter() - t0
        for split, b in splits.items():
            print(_row(split, b, dt if split == "train" else None))


if __name__ == "__main__":
    main()
