"""Stanford Drone Dataset scenes: Y-net/NSP semantic masks with per-video scales.

A video ``<scene>_<n>`` (e.g. ``coupa_0``) reads ``sdd/masks/<scene>_<n>_mask.png`` (values 1..5,
see `SDD_LABELS`), its scale from ``sdd/trajnet/H_SDD.txt`` and its drone image from
``sdd/reference/<scene>_<n>.jpg``. The mask's pixel space is the trajectories' pixel space.
"""

from __future__ import annotations

import difflib
import functools
import os
import re
from pathlib import Path

import cv2
import numpy as np
import yaml

from nsp_env.scenes.scene import (
    DatasetNotFoundError,
    LabelSpec,
    Scene,
    SceneError,
    Terrain,
    border_entries,
    dataset_dir,
    reference_image,
)

# Raw label values of the SDD masks (data README); the roles are certain, the names read off images.
SDD_WALKWAY = 1
SDD_ROAD = 2
SDD_STRUCTURE = 3
SDD_GRASS = 4
SDD_TREE = 5

SDD_LABELS: dict[int, LabelSpec] = {
    SDD_WALKWAY: LabelSpec(SDD_WALKWAY, "walkway", Terrain.FREE, (212, 204, 188)),
    SDD_ROAD: LabelSpec(SDD_ROAD, "road", Terrain.FREE, (128, 128, 136)),
    SDD_STRUCTURE: LabelSpec(SDD_STRUCTURE, "structure", Terrain.OBSTACLE, (150, 84, 64)),
    SDD_GRASS: LabelSpec(SDD_GRASS, "grass", Terrain.WEAK, (128, 182, 92)),
    SDD_TREE: LabelSpec(SDD_TREE, "tree", Terrain.OBSTACLE, (38, 96, 46)),
}

#: Scale used when neither H_SDD.txt nor estimated_scales.yaml lists a video, m/px.
DEFAULT_SDD_METRES_PER_PIXEL = 0.04
#: Agent disc radius in SDD pixels (NSP paper).
SDD_AGENT_RADIUS_PX = 15.0
#: Spawn/goal cells: walkable cells this close to the map border, px (2.4 m at 0.04 m/px).
SDD_ENTRY_BAND_PX = 60

_VIDEO_RE = re.compile(r"^([A-Za-z]+)_(\d+)$")


def _split_video(name: str) -> tuple[str, int]:
    """``"coupa_0"`` -> ``("coupa", 0)``; a `SceneError` for anything else."""
    match = _VIDEO_RE.match(name)
    if match is None:
        raise SceneError(
            f"SDD video name {name!r} is not of the form <scene>_<n>, e.g. 'coupa_0' "
            "(list them with nsp_env.scenes.list_scenes())"
        )
    return match.group(1), int(match.group(2))


@functools.lru_cache(maxsize=8)
def _h_sdd_ratios(path: Path) -> dict[str, float]:
    """Video -> metres-per-pixel from the "A" rows of H_SDD.txt (tab-separated, with a header)."""
    lines = path.read_text().splitlines()
    header = [h.strip() for h in lines[0].split("\t")]
    i_file, i_version, i_ratio = (header.index(k) for k in ("File", "Version", "Ratio"))
    out: dict[str, float] = {}
    for line in lines[1:]:
        cells = [c.strip() for c in line.split("\t")]
        if len(cells) <= i_ratio or cells[i_version] != "A":
            continue
        # The B rows are a second measurement; Y-net's pixel data uses A (data README).
        out[Path(cells[i_file]).stem] = float(cells[i_ratio])
    return out


@functools.lru_cache(maxsize=8)
def _estimated_scales(path: Path) -> dict[str, float]:
    """Video -> scale from OpenTraj's estimated_scales.yaml (``scene: {videoN: {scale: s}}``)."""
    data = yaml.safe_load(path.read_text()) or {}
    out: dict[str, float] = {}
    for scene, videos in data.items():
        for video, entry in (videos or {}).items():
            match = re.fullmatch(r"video(\d+)", str(video))
            if match and isinstance(entry, dict) and "scale" in entry:
                out[f"{scene}_{int(match.group(1))}"] = float(entry["scale"])
    return out


def sdd_metres_per_pixel(name: str, root: str | os.PathLike | None = None) -> float:
    """Scale of one SDD video, m/px.

    Order: the "A" row of ``sdd/trajnet/H_SDD.txt`` (reproduces Y-net's pixel data), else
    ``sdd/raw/estimated_scales.yaml`` (e.g. coupa_2, hyang_13), else
    `DEFAULT_SDD_METRES_PER_PIXEL` (0.04, the typical SDD scale) silently, so that a bare folder of
    masks still loads.
    """
    sdd = dataset_dir(root, "sdd")
    h_file = sdd / "trajnet" / "H_SDD.txt"
    if h_file.is_file():
        ratio = _h_sdd_ratios(h_file.resolve()).get(name)
        if ratio is not None:
            return ratio
    yaml_file = sdd / "raw" / "estimated_scales.yaml"
    if yaml_file.is_file():
        scale = _estimated_scales(yaml_file.resolve()).get(name)
        if scale is not None:
            return scale
    return DEFAULT_SDD_METRES_PER_PIXEL


def list_sdd_scenes(root: str | os.PathLike | None = None) -> list[str]:
    """Video names (``"coupa_0"``, ...) with a mask under ``sdd/masks``, in natural order."""
    masks = dataset_dir(root, "sdd") / "masks"
    names = [p.name[: -len("_mask.png")] for p in masks.glob("*_mask.png")]
    names = [n for n in names if _VIDEO_RE.match(n)]
    return sorted(names, key=_split_video)


def _read_mask(path: Path) -> np.ndarray:
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise SceneError(f"SDD mask {path} could not be read as an image; re-download it")
    if mask.ndim == 3:
        # Some republished masks are 3-channel grey; the label is any (equal) channel.
        if not all(np.array_equal(mask[..., 0], mask[..., c]) for c in range(1, mask.shape[2])):
            raise SceneError(f"SDD mask {path} has differing colour channels; expected grey labels")
        mask = mask[..., 0]
    return mask


def load_sdd_scene(name: str, root: str | os.PathLike | None = None) -> Scene:
    """Load SDD video ``name`` (``"coupa_0"``, or ``"sdd/coupa_0"``) as ``Scene("sdd/coupa_0")``.

    Spawn and goal cells are the walkable cells within `SDD_ENTRY_BAND_PX` of the border (all
    walkable cells if the border is blocked). The background is the RGB drone image when it exists
    and matches the mask's size, else ``None``.
    """
    name = name.removeprefix("sdd/")
    _split_video(name)  # reject malformed names (and path tricks) before touching the disk
    sdd = dataset_dir(root, "sdd")
    mask_path = sdd / "masks" / f"{name}_mask.png"
    if not mask_path.is_file():
        try:
            videos = list_sdd_scenes(root)
        except DatasetNotFoundError:
            videos = []
        close = difflib.get_close_matches(name, videos, n=1)
        hint = f" (did you mean 'sdd/{close[0]}'?)" if close else ""
        raise DatasetNotFoundError(
            f"SDD mask {mask_path} not found{hint}; known videos: {', '.join(videos) or 'none'}"
        )
    labels = _read_mask(mask_path)

    walkable = np.isin(labels, [v for v, s in SDD_LABELS.items() if s.terrain != Terrain.OBSTACLE])
    entries = border_entries(walkable, SDD_ENTRY_BAND_PX)
    background = reference_image(sdd / "reference" / f"{name}.jpg", labels.shape)

    return Scene(
        name=f"sdd/{name}",
        labels=labels,
        label_specs=SDD_LABELS,
        metres_per_pixel=sdd_metres_per_pixel(name, root),
        spawn_mask=entries,
        goal_mask=entries,
        agent_radius_px=SDD_AGENT_RADIUS_PX,
        hyperparameter_set="sdd",
        background=background,
    )
