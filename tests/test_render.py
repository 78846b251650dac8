"""Rendering: frames (`render_frame`), video/image files, and the headless-safe human viewer."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import cv2
import imageio.v3 as iio
import numpy as np
import pytest
import torch

import nsp_env.render.video as video
from nsp_env.render import (
    FORCE_COLOURS,
    LEARNED_COLOUR,
    HumanViewer,
    agent_colours,
    render_frame,
    save_image,
    write_video,
)
from nsp_env.render.draw import OUTLINE_COLOUR, VELOCITY_COLOUR
from nsp_env.scenes.scene import LabelSpec, Scene, Terrain

FREE_RGB = (212, 204, 188)
WALL_RGB = (150, 84, 64)


@pytest.fixture(scope="module")
def scene() -> Scene:
    """300 x 200 px floor with a wall border and a block on the right."""
    labels = np.ones((200, 300), dtype=np.uint8)
    labels[:5, :] = labels[-5:, :] = labels[:, :5] = labels[:, -5:] = 3
    labels[20:60, 240:280] = 3
    specs = {
        1: LabelSpec(1, "floor", Terrain.FREE, FREE_RGB),
        3: LabelSpec(3, "wall", Terrain.OBSTACLE, WALL_RGB),
    }
    free = labels == 1
    return Scene("test", labels, specs, 0.04, free, free, agent_radius_px=15.0)


def _close(pixel: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> bool:
    return bool(np.abs(pixel.astype(int) - np.asarray(rgb)).max() <= tol)


def _count(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> int:
    return int((np.abs(img.astype(int) - np.asarray(rgb)).max(axis=-1) <= tol).sum())


def _pixel(img: np.ndarray, x: float, y: float, s: float) -> np.ndarray:
    """Output pixel holding map point (x, y) at scale s."""
    return img[int(np.floor(y * s)), int(np.floor(x * s))]


# -- render_frame ------------------------------------------------------------------------------
def test_frame_type_and_size(scene: Scene) -> None:
    pos = np.array([[150.0, 100.0]])
    img = render_frame(scene, pos, legend="none")
    assert img.dtype == np.uint8 and img.shape == (200, 300, 3)
    assert render_frame(scene, pos, scale=2.0, legend="none").shape == (400, 600, 3)
    assert render_frame(scene, pos, max_size=150, legend="none").shape == (100, 150, 3)
    # The default legend strip goes below the map: same width, the map rows unchanged.
    with_legend = render_frame(scene, pos)
    assert with_legend.shape[1] == 300 and with_legend.shape[0] > 200
    np.testing.assert_array_equal(with_legend[:200], img)
    # Empty crowd: just the map, in its label colours.
    empty = render_frame(scene, np.zeros((0, 2)))
    assert _close(empty[100, 100], FREE_RGB, 0) and _close(empty[1, 1], WALL_RGB, 0)


@pytest.mark.parametrize("s", [1.0, 1.5, 2.0, 3.0])
def test_disc_at_true_radius_scales(scene: Scene, s: float) -> None:
    # (Below ~12 output px of radius, the anti-aliased outline reaches 0.8 r.)
    x, y, r = 150.0, 100.0, 15.0
    img = render_frame(scene, np.array([[x, y]]), scale=s)
    colour = tuple(agent_colours(1)[0].tolist())
    assert _close(_pixel(img, x, y, s), colour)
    # Left of the centre: 0.8 r is inside the disc, 1.3 r is floor again.
    assert _close(_pixel(img, x - 0.8 * r, y, s), colour)
    assert _close(_pixel(img, x - 1.3 * r, y, s), FREE_RGB)
    assert _close(_pixel(img, x, y + 0.8 * r, s), colour)
    assert _close(_pixel(img, x, y - 1.3 * r, s), FREE_RGB)


def test_per_agent_radius_and_torch_input(scene: Scene) -> None:
    pos = torch.tensor([[80.0, 100.0], [200.0, 100.0]])
    img = render_frame(scene, pos, radius_px=torch.tensor([10.0, 25.0]), scale=2.0)
    colours = agent_colours(2)
    assert _close(_pixel(img, 80 - 0.8 * 10, 100, 2), tuple(colours[0]))
    assert _close(_pixel(img, 80 - 1.3 * 10, 100, 2), FREE_RGB)
    assert _close(_pixel(img, 200 - 0.8 * 25, 100, 2), tuple(colours[1]))
    assert _close(_pixel(img, 200 - 1.3 * 25, 100, 2), FREE_RGB)


def test_force_arrows_in_their_colours(scene: Scene) -> None:
    pos = np.array([[100.0, 100.0]])
    forces = {
        "goal": np.array([[200.0, 0.0]]),  # 128 px to the right
        "pedestrian": np.array([[0.0, -100.0]]),  # 64 px up
        "environment": np.array([[-80.0, 80.0]]),  # down-left
    }
    plain = render_frame(scene, pos)
    img = render_frame(scene, pos, forces=forces)
    assert _count(img, FORCE_COLOURS["goal"]) > 150 > _count(plain, FORCE_COLOURS["goal"])
    assert _close(_pixel(img, 180, 100, 1), FORCE_COLOURS["goal"], 20)
    assert _close(_pixel(img, 100, 60, 1), FORCE_COLOURS["pedestrian"], 20)
    assert _close(_pixel(img, 66, 134, 1), FORCE_COLOURS["environment"], 40)
    # Small forces give short arrows: no yellow far from the agent (the legend aside).
    small = render_frame(scene, pos, forces={"goal": np.array([[10.0, 0.0]])})
    assert not _close(_pixel(small, 180, 100, 1), FORCE_COLOURS["goal"], 40)


def test_dead_agents_not_drawn(scene: Scene) -> None:
    pos = np.array([[100.0, 100.0], [200.0, 120.0]])
    kw = dict(velocity=np.full((2, 2), 20.0), goal=np.array([[60.0, 60.0], [250.0, 150.0]]))
    img = render_frame(scene, pos, alive=np.array([False, True]), **kw)
    assert _close(_pixel(img, 100, 100, 1), FREE_RGB, 0)
    # The living agent keeps its index's colour whoever else is dead.
    assert _close(_pixel(img, 200 - 10, 120, 1), tuple(agent_colours(2)[1]))
    none = render_frame(scene, pos, alive=np.zeros(2, bool), legend="none", **kw)
    np.testing.assert_array_equal(none, render_frame(scene, np.zeros((0, 2)), legend="none"))
    # Unknown goals and NaN arrows are skipped, not drawn to the origin.
    bad = render_frame(
        scene,
        pos[:1],
        goal=np.full((1, 2), np.nan),
        velocity=np.full((1, 2), np.nan),
        forces={"goal": np.full((1, 2), np.nan)},
        legend="none",
    )
    alone = render_frame(
        scene,
        pos[:1],
        velocity=np.zeros((1, 2)),
        forces={"goal": np.zeros((1, 2))},
        legend="none",
    )
    np.testing.assert_array_equal(bad, alone)
    # A non-finite position counts as dead rather than crashing the renderer.
    nan = render_frame(
        scene, np.array([[np.nan, np.nan]]), velocity=np.zeros((1, 2)), legend="none"
    )
    np.testing.assert_array_equal(nan, render_frame(scene, np.zeros((0, 2)), legend="none"))


def test_colliding_learned_goal_trail_text(scene: Scene) -> None:
    pos = np.array([[80.0, 100.0], [200.0, 100.0]])
    img = render_frame(
        scene,
        pos,
        colliding=np.array([True, False]),
        learned=np.array([False, True]),
        goal=np.array([[80.0, 170.0], [200.0, 30.0]]),
        trail=np.stack([pos - [40.0 - t, 0.0] for t in range(0, 40, 5)]),
        velocity=np.zeros((2, 2)),
        text="step 3",
    )
    assert _close(_pixel(img, 80 - 15, 100, 1), (235, 30, 30), 40)  # red outline
    # Learned: a magenta ring outside the disc (r + 1.5 ring widths) and a pointer above it.
    assert _close(_pixel(img, 200 - 18, 100, 1), LEARNED_COLOUR, 40)
    assert _count(img[60:82, 190:211], LEARNED_COLOUR, 40) > 15  # the pointer
    assert _close(_pixel(img, 200, 100, 1), tuple(agent_colours(2)[1]))  # the disc stays
    assert _close(_pixel(img, 80, 170, 1), tuple(agent_colours(2)[0]), 30)  # goal cross
    # No agent-to-goal lines by default: the floor between agent 0 and its goal is clear.
    assert _close(_pixel(img, 80, 140, 1), FREE_RGB, 0)
    lines = render_frame(scene, pos, goal=np.array([[80.0, 170.0], [200.0, 30.0]]), goal_lines=True)
    assert not _close(_pixel(lines, 80, 140, 1), FREE_RGB, 0)
    strip = img[200:]  # the caption goes in the legend strip, in dark letters
    assert _count(strip[:25, :60], (20, 20, 20), 60) > 10
    boxed = render_frame(scene, pos, text="step 3", legend="none")
    box = boxed[:30, :60]  # without the strip: a dark box top-left, with white letters
    assert boxed[6, 6].max() < 110 and _count(box, (255, 255, 255), 40) > 10


def test_legend_strip_below_the_map_on_every_frame(scene: Scene) -> None:
    """Frame 0 (no forces yet) and a later frame both carry the legend, outside the map: the
    map rows are exactly the legend-free frame, the strip holds every force colour."""
    pos = np.array([[100.0, 100.0], [200.0, 120.0]])
    kw = dict(velocity=np.full((2, 2), 20.0), goal=np.array([[60.0, 60.0], [250.0, 150.0]]))
    forces = {k: np.full((2, 2), 30.0) for k in FORCE_COLOURS}
    for frame_forces in (None, forces):
        img = render_frame(scene, pos, forces=frame_forces, text="t = 0.0 s", **kw)
        bare = render_frame(scene, pos, forces=frame_forces, legend="none", **kw)
        assert img.shape[0] > bare.shape[0] == 200 and img.shape[1] == bare.shape[1]
        np.testing.assert_array_equal(img[:200], bare)  # nothing drawn over the map
        strip = img[200:]
        for colour in (*FORCE_COLOURS.values(), VELOCITY_COLOUR):
            assert _count(strip, colour, 20) > 5, colour
    # Frame 0 and later frames have the same size, as a video needs.
    assert render_frame(scene, pos, text="a", **kw).shape == img.shape


def test_discs_drawn_above_arrows_in_a_crowd(scene: Scene) -> None:
    """Arrows through a neighbour never hide it: every disc keeps its own colour over most of
    its area, at 5 px of radius as in the plaza video."""
    pos = np.stack([np.linspace(40.0, 260.0, 12), np.full(12, 100.0)], axis=1)
    big = np.tile([[400.0, 0.0]], (12, 1))  # every arrow points through the next agents
    forces = {k: big for k in FORCE_COLOURS}
    r = 5.0
    img = render_frame(scene, pos, velocity=big, forces=forces, radius_px=r, legend="none")
    colours = agent_colours(12)
    yy, xx = np.mgrid[:200, :300]
    for i, (x, y) in enumerate(pos):
        inside = (xx + 0.5 - x) ** 2 + (yy + 0.5 - y) ** 2 < (0.6 * r) ** 2
        own = (np.abs(img[inside].astype(int) - colours[i]).max(axis=-1) <= 12).mean()
        assert own > 0.9, (i, own)


def test_arrow_lengths_in_disc_radii(scene: Scene) -> None:
    """A 1.3 m/s velocity is 3 radii long (its end dot there), a huge one capped at 6."""
    x, y, r = 100.0, 100.0, 10.0
    walk = 1.3 / scene.metres_per_pixel  # px/s
    img = render_frame(
        scene, np.array([[x, y]]), velocity=np.array([[walk, 0.0]]), radius_px=r, legend="none"
    )
    assert _close(_pixel(img, x + 3 * r, y, 1), VELOCITY_COLOUR, 30)
    assert _close(_pixel(img, x + 3 * r + 6, y, 1), FREE_RGB, 0)
    fast = render_frame(
        scene, np.array([[x, y]]), velocity=np.array([[50 * walk, 0.0]]), radius_px=r
    )
    assert _close(_pixel(fast, x + 6 * r, y, 1), VELOCITY_COLOUR, 30)
    assert _close(_pixel(fast, x + 6 * r + 6, y, 1), FREE_RGB, 0)
    # The absolute scale stays available: v * 1 s.
    absolute = render_frame(
        scene, np.array([[x, y]]), velocity=np.array([[walk, 0.0]]), velocity_arrow_s=1.0
    )
    assert _close(_pixel(absolute, x + walk, y, 1), VELOCITY_COLOUR, 30)
    with pytest.raises(ValueError, match="arrow_radii"):
        render_frame(scene, np.array([[x, y]]), arrow_radii=0.0)
    with pytest.raises(ValueError, match="legend"):
        render_frame(scene, np.array([[x, y]]), legend="corner")


def test_environment_force_unlike_velocity() -> None:
    env, vel = np.asarray(FORCE_COLOURS["environment"]), np.asarray(VELOCITY_COLOUR)
    assert np.abs(env - vel).max() > 100 and np.abs(env - np.asarray(OUTLINE_COLOUR)).max() > 100


def test_background_image_is_used(scene: Scene) -> None:
    bg = np.zeros((200, 300, 3), np.uint8)
    bg[..., 2] = 255
    with_bg = dataclasses.replace(scene, background=bg)
    img = render_frame(with_bg, np.zeros((0, 2)))
    assert img[100, 100, 2] > 200 and img[100, 100, 0] < 100  # mostly the photo
    assert not _close(img[100, 100], FREE_RGB, 30)
    no_bg = render_frame(with_bg, np.zeros((0, 2)), background=False)
    np.testing.assert_array_equal(no_bg, render_frame(scene, np.zeros((0, 2))))


def test_bad_shapes_raise(scene: Scene) -> None:
    pos = np.zeros((3, 2))
    with pytest.raises(ValueError, match="position"):
        render_frame(scene, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="velocity"):
        render_frame(scene, pos, velocity=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="alive"):
        render_frame(scene, pos, alive=np.ones(4, bool))
    with pytest.raises(ValueError, match="forces\\['goal'\\]"):
        render_frame(scene, pos, forces={"goal": np.zeros((3,))})
    with pytest.raises(ValueError, match="trail"):
        render_frame(scene, pos, trail=np.zeros((5, 2, 2)))
    with pytest.raises(ValueError, match="radius_px"):
        render_frame(scene, pos, radius_px=np.ones(2))
    with pytest.raises(ValueError, match="scale"):
        render_frame(scene, pos, scale=0.0)


# -- video / image files -----------------------------------------------------------------------
def _frames(n: int = 6, w: int = 64, h: int = 48) -> list[np.ndarray]:
    return [np.full((h, w, 3), (40 * i, 100, 200 - 30 * i), np.uint8) for i in range(n)]


def _read_cv2(path: Path) -> tuple[int, tuple[int, ...]]:
    cap = cv2.VideoCapture(str(path))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, frame = cap.read()
        assert ok, f"cannot read {path}"
        return n, frame.shape
    finally:
        cap.release()


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_write_video_readable(tmp_path: Path, suffix: str) -> None:
    path = write_video(iter(_frames()), tmp_path / f"out{suffix}", fps=10)
    assert path == tmp_path / f"out{suffix}"
    assert _read_cv2(path) == (6, (48, 64, 3))
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"out{suffix}"]  # no temp left


def test_write_video_odd_size_padded(tmp_path: Path) -> None:
    path = write_video(_frames(3, 65, 47), tmp_path / "odd.mp4")
    assert _read_cv2(path) == (3, (48, 66, 3))


def test_mp4_falls_back_to_imageio_ffmpeg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(video, "_write_cv2", lambda *args, **kwargs: False)
    path = write_video(iter(_frames(4)), tmp_path / "fallback.mp4")
    assert _read_cv2(path) == (4, (48, 64, 3))


def test_write_gif(tmp_path: Path) -> None:
    frames = _frames(5)
    path = write_video(frames, tmp_path / "out.gif", fps=5)
    back = iio.imread(path, index=None)
    assert back.shape[0] == 5 and back.shape[1:3] == (48, 64)
    assert np.abs(back[2][..., :3].astype(int) - frames[2]).max() < 20


def test_mismatched_frames_raise_and_leave_nothing(tmp_path: Path) -> None:
    final = tmp_path / "bad.mp4"
    final.write_bytes(b"earlier good video")
    frames = [*_frames(3), np.zeros((50, 64, 3), np.uint8)]
    with pytest.raises(ValueError, match="frame 3 has size 64x50.*same size"):
        write_video(frames, final)
    assert final.read_bytes() == b"earlier good video"  # untouched: the write was atomic
    assert [p.name for p in tmp_path.iterdir()] == ["bad.mp4"]


def test_write_video_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="empty"):
        write_video([], tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="unsupported video format"):
        write_video(_frames(), tmp_path / "x.webm")
    with pytest.raises(ValueError, match="uint8"):
        write_video([np.zeros((8, 8, 3), np.float32)], tmp_path / "x.avi")
    with pytest.raises(ValueError, match="fps"):
        write_video(_frames(), tmp_path / "x.mp4", fps=0)


def test_save_image_roundtrip(tmp_path: Path, scene: Scene) -> None:
    img = render_frame(scene, np.array([[150.0, 100.0]]), forces={"goal": np.array([[50.0, 0]])})
    path = save_image(img, tmp_path / "frame.png")
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, img)


# -- human viewer ------------------------------------------------------------------------------
def test_human_viewer_headless_warns_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    viewer = HumanViewer()
    frame = np.zeros((20, 30, 3), np.uint8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        viewer.show(frame)
        viewer.show(frame)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "no display" in message and "rgb_array" in message and "write_video" in message
    assert not viewer.available
    viewer.close()


def test_human_viewer_non_interactive_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(matplotlib, "get_backend", lambda *a, **k: "agg")
    viewer = HumanViewer()
    with pytest.warns(RuntimeWarning, match="non-interactive"):
        viewer.show(np.zeros((20, 30, 3), np.uint8))
    viewer.close()
