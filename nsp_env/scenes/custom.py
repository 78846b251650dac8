"""User-drawn scenes: a label PNG described by a small YAML file (format: docs/scenes.md).

Example::

    map: hall.png             # label PNG, path relative to this file
    metres_per_pixel: 0.04
    labels:
      0: {name: floor, terrain: free}
      1: {name: wall, terrain: obstacle, colour: [90, 90, 90]}
      2: {name: lawn, terrain: weak}
    agent_radius_m: 0.25      # or agent_radius_px
    spawn: boundary           # or a list of [x0, y0, x1, y1] pixel rectangles
    goals: [[0, 0, 100, 50]]

Every problem raises a `SceneError` that names the file, the problem and the fix.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from nsp_env.errors import excerpt
from nsp_env.scenes.limits import (
    MAX_SCENE_YAML_BYTES,
    LimitError,
    bounded_safe_load,
    check_image_size,
    max_map_pixels,
)
from nsp_env.scenes.palette import TERRAIN_COLOURS, default_label_colours
from nsp_env.scenes.scene import LabelSpec, Scene, SceneError, Terrain, boundary_band

#: Terrain names accepted in a label table.
TERRAIN_NAMES: dict[str, Terrain] = {
    "free": Terrain.FREE,
    "obstacle": Terrain.OBSTACLE,
    "weak": Terrain.WEAK,
}
#: Render colour of a label that gives none and whose name says nothing known, by terrain (the
#: SDD palette; `nsp_env.scenes.palette` shades further labels of one terrain).
DEFAULT_COLOURS: dict[Terrain, tuple[int, int, int]] = TERRAIN_COLOURS
#: Columns of spec table 9.6.
HYPERPARAMETER_SETS: tuple[str, ...] = ("sdd", "eth", "hotel", "univ", "zara1", "zara2")
#: Scales a map may have, m/px: 1 mm to 10 m a pixel (SDD about 0.04, ETH/UCY maps 0.02-0.05).
MIN_METRES_PER_PIXEL = 1e-3
MAX_METRES_PER_PIXEL = 10.0
#: Width of the "boundary" spawn/goal band when the file gives no boundary_width_px, metres.
DEFAULT_BOUNDARY_M = 2.4
#: Default agent radius, metres at the map's scale: 0.3 m (a body's half-width, as on the
#: built-in scenes) for SDD-trained parameters, the paper's 0.2 m for the ETH/UCY sets. (The
#: paper's 15 px SDD radius is a pixel size, 0.6 m on a 0.04 m/px map, 0.75 m at 0.05 m/px: too
#: wide for a user's map, where a goal by the border could not be reached.)
DEFAULT_AGENT_RADIUS_SDD_M = 0.3
DEFAULT_AGENT_RADIUS_M = 0.2

_REQUIRED_KEYS = ("map", "metres_per_pixel", "labels")
_OPTIONAL_KEYS = (
    "name",
    "agent_radius_m",
    "agent_radius_px",
    "spawn",
    "goals",
    "background",
    "hyperparameter_set",
    "boundary_width_px",
)
_LABEL_KEYS = ("name", "terrain", "colour", "color")
_BOUNDARY = "boundary"


class _Reporter:
    """Builds `SceneError`s that start with the scene file's path."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, problem: str) -> SceneError:
        return SceneError(f"scene file {self.path}: {problem}")


def _is_number(value: Any) -> bool:
    # bool is an int subclass; "true" as a scale is a mistake, not 1.
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive(
    data: Mapping[str, Any], key: str, err: _Reporter, upper: float | None = None, why: str = ""
) -> float:
    value = data[key]
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise err(f"{key} must be a positive number, got {excerpt(value)} ({type(value).__name__})")
    if upper is not None and value > upper:
        raise err(f"{key} = {excerpt(value)} is above {upper:g}{why}")
    return float(value)


def _read_image(
    path: Path, flags: int, what: str, err: _Reporter, max_pixels: int | None = None
) -> np.ndarray:
    if path.is_dir():
        raise err(f"{what} {path} is a folder, not an image file; point it at the PNG file")
    if not path.is_file():
        raise err(f"{what} {path} not found; fix the path (it is relative to the scene file)")
    # imdecode of the raw bytes: works for non-ASCII paths and does not print cv2 warnings.
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise err(f"{what} {path} cannot be read ({exc}); check the file's permissions") from None
    try:  # from the header, before decoding: a 390 KB PNG can hold 20000 x 20000 px
        check_image_size(data.tobytes()[:65536], max_map_pixels(max_pixels))
    except LimitError as exc:
        raise err(f"{what} {path} {exc}") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise err(f"{what} {path} is not a readable image; save it as a PNG")
    return image


def read_label_png(
    path: Path, err: _Reporter | None = None, max_pixels: int | None = None
) -> np.ndarray:
    """``[H, W]`` uint8 label values of a label PNG (grey, or colour with equal channels), at
    most ``max_pixels`` (default `nsp_env.scenes.limits.max_map_pixels`)."""
    err = err or _Reporter(path)
    raw = _read_image(path, cv2.IMREAD_UNCHANGED, "map image", err, max_pixels)
    if raw.ndim == 3:
        colour = raw[..., :3]  # an alpha channel (e.g. from a paint program) carries no label
        if not all(np.array_equal(colour[..., 0], colour[..., c]) for c in range(1, 3)):
            raise err(
                f"map image {path} has differing colour channels; a label map must be greyscale "
                "(or colour with R = G = B), one label value per pixel"
            )
        raw = colour[..., 0]
    if not np.issubdtype(raw.dtype, np.integer):
        raise err(f"map image {path} has {raw.dtype} pixels; save it as an 8-bit PNG")
    if raw.size and int(raw.max()) > 255:
        raise err(f"map image {path} has label values above 255; save it as an 8-bit PNG")
    return raw.astype(np.uint8)


def _label_value(key: Any, err: _Reporter) -> int:
    if isinstance(key, str) and key.strip().isdigit():
        key = int(key)
    if not isinstance(key, int) or isinstance(key, bool) or not 0 <= key <= 255:
        raise err(f"labels: key {excerpt(key)} must be a pixel value, an integer 0..255")
    return key


def _label_specs(raw: Any, err: _Reporter) -> dict[int, LabelSpec]:
    if not isinstance(raw, Mapping) or not raw:
        raise err(
            "labels must be a mapping from pixel value to {name, terrain, colour}, "
            "e.g. labels: {0: {name: floor, terrain: free}}"
        )
    specs: dict[int, LabelSpec] = {}
    unnamed: dict[int, tuple[str, Terrain]] = {}  # labels without a colour
    for key, entry in raw.items():
        value = _label_value(key, err)
        if value in specs or value in unnamed:
            raise err(f"labels: pixel value {value} is declared twice")
        if isinstance(entry, str):
            entry = {"terrain": entry}  # shorthand "3: obstacle"
        if not isinstance(entry, Mapping):
            raise err(f"labels: entry for {value} must be a mapping {{name, terrain, colour}}")
        unknown = sorted(set(map(str, entry)) - set(_LABEL_KEYS))
        if unknown:
            raise err(
                f"labels: entry for {value} has unknown keys {excerpt(unknown)}; use {_LABEL_KEYS}"
            )
        if "terrain" not in entry:
            raise err(f"labels: entry for {value} needs a terrain ({', '.join(TERRAIN_NAMES)})")
        terrain_name = entry["terrain"]
        terrain = TERRAIN_NAMES.get(str(terrain_name).strip().lower())
        if terrain is None:
            raise err(
                f"labels: unknown terrain {excerpt(terrain_name)} for value {value}; "
                f"use one of {', '.join(TERRAIN_NAMES)}"
            )
        name = entry.get("name", f"label_{value}")
        if not isinstance(name, str) or not name:
            raise err(f"labels: name of value {value} must be a non-empty string")
        colour = entry.get("colour", entry.get("color"))
        if colour is None:
            unnamed[value] = (name, terrain)
            continue
        if (
            not isinstance(colour, (list, tuple))
            or len(colour) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) for c in colour)
            or not all(0 <= c <= 255 for c in colour)
        ):
            raise err(f"labels: colour of value {value} must be [r, g, b] with integers 0..255")
        specs[value] = LabelSpec(value, name, terrain, (colour[0], colour[1], colour[2]))
    # Labels without a colour: by name (roads unlike walkways, trees unlike buildings), else
    # by terrain in a shade of their own.
    for value, colour in default_label_colours(unnamed).items():
        name, terrain = unnamed[value]
        specs[value] = LabelSpec(value, name, terrain, colour)
    return dict(sorted(specs.items()))


def _region(raw: Any, key: str, walkable: np.ndarray, band_px: int, err: _Reporter) -> np.ndarray:
    """The spawn or goal mask of one ``spawn``/``goals`` entry."""
    height, width = walkable.shape
    if raw is None or raw == _BOUNDARY:
        mask = walkable & boundary_band(walkable.shape, band_px)
        if not mask.any():
            raise err(
                f"{key}: 'boundary' has no walkable cell within {band_px} px of the map border; "
                "open the map at the border, raise boundary_width_px, or give rectangles"
            )
        return mask
    if isinstance(raw, str) or not isinstance(raw, (list, tuple)) or not raw:
        raise err(
            f"{key} must be 'boundary' or a list of [x0, y0, x1, y1] pixel rectangles, "
            f"got {excerpt(raw)}"
        )
    if len(raw) == 4 and all(_is_number(v) for v in raw):
        raw = [raw]  # a single rectangle written without the outer list
    mask = np.zeros_like(walkable)
    for rect in raw:
        if (
            not isinstance(rect, (list, tuple))
            or len(rect) != 4
            or not all(_is_number(v) and math.isfinite(v) for v in rect)
        ):
            raise err(
                f"{key}: {excerpt(rect)} is not a rectangle [x0, y0, x1, y1] of pixel numbers"
            )
        x0, y0, x1, y1 = rect
        if not (x1 > x0 and y1 > y0):
            raise err(f"{key}: rectangle {list(rect)} needs x0 < x1 and y0 < y1")
        # Half-open pixel ranges, like the map's own cells: col in [x0, x1), row in [y0, y1).
        c0, c1 = max(0, math.floor(x0)), min(width, math.ceil(x1))
        r0, r1 = max(0, math.floor(y0)), min(height, math.ceil(y1))
        if c0 >= c1 or r0 >= r1:
            raise err(
                f"{key}: rectangle {list(rect)} lies outside the {width}x{height} px map; "
                "coordinates are [x0, y0, x1, y1] in pixels, x = column, y = row"
            )
        if not walkable[r0:r1, c0:c1].any():
            raise err(
                f"{key}: rectangle {list(rect)} lies entirely on obstacles; "
                "move it onto walkable cells"
            )
        mask[r0:r1, c0:c1] = True
    return mask & walkable


def load_custom_scene(path: str | os.PathLike, max_map_pixels: int | None = None) -> Scene:
    """Load a user-drawn scene from its YAML description (see the module docstring).

    ``max_map_pixels`` bounds the map and background images (default ``NSP_MAX_MAP_PIXELS``,
    else `nsp_env.scenes.limits.DEFAULT_MAX_MAP_PIXELS`); the YAML's size and nesting are
    bounded too (`nsp_env.scenes.limits`)."""
    path = Path(path).expanduser()
    err = _Reporter(path)
    if path.is_dir():
        raise err("is a folder, not a scene file; give the path to the scene's .yaml file")
    if not path.is_file():
        raise err("not found; check the path to the scene's .yaml file")
    size = path.stat().st_size
    if size > MAX_SCENE_YAML_BYTES:
        raise err(
            f"is {size:,} bytes, above the {MAX_SCENE_YAML_BYTES:,}-byte bound for a scene file "
            "(docs/scenes.md, 'Limits'); a scene YAML is a few hundred bytes: give the .yaml, "
            "not the map"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise err(f"cannot be read ({exc}); check the file's permissions") from None
    except UnicodeDecodeError as exc:
        raise err(f"is not a UTF-8 text (YAML) file ({exc}); give the scene's .yaml file") from None
    try:
        data = bounded_safe_load(text)
    except LimitError as exc:
        raise err(f"{exc} (docs/scenes.md, 'Limits')") from None
    except yaml.YAMLError as exc:
        raise err(f"is not valid YAML ({str(exc)[:400]}); fix the syntax") from None
    if not isinstance(data, Mapping):
        raise err("must hold a mapping with keys map, metres_per_pixel, labels")
    keys = set(map(str, data))
    unknown = sorted(keys - set(_REQUIRED_KEYS) - set(_OPTIONAL_KEYS))
    if unknown:
        hints = []
        for k in unknown[:5]:
            close = difflib.get_close_matches(k, _REQUIRED_KEYS + _OPTIONAL_KEYS, n=1)
            hints.append(
                f"{excerpt(k)}" + (f" (did you mean {excerpt(close[0])}?)" if close else "")
            )
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        raise err(
            f"unknown keys {', '.join(hints)}{more}; allowed: {_REQUIRED_KEYS + _OPTIONAL_KEYS}"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise err(f"missing required keys {missing}; add them (see docs/scenes.md)")

    if not isinstance(data["map"], str) or not data["map"]:
        raise err(f"map must be the path to a label PNG, got {excerpt(data['map'])}")
    map_path = path.parent / data["map"]
    labels = read_label_png(map_path, err, max_map_pixels)
    mpp = _positive(
        data, "metres_per_pixel", err, MAX_METRES_PER_PIXEL, " m/px (one pixel a block)"
    )
    if mpp < MIN_METRES_PER_PIXEL:
        raise err(
            f"metres_per_pixel = {mpp:g} is below {MIN_METRES_PER_PIXEL:g} m/px; the scale is "
            "metres per pixel (SDD: about 0.04), not pixels per metre"
        )
    size = max(labels.shape)
    specs = _label_specs(data["labels"], err)

    undeclared = sorted({int(v) for v in np.unique(labels)} - set(specs))
    if undeclared:
        raise err(
            f"map image {map_path} has pixel values {undeclared} that labels does not declare; "
            "add them to labels or repaint those pixels"
        )
    lut = np.zeros(256, dtype=bool)
    for value, spec in specs.items():
        lut[value] = spec.terrain != Terrain.OBSTACLE
    walkable = lut[labels]
    if not walkable.any():
        raise err("the map has no walkable cell; declare a free or weak label and paint it")

    hyper = data.get("hyperparameter_set", "sdd")
    if hyper not in HYPERPARAMETER_SETS:
        raise err(
            f"hyperparameter_set {excerpt(hyper)} is unknown; use one of {HYPERPARAMETER_SETS}"
        )

    if "agent_radius_m" in data and "agent_radius_px" in data:
        raise err("give agent_radius_m or agent_radius_px, not both")
    if "agent_radius_px" in data:
        radius_px = _positive(data, "agent_radius_px", err, size, " px, the map's size")
    elif "agent_radius_m" in data:
        radius_px = _positive(data, "agent_radius_m", err, size * mpp, " m, the map's size")
        radius_px /= mpp
    elif hyper == "sdd":
        radius_px = DEFAULT_AGENT_RADIUS_SDD_M / mpp
    else:
        radius_px = DEFAULT_AGENT_RADIUS_M / mpp

    if "boundary_width_px" in data:
        band_px = _positive(data, "boundary_width_px", err, size, " px, the map's size")
        band_px = max(1, round(band_px))
    else:
        band_px = max(1, round(DEFAULT_BOUNDARY_M / mpp))
    spawn = _region(data.get("spawn"), "spawn", walkable, band_px, err)
    goals = _region(data.get("goals"), "goals", walkable, band_px, err)

    background = None
    if data.get("background") is not None:
        if not isinstance(data["background"], str):
            raise err(f"background must be an image path, got {excerpt(data['background'])}")
        bg_path = path.parent / data["background"]
        image = _read_image(bg_path, cv2.IMREAD_COLOR, "background image", err, max_map_pixels)
        if image.shape[:2] != labels.shape:
            raise err(
                f"background image {bg_path} is {image.shape[1]}x{image.shape[0]} px, the map "
                f"{labels.shape[1]}x{labels.shape[0]}; resize it to the map"
            )
        background = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    name = data.get("name", f"custom/{path.stem}")
    if not isinstance(name, str) or not name:
        raise err(f"name must be a non-empty string, got {excerpt(name)}")
    try:
        return Scene(
            name=name,
            labels=labels,
            label_specs=specs,
            metres_per_pixel=mpp,
            spawn_mask=spawn,
            goal_mask=goals,
            agent_radius_px=radius_px,
            hyperparameter_set=hyper,
            background=background,
        )
    except SceneError as exc:  # anything the checks above missed still names the file
        raise err(str(exc)) from exc
