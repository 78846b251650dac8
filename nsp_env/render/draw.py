"""Draw one frame of a crowd on its scene: a pure function of the state, returning RGB pixels.

Everything is drawn at the *output* resolution (coordinates are scaled, then drawn anti-aliased
with sub-pixel precision), so discs and arrows stay crisp however much the map is shrunk. Goal
force yellow and pedestrian (collision) force light blue as in the NSP-SFM paper's figures; the
environment force purple (the paper's black read like the velocity at a few pixels). Forces are
arrows, the velocity a headless line ending in a dot. By default arrow lengths are in disc
radii (a 1.3 m/s walker's velocity and a 1 m/s^2 force are 3 radii long, capped at 6) and discs
are drawn above arrows, so a crowd stays readable at any zoom; the legend sits in a strip below
the map on every frame.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from nsp_env.scenes.scene import Scene, Terrain

RGB = tuple[int, int, int]

#: Force arrow colours (RGB) by force name, as in the NSP paper's figures.
FORCE_COLOURS: dict[str, RGB] = {
    "goal": (255, 214, 0),
    "pedestrian": (110, 200, 255),
    "environment": (150, 60, 220),
}
#: Colours for force names not in `FORCE_COLOURS` (e.g. a "total" force), in order of appearance.
_EXTRA_FORCE_COLOURS: tuple[RGB, ...] = ((236, 64, 200), (255, 140, 0), (120, 255, 120))
VELOCITY_COLOUR: RGB = (255, 255, 255)
COLLISION_COLOUR: RGB = (235, 30, 30)
OUTLINE_COLOUR: RGB = (25, 25, 25)
#: Ring and pointer around agents driven by a learned policy (CrowdNav's controlled agent): a
#: colour no map or agent palette uses.
LEARNED_COLOUR: RGB = (255, 0, 255)
#: Background of the legend strip below the map.
LEGEND_STRIP_COLOUR: RGB = (245, 245, 245)

#: Reference magnitudes of the disc-scaled arrows: an arrow of this size is ``arrow_radii`` disc
#: radii long. 1.3 m/s is the crowd's mean preferred speed (`SpawnConfig.preferred_speed_mps`).
VELOCITY_REFERENCE_MPS = 1.3
FORCE_REFERENCE_MPS2 = 1.0

#: Weight of the label colours blended over a reference background image, by terrain: enough to
#: tint walkable ground lightly and keep obstacles clearly visible.
LABEL_BLEND: dict[Terrain, float] = {Terrain.FREE: 0.2, Terrain.WEAK: 0.35, Terrain.OBSTACLE: 0.55}
#: Outline drawn around obstacles on a background image (RGB, opacity).
OBSTACLE_EDGE: tuple[RGB, float] = ((40, 20, 10), 0.7)
#: Opacity of the agent-to-goal lines and of the trails (faint, so they never hide the agents).
GOAL_LINE_ALPHA = 0.3
TRAIL_ALPHA = 0.6

_SHIFT = 4  # fixed-point bits for cv2 sub-pixel drawing
_ONE = 1 << _SHIFT
_AA = cv2.LINE_AA
# Clip coordinates so fixed-point values stay far inside int32 even for wild positions.
_COORD_LIMIT = 1e6
_FONT = cv2.FONT_HERSHEY_SIMPLEX

# Resized scene backgrounds, keyed by scene then (out_w, out_h, background). Scenes are frozen
# dataclasses and the map is the costly part of a frame, so reuse it across frames of a video.
_BASE_CACHE: weakref.WeakKeyDictionary[Scene, dict[tuple[int, int, bool], np.ndarray]] = (
    weakref.WeakKeyDictionary()
)


def agent_colours(n: int) -> np.ndarray:
    """``[n, 3]`` uint8 RGB, a stable colour per agent index (golden-ratio hue walk)."""
    if n <= 0:
        return np.zeros((0, 3), dtype=np.uint8)
    idx = np.arange(n)
    hue = (idx * 0.618033988749895 + 0.07) % 1.0
    # Alternate saturation/value a little so neighbouring hues are easier to tell apart.
    sat = np.where(idx % 2 == 0, 0.62, 0.78)
    val = np.where(idx % 3 == 0, 0.98, 0.88)
    hsv = np.stack([hue * 180.0, sat * 255.0, val * 255.0], axis=-1).astype(np.uint8)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0]


def _to_numpy(value: Any, name: str, dtype: Any = np.float64) -> np.ndarray:
    """Array from numpy/torch/sequence input (torch converted without importing torch)."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc


def _points(value: Any, name: str, n: int) -> np.ndarray:
    arr = _to_numpy(value, name)
    if arr.shape != (n, 2):
        raise ValueError(f"{name} must have shape [N, 2] = [{n}, 2] (N agents), got {arr.shape}")
    return arr


def _mask(value: Any, name: str, n: int, default: bool) -> np.ndarray:
    if value is None:
        return np.full(n, default, dtype=bool)
    arr = _to_numpy(value, name, dtype=bool)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape [N] = [{n}] (a flag per agent), got {arr.shape}")
    return arr


def _fixed(xy: np.ndarray, sx: float, sy: float) -> list[list[int]]:
    """Scale ``[..., 2]`` map pixels to output fixed-point ints (as nested lists, for cv2)."""
    out = np.empty(xy.shape, dtype=np.float64)
    # Pixel (col, row) covers [col, col+1): its centre maps to the output pixel centre.
    out[..., 0] = xy[..., 0] * sx - 0.5
    out[..., 1] = xy[..., 1] * sy - 0.5
    out = np.clip(np.nan_to_num(out), -_COORD_LIMIT, _COORD_LIMIT)
    return np.rint(out * _ONE).astype(np.int64).tolist()


def _output_size(scene: Scene, scale: float | None, max_size: int) -> tuple[int, int, float]:
    w, h = scene.width, scene.height
    if scale is None:
        if max_size < 1:
            raise ValueError(f"max_size must be a positive number of pixels, got {max_size}")
        scale = min(1.0, max_size / max(w, h))
    elif not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale}")
    return max(1, round(w * scale)), max(1, round(h * scale)), float(scale)


def _base_image(scene: Scene, out_w: int, out_h: int, background: bool) -> np.ndarray:
    """The scene map at output size (a fresh copy, safe to draw on)."""
    use_bg = background and scene.background is not None
    per_scene = _BASE_CACHE.setdefault(scene, {})
    key = (out_w, out_h, use_bg)
    cached = per_scene.get(key)
    if cached is None:
        labels = scene.colour_map()
        if use_bg:
            bg = np.asarray(scene.background, dtype=np.uint8).astype(np.float32)
            lut = np.zeros(256, dtype=np.float32)
            for terrain, weight in LABEL_BLEND.items():
                lut[int(terrain)] = weight
            weight = lut[scene.terrain][..., None]
            base = (bg * (1.0 - weight) + labels * weight + 0.5).astype(np.uint8)
        else:
            base = labels
        if (out_w, out_h) != (scene.width, scene.height):
            # Upscaled label maps keep hard edges; photos and shrunk maps are filtered.
            if out_w < scene.width:
                interp = cv2.INTER_AREA
            else:
                interp = cv2.INTER_LINEAR if use_bg else cv2.INTER_NEAREST
            base = cv2.resize(base, (out_w, out_h), interpolation=interp)
        if use_bg:
            _outline_obstacles(base, scene, out_w, out_h)
        cached = np.ascontiguousarray(base, dtype=np.uint8)
        cached.flags.writeable = False
        if len(per_scene) > 8:  # a handful of sizes per scene is plenty
            per_scene.clear()
        per_scene[key] = cached
    return cached.copy()


def _outline_obstacles(img: np.ndarray, scene: Scene, out_w: int, out_h: int) -> None:
    """Draw obstacle borders in place: over a photo, the tint alone can be hard to read."""
    mask = scene.obstacle_mask.astype(np.uint8)
    if (out_w, out_h) != (scene.width, scene.height):
        mask = cv2.resize(mask, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return
    colour, alpha = OBSTACLE_EDGE
    overlay = img.copy()
    cv2.drawContours(overlay, contours, -1, colour, 1, _AA)
    cv2.addWeighted(overlay, alpha, img, 1.0 - alpha, 0.0, dst=img)


def _arrow(
    img: np.ndarray,
    p0: list[int],
    p1: list[int],
    colour: RGB,
    halo: RGB,
    thickness: int,
    tip_px: float,
) -> None:
    """Arrow from p0 to p1 (fixed point) with a contrasting halo so it reads on any colour."""
    length = math.hypot(p1[0] - p0[0], p1[1] - p0[1]) / _ONE
    if length < 1.0:
        return
    tip = min(0.45, tip_px / length)
    cv2.arrowedLine(img, p0, p1, halo, thickness + 2, _AA, _SHIFT, tip)
    cv2.arrowedLine(img, p0, p1, colour, thickness, _AA, _SHIFT, tip)


def _text_box(img: np.ndarray, lines: list[str], x: int, y: int, font_scale: float) -> None:
    """Dark translucent box with white text lines, top-left corner at (x, y)."""
    th = max(1, round(font_scale * 2))
    sizes = [cv2.getTextSize(s, _FONT, font_scale, th) for s in lines]
    line_h = max(sz[0][1] + sz[1] for sz in sizes) + max(3, round(6 * font_scale))
    pad = max(3, round(8 * font_scale))
    box_w = max(sz[0][0] for sz in sizes) + 2 * pad
    box_h = line_h * len(lines) + pad
    _dark_box(img, x, y, box_w, box_h)
    for i, s in enumerate(lines):
        baseline_y = y + pad + (i + 1) * line_h - sizes[i][1] - max(2, round(4 * font_scale))
        cv2.putText(img, s, (x + pad, baseline_y), _FONT, font_scale, (255, 255, 255), th, _AA)


def _dark_box(img: np.ndarray, x: int, y: int, w: int, h: int, alpha: float = 0.62) -> None:
    x0, y0 = max(0, x), max(0, y)
    x1, y1 = min(img.shape[1], x + w), min(img.shape[0], y + h)
    if x1 <= x0 or y1 <= y0:
        return
    roi = img[y0:y1, x0:x1]
    roi[:] = (roi.astype(np.float32) * (1.0 - alpha) + 18.0 * alpha).astype(np.uint8)


def _legend_entries(
    forces: list[tuple[str, RGB, RGB]], learned: bool, velocity: bool, goals: bool
) -> list[tuple[str, str, RGB, RGB]]:
    """``(kind, name, colour, halo)`` of every legend entry: what each mark on the map means."""
    entries = [("disc", "pedestrian", (120, 170, 230), OUTLINE_COLOUR)]
    entries.append(("ring", "in contact", COLLISION_COLOUR, COLLISION_COLOUR))
    if learned:
        entries.append(("learned", "learned / controlled", LEARNED_COLOUR, OUTLINE_COLOUR))
    if goals:
        entries.append(("cross", "goal", (90, 90, 90), OUTLINE_COLOUR))
    if velocity:
        entries.append(("line", "velocity", VELOCITY_COLOUR, OUTLINE_COLOUR))
    entries += [("arrow", f"{name} force", colour, halo) for name, colour, halo in forces]
    return entries


def _legend_strip(
    width: int,
    text: str | None,
    entries: list[tuple[str, str, RGB, RGB]],
    font_scale: float,
    thickness: int,
) -> np.ndarray:
    """The strip drawn below the map: the caption, then one symbol and name per entry, wrapped
    into rows. Its height depends only on the width, the caption and the entries, so every
    frame of a video has the same size."""
    th = max(1, round(font_scale * 2))
    pad = max(4, round(10 * font_scale))
    symbol = max(18, round(40 * font_scale))
    (_, text_h), base = cv2.getTextSize("Ag", _FONT, font_scale, th)
    line_h = text_h + base + pad
    items = []  # (x, row, entry)
    x, row = pad, 0
    if text:
        row = 1 + text.count("\n")
    for entry in entries:
        w = symbol + pad + cv2.getTextSize(entry[1], _FONT, font_scale, th)[0][0]
        if x > pad and x + w > width - pad:
            x, row = pad, row + 1
        items.append((x, row, entry))
        x += w + 2 * pad
    rows = row + 1
    strip = np.empty((rows * line_h + pad, width, 3), dtype=np.uint8)
    strip[:] = LEGEND_STRIP_COLOUR
    cv2.line(strip, (0, 0), (width - 1, 0), (90, 90, 90), 1, _AA)
    for k, line in enumerate((text or "").split("\n") if text else []):
        y = pad // 2 + k * line_h + text_h + pad // 2
        cv2.putText(strip, line, (pad, y), _FONT, font_scale, (20, 20, 20), th, _AA)
    r = max(3, round(symbol * 0.18))
    for x, row, (kind, name, colour, halo) in items:
        cy = pad // 2 + row * line_h + line_h // 2
        c = [(x + symbol // 2) * _ONE, cy * _ONE]
        if kind == "disc":
            cv2.circle(strip, c, r * _ONE, colour, -1, _AA, _SHIFT)
            cv2.circle(strip, c, r * _ONE, halo, 1, _AA, _SHIFT)
        elif kind == "ring":
            cv2.circle(strip, c, r * _ONE, colour, 2, _AA, _SHIFT)
        elif kind == "learned":
            _learned_marker(strip, c, float(r), thickness=max(2, r // 2))
        elif kind == "cross":
            _cross(strip, c, round(r * _ONE), colour, 1)
        else:
            p0 = [x * _ONE, cy * _ONE]
            p1 = [(x + symbol - pad // 2) * _ONE, cy * _ONE]  # room for the tip and halo
            if kind == "line":
                _velocity_line(strip, p0, p1, colour, halo, thickness)
            else:
                _arrow(strip, p0, p1, colour, halo, thickness, tip_px=max(5.0, symbol * 0.3))
        ty = cy + text_h // 2
        cv2.putText(strip, name, (x + symbol + pad, ty), _FONT, font_scale, (20, 20, 20), th, _AA)
    return strip


def _cross(img: np.ndarray, c: list[int], arm: int, colour: RGB, lw: int) -> None:
    """A thin x centred on ``c`` (fixed point), arms ``arm`` fixed-point units long."""
    gx, gy = c
    cv2.line(img, [gx - arm, gy - arm], [gx + arm, gy + arm], colour, lw, _AA, _SHIFT)
    cv2.line(img, [gx - arm, gy + arm], [gx + arm, gy - arm], colour, lw, _AA, _SHIFT)


def _velocity_line(
    img: np.ndarray, p0: list[int], p1: list[int], colour: RGB, halo: RGB, thickness: int
) -> None:
    """The velocity: a headless line ending in a dot (forces are arrows), with a halo."""
    if math.hypot(p1[0] - p0[0], p1[1] - p0[1]) < _ONE:
        return
    dot = max(2, thickness + 1) * _ONE
    cv2.line(img, p0, p1, halo, thickness + 2, _AA, _SHIFT)
    cv2.circle(img, p1, dot + _ONE, halo, -1, _AA, _SHIFT)
    cv2.line(img, p0, p1, colour, thickness, _AA, _SHIFT)
    cv2.circle(img, p1, dot, colour, -1, _AA, _SHIFT)


def _learned_marker(img: np.ndarray, c: list[int], r_out: float, thickness: int) -> None:
    """A bright ring around a disc of radius ``r_out`` output px plus a pointer above it."""
    ring_r = r_out + 1.5 * thickness
    cv2.circle(img, c, round(ring_r * _ONE), OUTLINE_COLOUR, thickness + 2, _AA, _SHIFT)
    cv2.circle(img, c, round(ring_r * _ONE), LEARNED_COLOUR, thickness, _AA, _SHIFT)
    # A downward triangle above the ring: findable even where discs overlap.
    size = 3.0 * thickness + 2.0
    apex_y = c[1] / _ONE - ring_r - thickness - 1.0
    cx = c[0] / _ONE
    tri = np.array(
        [[cx, apex_y], [cx - size, apex_y - 1.6 * size], [cx + size, apex_y - 1.6 * size]]
    )
    pts = np.rint(tri * _ONE).astype(np.int32)[None]
    cv2.fillPoly(img, pts, LEARNED_COLOUR, _AA, _SHIFT)
    cv2.polylines(img, pts, True, OUTLINE_COLOUR, 1, _AA, _SHIFT)


def _arrow_tips(
    pos: np.ndarray,
    vec: np.ndarray,
    radius: np.ndarray,
    absolute_s: float | None,
    reference: float,
    metres_per_pixel: float,
    arrow_radii: float,
    max_arrow_radii: float,
) -> np.ndarray:
    """``[N, 2]`` arrow tips, map px: ``pos + vec * absolute_s`` when given, else disc-scaled
    (a ``reference``-sized vector, in m/s or m/s^2, is ``arrow_radii`` radii long, capped at
    ``max_arrow_radii``)."""
    vec = np.nan_to_num(vec)
    if absolute_s is not None:
        return pos + vec * absolute_s
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    radii = np.minimum(norm * metres_per_pixel / reference * arrow_radii, max_arrow_radii)
    unit = np.divide(vec, norm, out=np.zeros_like(vec), where=norm > 0)
    return pos + unit * radii * radius[:, None]


def render_frame(
    scene: Scene,
    position: np.ndarray,
    *,
    velocity: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    alive: np.ndarray | None = None,
    radius_px: float | np.ndarray | None = None,
    forces: Mapping[str, np.ndarray] | None = None,
    colliding: np.ndarray | None = None,
    learned: np.ndarray | None = None,
    scale: float | None = None,
    max_size: int = 960,
    force_arrow_s2: float | None = None,
    velocity_arrow_s: float | None = None,
    arrow_radii: float = 3.0,
    max_arrow_radii: float = 6.0,
    goal_lines: bool = False,
    legend: str = "below",
    background: bool = True,
    text: str | None = None,
    trail: np.ndarray | None = None,
) -> np.ndarray:
    """Render the crowd on its scene as an RGB ``uint8`` image ``[h, w, 3]``.

    Layers, bottom to top: map, goal crosses (and goal lines), trails, velocity lines, force
    arrows, discs, contact outlines, learned-agent rings; then the legend strip below the map.

    Args:
        scene: the map (label colours, or its reference ``background`` image lightly tinted by
            the label colours when ``background`` is True).
        position: ``[N, 2]`` agent positions, px (x = column, y = row). Torch tensors accepted.
        velocity: ``[N, 2]`` px/s; a white headless line ending in a dot.
        goal: ``[N, 2]`` px; a small thin cross in the agent's colour.
        alive: ``[N]`` bool; dead agents (and their goals, arrows, trails) are not drawn.
        radius_px: disc radius, a scalar or ``[N]`` (default ``scene.agent_radius_px``).
        forces: name -> ``[N, 2]`` accelerations, px/s^2; "goal" yellow, "pedestrian" light
            blue, "environment" purple (other names get extra colours), as arrows.
        colliding: ``[N]`` bool; outlined red.
        learned: ``[N]`` bool; agents driven by a learned policy (CrowdNav's controlled agent),
            marked with a thick magenta ring around the disc and a pointer above it, both
            scaled to the output size.
        scale: output pixels per map pixel; default fits the larger side into ``max_size``
            (never enlarging).
        force_arrow_s2, velocity_arrow_s: absolute arrow scales, ``F * force_arrow_s2`` and
            ``v * velocity_arrow_s`` map px; None (default): lengths in disc radii, see
            ``arrow_radii``.
        arrow_radii: length, in disc radii, of a 1.3 m/s velocity and of a 1 m/s^2 force
            (`VELOCITY_REFERENCE_MPS`, `FORCE_REFERENCE_MPS2`); longer ones are capped at
            ``max_arrow_radii``.
        goal_lines: also draw a faint line from each agent to its goal (off by default: with
            a fresh crowd they cross the whole map).
        legend: "below" (default): a strip under the map with the caption ``text`` and what
            every mark means, on every frame (the image is taller than the map); "none": no
            strip, ``text`` drawn top-left on the map.
        text: the caption (``\\n`` separates lines; ASCII only).
        trail: ``[T, N, 2]`` past positions, px, drawn as thin faint polylines (NaN = no data).
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
    if legend not in ("below", "none"):
        raise ValueError(f"legend must be 'below' or 'none', got {legend!r}")
    for name, value in (("arrow_radii", arrow_radii), ("max_arrow_radii", max_arrow_radii)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of disc radii, got {value}")
    pos = _to_numpy(position, "position")
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"position must have shape [N, 2] (N agents, x/y px), got {pos.shape}")
    n = pos.shape[0]
    alive_m = _mask(alive, "alive", n, True) & np.isfinite(pos).all(axis=1)
    colliding_m = _mask(colliding, "colliding", n, False)
    learned_m = _mask(learned, "learned", n, False)
    vel = None if velocity is None else _points(velocity, "velocity", n)
    goal_xy = None if goal is None else _points(goal, "goal", n)
    force_items: list[tuple[str, np.ndarray]] = [
        (name, _points(f, f"forces[{name!r}]", n)) for name, f in (forces or {}).items()
    ]
    if radius_px is None:
        radius_px = scene.agent_radius_px
    radius = _to_numpy(radius_px, "radius_px")
    if radius.shape not in ((), (n,)):
        raise ValueError(f"radius_px must be a scalar or shape [N] = [{n}], got {radius.shape}")
    radius = np.broadcast_to(radius, (n,))
    if not (np.isfinite(radius).all() and (radius > 0).all()):
        raise ValueError("radius_px must be positive and finite")
    trail_xy = None
    if trail is not None:
        trail_xy = _to_numpy(trail, "trail")
        if trail_xy.ndim != 3 or trail_xy.shape[1:] != (n, 2):
            raise ValueError(f"trail must have shape [T, N, 2] = [T, {n}, 2], got {trail_xy.shape}")

    out_w, out_h, s = _output_size(scene, scale, max_size)
    sx, sy = out_w / scene.width, out_h / scene.height
    img = _base_image(scene, out_w, out_h, background)
    mpp = scene.metres_per_pixel

    idx = np.flatnonzero(alive_m)
    # Agents whose goal is unknown (NaN) get no cross or line rather than one to the origin.
    goal_idx = idx if goal_xy is None else idx[np.isfinite(goal_xy[idx]).all(axis=1)]
    colours = [tuple(c) for c in agent_colours(n).tolist()]
    r_out = radius * s
    typical_r = float(np.median(r_out[idx])) if idx.size else scene.agent_radius_px * s
    # Line widths grow with the disc size; arrows a little faster so the black one stays legible.
    lw = int(np.clip(round(typical_r / 7.0), 1, 3))
    arrow_lw = int(np.clip(round(typical_r / 4.5), 1, 3))
    tip_px = max(4.0, 0.5 * typical_r)
    centre = _fixed(pos, sx, sy)
    r_fixed = np.rint(r_out * _ONE).astype(np.int64).tolist()

    # Goal crosses first and thin, in the agent's colour without an outline: subtle markers
    # under everything else.
    if goal_xy is not None:
        goal_fixed = _fixed(goal_xy, sx, sy)
        arm = round(max(2.5, 0.4 * typical_r) * _ONE)
        for i in goal_idx:
            _cross(img, goal_fixed[i], arm, colours[i], 1)
    # Faint layers (goal lines fainter than trails), each blended once so they never hide the
    # agents and cost one full-image blend however many agents there are.
    if goal_lines and goal_xy is not None and goal_idx.size:
        overlay = img.copy()
        for i in goal_idx:
            cv2.line(overlay, centre[i], goal_fixed[i], colours[i], 1, _AA, _SHIFT)
        cv2.addWeighted(overlay, GOAL_LINE_ALPHA, img, 1.0 - GOAL_LINE_ALPHA, 0.0, dst=img)
    if trail_xy is not None and trail_xy.shape[0] >= 1 and idx.size:
        overlay = img.copy()
        trail_fixed = np.asarray(_fixed(trail_xy, sx, sy), dtype=np.int32)
        finite = np.isfinite(trail_xy).all(axis=-1)  # [T, N]
        for i in idx:
            # Join the trail to the current position; split it where data is missing (NaN).
            pts = np.concatenate([trail_fixed[:, i], np.asarray([centre[i]], np.int32)])
            ok = np.concatenate([finite[:, i], [True]])
            breaks = np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1
            runs = [
                p
                for p, k in zip(np.split(pts, breaks), np.split(ok, breaks), strict=True)
                if k[0] and len(p) >= 2
            ]
            if runs:
                cv2.polylines(overlay, runs, False, colours[i], lw, _AA, _SHIFT)
        cv2.addWeighted(overlay, TRAIL_ALPHA, img, 1.0 - TRAIL_ALPHA, 0.0, dst=img)

    def tips(vec: np.ndarray, absolute_s: float | None, reference: float) -> list[list[int]]:
        xy = _arrow_tips(pos, vec, radius, absolute_s, reference, mpp, arrow_radii, max_arrow_radii)
        return _fixed(xy, sx, sy)

    if vel is not None:
        vel_tips = tips(vel, velocity_arrow_s, VELOCITY_REFERENCE_MPS)
        for i in idx:
            _velocity_line(img, centre[i], vel_tips[i], VELOCITY_COLOUR, OUTLINE_COLOUR, lw)

    force_legend: list[tuple[str, RGB, RGB]] = []
    extra = iter(_EXTRA_FORCE_COLOURS * (1 + len(force_items)))
    # The three NSP forces are always in the legend (frame 0 has no forces yet), extras as drawn.
    drawn = {name: f for name, f in force_items}
    for name in [*FORCE_COLOURS, *(k for k in drawn if k not in FORCE_COLOURS)]:
        colour = FORCE_COLOURS.get(name) or next(extra)
        # Dark arrows get a white halo, light ones a dark halo: readable on any map colour.
        halo = (255, 255, 255) if sum(colour) < 450 else OUTLINE_COLOUR
        force_legend.append((name, colour, halo))
        if name in drawn:
            force_tips = tips(drawn[name], force_arrow_s2, FORCE_REFERENCE_MPS2)
            for i in idx:
                _arrow(img, centre[i], force_tips[i], colour, halo, arrow_lw, tip_px)

    # Discs at their true radius, above the arrows: the outline (red when colliding) is centred
    # on it, so the drawn body matches the one used for contacts.
    disc_lw = np.clip(np.rint(r_out / 8.0), 1, 3).astype(np.int64).tolist()
    for i in idx:
        c, r, t = centre[i], r_fixed[i], disc_lw[i]
        cv2.circle(img, c, r, colours[i], -1, _AA, _SHIFT)
        if colliding_m[i]:
            cv2.circle(img, c, r, COLLISION_COLOUR, max(2, t + 1), _AA, _SHIFT)
        else:
            cv2.circle(img, c, r, OUTLINE_COLOUR, t, _AA, _SHIFT)
    # Learned agents last, scaled to the output (not the disc) so they stay findable when the
    # discs are a few pixels wide.
    ring = max(2, round(max(out_w, out_h) / 320))
    for i in np.flatnonzero(learned_m & alive_m):
        _learned_marker(img, centre[i], float(r_out[i]), ring)

    font_scale = float(np.clip(max(out_w, out_h) / 1500.0, 0.35, 0.7))
    if legend == "none":
        if text:
            pad = max(3, round(8 * font_scale))
            _text_box(img, text.split("\n"), pad, pad, font_scale)
        return img
    entries = _legend_entries(
        force_legend, bool(learned_m.any()), velocity is not None, goal is not None
    )
    strip = _legend_strip(out_w, text, entries, font_scale, max(2, arrow_lw))
    return np.ascontiguousarray(np.concatenate([img, strip], axis=0))
