"""The live window of ``render_mode="human"``: an env's RGB frames in a matplotlib figure.

One :class:`FrameWindow` per env: ``show(frame, caption)`` draws the frame (an ``(h, w, 3)``
uint8 image, without smoothing, enlarged to about :data:`MIN_SIDE` pixels when smaller) with a
caption line, in the same figure at every call; ``close()`` closes it. With a GUI backend the
figure is a window that updates live, at most ``fps`` frames a second (gymnasium's
``render_fps``); without a display matplotlib falls back to its off-screen Agg backend (or
``MPLBACKEND=Agg`` asks for it), where the frame is drawn into the figure's canvas and nothing is
shown -- no error, no warning, so headless runs and tests take the same code path.
``FrameWindow.figure`` is the matplotlib figure (None before the first frame and after ``close``).
"""

from __future__ import annotations

import time

import numpy as np

MIN_SIDE = 512  # pixels: the window shows a smaller frame enlarged to about this size (nearest neighbour)

def task_caption(task) -> str:
    """The caption line of an ``envs.task.ExplorationTask``'s frame: decision, explored rate,
    path, stopped robots (with several) and the stop reason once the episode ended."""
    world = task.world
    text = (f"decision {task.steps}/{task.config.max_steps}   explored {100 * world.explored_rate:.1f} %   "
            f"path {world.path_length:.1f} cells")
    if task.n_robots > 1:
        text += f"   stopped {sum(task.stopped)}/{task.n_robots}"
    return text + (f"   ({task.stop_reason})" if task.stop_reason else "")


class FrameWindow:
    """A matplotlib figure showing one RGB frame at a time (see the module docstring)."""

    def __init__(self, title: str, fps: float = 4.0) -> None:
        if not fps > 0:
            raise ValueError(f"fps: must be > 0, got {fps!r}")
        self.title = title
        self.fps = float(fps)
        self.figure = None
        self._image = None
        self._caption = None
        self._shown_at = 0.0

    @property
    def live(self) -> bool:
        """The figure is a window on screen (a GUI backend), not an off-screen canvas."""
        return self.figure is not None and self.figure.canvas.required_interactive_framework is not None

    def show(self, frame: np.ndarray, caption: str = "") -> None:
        """Draw ``frame`` (``(h, w, 3)`` uint8) with ``caption`` below it."""
        import matplotlib.pyplot as plt

        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected an (h, w, 3) uint8 image, got {frame.dtype} of shape {frame.shape}")
        if self.figure is not None and not plt.fignum_exists(self.figure.number):
            self.figure = None  # the user closed the window: open a new one
        if self.figure is None or self._image.get_array().shape != frame.shape:
            self._open(frame)
        else:
            self._image.set_data(frame)
        self._caption.set_text(caption)
        if self.live:
            wait = 1.0 / self.fps - (time.perf_counter() - self._shown_at)
            plt.pause(max(wait, 1e-3))  # draws and runs the GUI event loop
            self._shown_at = time.perf_counter()
        else:
            self.figure.canvas.draw()  # off-screen: the frame is drawn, nothing shown

    def _open(self, frame: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        zoom = max(1, -(-MIN_SIDE // max(frame.shape[:2])))  # a small frame is shown enlarged, cells kept square
        h, w = frame.shape[0] * zoom, frame.shape[1] * zoom
        dpi, caption_px = 100, 24
        size = (w / dpi, (h + caption_px) / dpi)
        if self.figure is None:
            # through pyplot, so that a GUI backend gives a window (Agg without a display)
            self.figure = plt.figure(self.title, figsize=size, dpi=dpi)
            if self.live:
                plt.show(block=False)
        else:
            self.figure.clear()
            self.figure.set_size_inches(*size)
        axes = self.figure.add_axes((0.0, caption_px / (h + caption_px), 1.0, h / (h + caption_px)))
        axes.set_axis_off()
        self._image = axes.imshow(frame, interpolation="nearest")
        self._caption = self.figure.text(0.01, 0.5 * caption_px / (h + caption_px), "", va="center", fontsize=9)

    def close(self) -> None:
        """Close the figure (a later ``show`` opens a new one)."""
        if self.figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self.figure)
        self.figure, self._image, self._caption = None, None, None
