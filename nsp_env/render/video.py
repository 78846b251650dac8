"""Write rendered frames to video (.mp4, .avi, .gif) or a still image, atomically.

Every writer goes to a temporary file in the destination folder and is moved into place with
`os.replace` only once complete, so an interrupted or failed run never leaves a truncated file
under the final name (and never clobbers an earlier good one).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from nsp_env.errors import NSPEnvError

#: Default playback rate. The simulation steps 0.4 s (2.5 Hz, as the NSP data), which plays
#: choppily in real time; 10 fps shows the motion smoothly at 4x speed.
DEFAULT_FPS = 10.0
VIDEO_SUFFIXES = (".mp4", ".avi", ".gif")


class VideoWriterError(NSPEnvError, RuntimeError):
    """No available backend could write the video (also a ``RuntimeError``)."""


def _check_frame(frame: np.ndarray, index: int, size: tuple[int, int] | None) -> np.ndarray:
    """The frame as contiguous uint8 ``[H, W, 3]``; a ValueError naming the frame otherwise."""
    if hasattr(frame, "detach"):
        frame = frame.detach().cpu().numpy()
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"frame {index}: expected an RGB image [H, W, 3], got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(f"frame {index}: expected dtype uint8, got {arr.dtype}")
    if size is not None and arr.shape[:2] != size:
        raise ValueError(
            f"frame {index} has size {arr.shape[1]}x{arr.shape[0]} (WxH) but frame 0 is "
            f"{size[1]}x{size[0]}; all frames of a video must have the same size"
        )
    return np.ascontiguousarray(arr)


def _checked(frames: Iterable[np.ndarray]) -> tuple[np.ndarray, Iterator[np.ndarray]]:
    """First frame and an iterator over all frames (first included), each checked."""
    it = iter(frames)
    try:
        first = _check_frame(next(it), 0, None)
    except StopIteration:
        raise ValueError("no frames to write: the frame sequence is empty") from None
    size = first.shape[:2]
    rest = (_check_frame(f, i, size) for i, f in enumerate(it, start=1))
    return first, itertools.chain([first], rest)


@contextlib.contextmanager
def _atomic_path(path: Path) -> Iterator[Path]:
    """A temp path next to ``path`` (same suffix, so writers pick the format); moved on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # A unique name the writer creates itself (unlike mkstemp's 0600 file, the result gets the
    # usual umask permissions); same suffix so the writers choose the right format.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial{path.suffix}")
    try:
        yield tmp
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise VideoWriterError(f"writing {path} produced an empty file")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_cv2(
    frames: Iterator[np.ndarray], first: np.ndarray, tmp: Path, fourcc: str, fps: float
) -> bool:
    """Stream frames through cv2.VideoWriter; False if the writer cannot be opened."""
    h, w = first.shape[:2]
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    if not writer.isOpened():
        writer.release()
        return False
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return True


def _write_imageio_ffmpeg(
    frames: Iterator[np.ndarray], first: np.ndarray, tmp: Path, fps: float
) -> None:
    """H.264 mp4 through imageio-ffmpeg's bundled ffmpeg (fallback when cv2 has no mp4 writer)."""
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise VideoWriterError(
            "cannot write mp4: OpenCV's mp4 writer failed to open and imageio-ffmpeg is not "
            "installed (pip install imageio-ffmpeg), or write .avi/.gif instead"
        ) from exc
    h, w = first.shape[:2]
    gen = imageio_ffmpeg.write_frames(
        str(tmp),
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        macro_block_size=1,
        quality=7,
    )
    gen.send(None)
    try:
        for frame in frames:
            gen.send(frame)
    finally:
        gen.close()


def _pad_even(frame: np.ndarray) -> np.ndarray:
    """Pad an odd width/height by one repeated edge pixel.

    The mp4/avi codecs work on 2x2 chroma blocks: given an odd size, OpenCV silently crops and
    ffmpeg refuses, so pad instead (no pixel of the frame is lost or resampled).
    """
    pad_h, pad_w = frame.shape[0] % 2, frame.shape[1] % 2
    if not (pad_h or pad_w):
        return frame
    return np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")


def _write_gif(frames: Iterator[np.ndarray], tmp: Path, fps: float) -> None:
    import imageio.v3 as iio

    duration_ms = 1000.0 / fps
    with iio.imopen(tmp, "w", plugin="pillow", extension=".gif") as gif:
        for frame in frames:
            gif.write(frame, is_batch=False, duration=duration_ms, loop=0)


def write_video(
    frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float = DEFAULT_FPS
) -> Path:
    """Write RGB uint8 frames ``[H, W, 3]`` (all the same size) to ``path``; returns the path.

    The format follows the suffix: ``.mp4`` (OpenCV 'mp4v', falling back to H.264 through
    imageio-ffmpeg), ``.avi`` (MJPG) or ``.gif``. mp4/avi frames of odd width or height are
    padded by one edge pixel (those codecs need even sizes). Frames are consumed lazily, so a
    generator of frames is never held in memory (except for .gif, which Pillow assembles on
    close). The file appears under ``path`` only once complete.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(
            f"unsupported video format {path.suffix!r} for {path}; use one of {VIDEO_SUFFIXES}"
        )
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    first, all_frames = _checked(frames)
    if suffix != ".gif":
        first, all_frames = _pad_even(first), map(_pad_even, all_frames)
    with _atomic_path(path) as tmp:
        if suffix == ".gif":
            _write_gif(all_frames, tmp, fps)
        elif suffix == ".avi":
            if not _write_cv2(all_frames, first, tmp, "MJPG", fps):
                raise VideoWriterError(f"OpenCV could not open an MJPG .avi writer for {path}")
        elif not _write_cv2(all_frames, first, tmp, "mp4v", fps):
            # Nothing but the first frame was consumed, and all_frames still yields it.
            _write_imageio_ffmpeg(all_frames, first, tmp, fps)
    return path


def save_image(frame: np.ndarray, path: str | os.PathLike) -> Path:
    """Save one RGB uint8 frame ``[H, W, 3]`` as an image (PNG, or any suffix OpenCV writes)."""
    path = Path(path)
    arr = _check_frame(frame, 0, None)
    if not path.suffix:
        raise ValueError(f"image path {path} has no suffix; use e.g. .png")
    with _atomic_path(path) as tmp:
        ok = cv2.imwrite(str(tmp), cv2.cvtColor(arr, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError(f"OpenCV could not write an image with suffix {path.suffix!r}")
    return path
