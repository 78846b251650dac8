"""Draw one frame of a crowd on its scene: a pure function of the state, returning RGB pixels.

Everything is drawn at the *output* resolution (coordinates are scaled, then drawn anti-aliased
with sub-pixel precision), so discs and arrows stay crisp however much the map is shrunk. Colours
follow the NSP-SFM paper's figures: goal force yellow, pedestrian (collision) force light blue,
environment force black.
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
    "environment": (0, 0, 0),
}
#: Colours for force names not in `FORCE_COLOURS` (e.g. a "total" force), in order of appearance.
_EXTRA_FORCE_COLOURS: tuple[RGB, ...] = ((236, 64, 200), (255, 140, 0), (120, 255, 120))
VELOCITY_COLOUR: RGB = (255, 255, 255)
COLLISION_COLOUR: RGB = (235, 30, 30)
OUTLINE_COLOUR: RGB = (25, 25, 25)
LEARNED_COLOUR: RGB = (255, 255, 255)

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


def _legend(
    img: np.ndarray, entries: list[tuple[str, RGB, RGB]], font_scale: float, thickness: int
) -> None:
    """Force-colour legend in the top-right corner: a short arrow and a name per entry."""
    th = max(1, round(font_scale * 2))
    pad = max(3, round(8 * font_scale))
    arrow_len = max(16, round(36 * font_scale))
    sizes = [cv2.getTextSize(name, _FONT, font_scale, th) for name, _, _ in entries]
    line_h = max(sz[0][1] + sz[1] for sz in sizes) + max(3, round(8 * font_scale))
    box_w = pad * 4 + arrow_len + max(sz[0][0] for sz in sizes)
    box_h = line_h * len(entries) + pad
    x = img.shape[1] - box_w - pad
    y = pad
    # A light box: the black environment arrow must stay readable in it.
    x0, y0 = max(0, x), y
    roi = img[y0 : min(img.shape[0], y + box_h), x0 : min(img.shape[1], x + box_w)]
    roi[:] = (roi.astype(np.float32) * 0.25 + 236.0 * 0.75).astype(np.uint8)
    cv2.rectangle(img, (x0, y0), (x + box_w - 1, y + box_h - 1), (90, 90, 90), 1, _AA)
    for i, ((name, colour, halo), sz) in enumerate(zip(entries, sizes, strict=True)):
        cy = y + pad // 2 + i * line_h + line_h // 2
        p0 = [(x + pad) * _ONE, cy * _ONE]
        p1 = [(x + pad + arrow_len) * _ONE, cy * _ONE]
        _arrow(img, p0, p1, colour, halo, thickness, tip_px=max(5.0, arrow_len * 0.3))
        ty = cy + sz[0][1] // 2
        cv2.putText(
            img, name, (x + 3 * pad + arrow_len, ty), _FONT, font_scale, (20, 20, 20), th, _AA
        )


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
    force_arrow_s2: float = 0.4**2 * 4,
    velocity_arrow_s: float = 1.0,
    background: bool = True,
    text: str | None = None,
    trail: np.ndarray | None = None,
) -> np.ndarray:
    """Render the crowd on its scene as an RGB ``uint8`` image ``[h, w, 3]``.

    Args:
        scene: the map (label colours, or its reference ``background`` image lightly tinted by
            the label colours when ``background`` is True).
        position: ``[N, 2]`` agent positions, px (x = column, y = row). Torch tensors accepted.
        velocity: ``[N, 2]`` px/s; drawn as white arrows ``v * velocity_arrow_s`` px long.
        goal: ``[N, 2]`` px; a cross in the agent's colour and a faint line to it.
        alive: ``[N]`` bool; dead agents (and their goals, arrows, trails) are not drawn.
        radius_px: disc radius, a scalar or ``[N]`` (default ``scene.agent_radius_px``).
        forces: name -> ``[N, 2]`` accelerations, px/s^2; "goal" yellow, "pedestrian" light
            blue, "environment" black (other names get extra colours), ``F * force_arrow_s2`` px.
        colliding: ``[N]`` bool; outlined red.
        learned: ``[N]`` bool; agents driven by a learned policy, marked with a thick white
            ring inside the disc.
        scale: output pixels per map pixel; default fits the larger side into ``max_size``
            (never enlarging).
        text: drawn top-left in a dark box (``\\n`` separates lines; ASCII only).
        trail: ``[T, N, 2]`` past positions, px, drawn as thin faint polylines (NaN = no data).
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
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

    # Faint layers (goal lines fainter than trails), each blended once so they never hide the
    # agents and cost one full-image blend however many agents there are.
    if goal_xy is not None and goal_idx.size:
        overlay = img.copy()
        goal_fixed = _fixed(goal_xy, sx, sy)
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

    if goal_xy is not None:
        goal_fixed = _fixed(goal_xy, sx, sy)
        arm = round(max(3.0, 0.45 * typical_r) * _ONE)
        for i in goal_idx:
            gx, gy = goal_fixed[i]
            for a, b in (
                ([gx - arm, gy - arm], [gx + arm, gy + arm]),
                ([gx - arm, gy + arm], [gx + arm, gy - arm]),
            ):
                cv2.line(img, a, b, OUTLINE_COLOUR, lw + 2, _AA, _SHIFT)
                cv2.line(img, a, b, colours[i], lw, _AA, _SHIFT)

    # Discs at their true radius: the outline (red when colliding) is centred on it, and the
    # learned ring lies inside, so the drawn body matches the one used for contacts.
    disc_lw = np.clip(np.rint(r_out / 8.0), 1, 3).astype(np.int64).tolist()
    for i in idx:
        c, r, t = centre[i], r_fixed[i], disc_lw[i]
        cv2.circle(img, c, r, colours[i], -1, _AA, _SHIFT)
        if learned_m[i]:
            # A thick white ring just inside the outline; the fill stays visible at the centre.
            ring = max(2, round(r_out[i] * 0.3))
            ring_r = r - (t * _ONE) // 2 - (ring * _ONE) // 2
            if ring_r > _ONE:
                cv2.circle(img, c, ring_r, LEARNED_COLOUR, ring, _AA, _SHIFT)
        if colliding_m[i]:
            cv2.circle(img, c, r, COLLISION_COLOUR, max(2, t + 1), _AA, _SHIFT)
        else:
            cv2.circle(img, c, r, OUTLINE_COLOUR, t, _AA, _SHIFT)

    if vel is not None:
        tips = _fixed(pos + np.nan_to_num(vel) * velocity_arrow_s, sx, sy)
        for i in idx:
            _arrow(img, centre[i], tips[i], VELOCITY_COLOUR, OUTLINE_COLOUR, arrow_lw, tip_px)

    legend: list[tuple[str, RGB, RGB]] = []
    extra = iter(_EXTRA_FORCE_COLOURS * (1 + len(force_items)))
    for name, f in force_items:
        colour = FORCE_COLOURS.get(name) or next(extra)
        # Black arrows get a white halo, light ones a dark halo: readable on any map colour.
        halo = (255, 255, 255) if sum(colour) < 200 else OUTLINE_COLOUR
        legend.append((name, colour, halo))
        tips = _fixed(pos + np.nan_to_num(f) * force_arrow_s2, sx, sy)
        for i in idx:
            _arrow(img, centre[i], tips[i], colour, halo, arrow_lw, tip_px)

    font_scale = float(np.clip(max(out_w, out_h) / 1500.0, 0.35, 0.7))
    pad = max(3, round(8 * font_scale))
    if text:
        _text_box(img, text.split("\n"), pad, pad, font_scale)
    if legend:
        if vel is not None:
            legend.append(("velocity", VELOCITY_COLOUR, OUTLINE_COLOUR))
        _legend(img, legend, font_scale, arrow_lw)
    return img
