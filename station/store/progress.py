"""A one-line text progress bar for long exports (written to a stream, usually stderr)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """Callable as ``bar(label, done, total)``; redraws at most ``max_hz`` times a second.

    It draws only on a terminal (one line redrawn in place); on a pipe or file it stays
    silent, so logs get only the caller's summary.
    """

    def __init__(self, stream: TextIO | None = None, *, width: int = 30, max_hz: float = 10.0) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._width = width
        self._interval = 1.0 / max_hz
        self._last_draw = 0.0
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._drawn = False

    def __call__(self, label: str, done: int, total: int) -> None:
        if not self._tty:
            return
        finished = done >= total
        now = time.monotonic()
        if not finished and now - self._last_draw < self._interval:
            return
        self._last_draw = now
        self._stream.write("\r" + self.render(label, done, total))
        if finished:
            self._stream.write("\n")
        self._drawn = not finished
        self._stream.flush()

    def render(self, label: str, done: int, total: int) -> str:
        """The bar as text, e.g. ``samples     [#######-------]  50%  270000/540000``."""
        fraction = 1.0 if total <= 0 else min(done / total, 1.0)
        filled = int(round(fraction * self._width))
        bar = "#" * filled + "-" * (self._width - filled)
        return f"{label:<12} [{bar}] {fraction:4.0%}  {done}/{total}"

    def finish(self) -> None:
        """End a partly drawn line (call once when the work stops early or is done)."""
        if self._drawn:
            self._stream.write("\n")
            self._stream.flush()
            self._drawn = False
