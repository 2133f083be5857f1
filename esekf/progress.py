"""A dependency-free progress bar on stderr.

It draws only when stderr is a terminal and it is not switched off (``--quiet``), and at
most ten times a second, so that it never slows the work it reports on and never litters
logs or pipes. :class:`Activity` is the same for work that cannot count its steps (a
reader or writer working through a file): what runs and for how long.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

__all__ = ["Activity", "Progress", "is_terminal"]


def is_terminal(stream: TextIO) -> bool:
    """Whether stream is a terminal: only there do the bars and notices draw."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty is not None and isatty())
    except ValueError:  # a closed stream
        return False


class Progress:
    """``bar = Progress("filter"); bar(done, total); ...; bar.close()``.

    Callable as ``(done, total)``, the shape :func:`esekf.run.run_filter` reports with.
    """

    WIDTH = 30
    INTERVAL_S = 0.1

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and is_terminal(self.stream)
        self._start = time.perf_counter()
        self._last = 0.0
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if done < total and now - self._last < self.INTERVAL_S:
            return
        self._last = now
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        filled = round(frac * self.WIDTH)
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        elapsed = now - self._start
        eta = f", {elapsed / frac - elapsed:4.1f} s left" if 0 < frac < 1 else ""
        self.stream.write(f"\r{self.label:<10} [{bar}] {100 * frac:5.1f}%{eta}   ")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """Clear the bar's line (the summary follows on a clean line)."""
        if self.enabled and self._drawn:
            self.stream.write("\r" + " " * (self.WIDTH + 40) + "\r")
            self.stream.flush()
        self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Activity:
    """``with Activity("reading log.mcap"): ...``: once the work has taken longer than
    DELAY_S, a line saying what runs and for how long, redrawn from a background thread
    twice a second and cleared at the end (a terminal only, as :class:`Progress`)."""

    DELAY_S = 1.0
    INTERVAL_S = 0.5

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and is_terminal(self.stream)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._drawn = False

    def _run(self) -> None:
        start = time.perf_counter()
        if self._stop.wait(self.DELAY_S):
            return
        while True:
            self.stream.write(f"\r{self.label} ... {time.perf_counter() - start:.0f} s   ")
            self.stream.flush()
            self._drawn = True
            if self._stop.wait(self.INTERVAL_S):
                return

    def __enter__(self) -> Activity:
        if self.enabled:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self._drawn:
            self.stream.write("\r" + " " * (len(self.label) + 16) + "\r")
            self.stream.flush()
            self._drawn = False
