"""A live matplotlib window for ``render_mode="human"`` that degrades gracefully when headless."""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np

# Backends that can only write files; used when matplotlib is too old for its backend registry.
_NON_INTERACTIVE = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


def _display_problem() -> str | None:
    """Why no window can be shown here, or None when one can."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display is available (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    import matplotlib

    backend = matplotlib.get_backend().lower()
    try:
        from matplotlib.backends import BackendFilter, backend_registry

        non_interactive = set(backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE))
    except ImportError:  # matplotlib < 3.9
        non_interactive = _NON_INTERACTIVE
    if backend in non_interactive:
        return f"matplotlib's backend {backend!r} is non-interactive, so no window can be shown"
    return None


class HumanViewer:
    """Shows frames in a matplotlib window; on a headless machine, warns once and does nothing.

    Args:
        title: the window title.
        fps: if given, `show` waits so that frames are shown at most this often (real-time
            playback); None shows each frame as soon as it arrives.
    """

    def __init__(self, title: str = "nsp-env", fps: float | None = None) -> None:
        if fps is not None and not fps > 0:
            raise ValueError(f"fps must be positive or None, got {fps!r}")
        self.title = title
        self.fps = fps
        self._problem = _display_problem()
        self._warned = False
        self._fig = None
        self._image = None
        self._last_show = 0.0
        self._user_closed = False

    @property
    def available(self) -> bool:
        """Whether frames can be shown on this machine."""
        return self._problem is None

    def show(self, frame: np.ndarray) -> None:
        """Display an RGB uint8 ``[H, W, 3]`` frame (replacing the previous one)."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"frame must be an RGB image [H, W, 3], got shape {frame.shape}")
        if self._problem is not None:
            if not self._warned:
                self._warned = True
                warnings.warn(
                    f'render_mode="human": {self._problem}; frames are not shown. On a headless '
                    'machine use render_mode="rgb_array" and save the frames with '
                    "nsp_env.render.write_video(frames, 'out.mp4').",
                    RuntimeWarning,
                    stacklevel=2,
                )
            return
        if self._user_closed:
            return  # the user closed the window: stop drawing rather than reopen it
        import matplotlib.pyplot as plt

        if self._fig is None:
            self._fig, ax = plt.subplots(num=self.title, figsize=self._figsize(frame))
            ax.set_axis_off()
            self._fig.subplots_adjust(0, 0, 1, 1)
            self._image = ax.imshow(frame, interpolation="antialiased")
            self._fig.canvas.mpl_connect("close_event", self._on_close)
            plt.show(block=False)
        elif self._image.get_array().shape != frame.shape:
            self._image.set_data(frame)
            self._image.set_extent((-0.5, frame.shape[1] - 0.5, frame.shape[0] - 0.5, -0.5))
        else:
            self._image.set_data(frame)
        self._fig.canvas.draw_idle()
        wait = 0.0
        if self.fps is not None:
            wait = self._last_show + 1.0 / self.fps - time.perf_counter()
        plt.pause(max(wait, 1e-3))  # runs the GUI event loop so the window repaints
        self._last_show = time.perf_counter()

    @staticmethod
    def _figsize(frame: np.ndarray) -> tuple[float, float]:
        dpi = 100.0
        return frame.shape[1] / dpi, frame.shape[0] / dpi

    def _on_close(self, _event: object) -> None:
        self._user_closed = True
        self._fig = None
        self._image = None

    def close(self) -> None:
        """Close the window (a later `show` opens a new one)."""
        if self._fig is not None:
            import matplotlib.pyplot as plt

            fig, self._fig, self._image = self._fig, None, None
            plt.close(fig)
        self._user_closed = False


class FrameOutput:
    """Where an env's rendered frames go: returned ("rgb_array") or shown ("human").

    The window is opened on the first frame, so constructing an env never needs a display.
    """

    def __init__(self, render_mode: str, title: str) -> None:
        self.render_mode = render_mode
        self.title = title
        self._viewer: HumanViewer | None = None

    def __call__(self, frame: np.ndarray) -> np.ndarray | None:
        """The frame for "rgb_array"; None after showing it for "human"."""
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            self._viewer = HumanViewer(title=self.title)
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        """Release the window, if any."""
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
