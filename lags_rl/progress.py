"""Training progress on a stream (stderr): tqdm's bar on a terminal, plain lines everywhere else.

A bar redraws itself with carriage returns many times a second, which a terminal overwrites but a
log file keeps (a 12-minute run logged to a file wrote 247 kB in 2,400 ``\\r`` updates). When the
stream is not a terminal (``> run.log``, ``nohup``, a pipe, a scheduler's log), :class:`Progress`
instead writes one line at the first update, then one every ``every_s`` seconds
(``logger.progress_every_s``), and a last one at ``close()``::

    smoke: 4,096/200,000 frames (2.0 %), 0:01:00 elapsed, ~0:47:51 left; updates=16, episodes=41, fps=68.3

with the same ``key=value`` fields the bar shows after it.
"""

from __future__ import annotations

import sys
import time
from datetime import timedelta
from typing import Any, Callable, TextIO


def is_terminal(stream: TextIO) -> bool:
    """The stream is an interactive terminal (where a bar redraws in place)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # a closed stream
        return False


class Progress:
    """Frames done out of ``total``: ``update(n, **fields)`` after every batch, ``close()`` at the end.

    ``enabled=False`` shows nothing; on a terminal (:func:`is_terminal`) a tqdm bar; else plain
    lines (the module docstring). ``clock`` is for tests.
    """

    def __init__(self, total: int, initial: int = 0, *, desc: str = "", unit: str = "frame", every_s: float = 30.0,
                 enabled: bool = True, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not every_s > 0:
            raise ValueError(f"every_s: must be > 0, got {every_s!r}")
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.done, self.desc, self.unit, self.every_s = total, initial, desc, unit, every_s
        self.enabled = enabled
        self.fields: dict[str, Any] = {}
        self.clock = clock
        self.started = clock()
        self.done_at_start = initial
        self.last_line: float | None = None  # clock() of the last line written
        self.line_done: int | None = None  # frames done at the last line
        self.bar = None
        if enabled and is_terminal(self.stream):
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit=unit, file=self.stream, desc=desc)

    def update(self, n: int, **fields: Any) -> None:
        """``n`` more frames done; ``fields`` (updates, episodes, fps, ...) are shown after them."""
        self.done += n
        self.fields.update(fields)
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix(self.fields, refresh=False)
            self.bar.update(n)
            return
        now = self.clock()
        if self.last_line is None or now - self.last_line >= self.every_s:
            self.write_line(now)

    def line(self, now: float) -> str:
        """The plain progress line at clock time ``now``."""
        elapsed = now - self.started
        share = f" ({100.0 * self.done / self.total:.1f} %)" if self.total else ""
        text = f"{self.desc + ': ' if self.desc else ''}{self.done:,}/{self.total:,} {self.unit}s{share}, " \
               f"{_clock(elapsed)} elapsed"
        rate = (self.done - self.done_at_start) / elapsed if elapsed > 0 else 0.0
        if rate > 0 and self.done < self.total:
            text += f", ~{_clock((self.total - self.done) / rate)} left"
        if self.fields:
            text += "; " + ", ".join(f"{key}={value}" for key, value in self.fields.items())
        return text

    def write_line(self, now: float) -> None:
        print(self.line(now), file=self.stream, flush=True)
        self.last_line, self.line_done = now, self.done

    def close(self) -> None:
        """Close the bar, or write the last line (unless the last one already showed every frame)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.enabled:
            if self.line_done != self.done:  # frames since the last line
                self.write_line(self.clock())
            self.enabled = False  # closed: a second close writes nothing


def _clock(seconds: float) -> str:
    return str(timedelta(seconds=round(seconds)))
