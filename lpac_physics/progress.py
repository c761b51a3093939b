"""A small progress bar with rate and ETA, on stderr, silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``with Progress(total, "clairvoyant") as bar: bar.advance()``; ``enabled=None`` means
    "only on a terminal"."""

    def __init__(
        self,
        total: int,
        label: str,
        unit: str = "step",
        enabled: bool | None = None,
        stream: TextIO | None = None,
    ) -> None:
        self.total = max(int(total), 0)
        self.label = label
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.done = 0
        self._start = time.perf_counter()
        self._last_draw = 0.0
        self._width = 0

    def __enter__(self) -> Progress:
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._draw(force=True, finished=True)
            self.stream.write("\n")
            self.stream.flush()

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self.enabled:
            self._draw()

    def _draw(self, force: bool = False, finished: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        elapsed = now - self._start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        frac = min(self.done / self.total, 1.0) if self.total else 1.0
        filled = int(24 * frac)
        bar = "#" * filled + "-" * (24 - filled)
        if finished:
            when = f"in {duration(elapsed)}"
        elif rate > 0:
            when = f"ETA {duration(max(self.total - self.done, 0) / rate)}"
        else:
            when = "ETA ?"
        # padded so a shorter line overwrites the end of a longer one
        line = f"{self.label:>18} [{bar}] {self.done}/{self.total} {rate:7.1f} {self.unit}/s {when}"
        self.stream.write(f"\r{line:<{self._width}}")
        self._width = max(self._width, len(line))
        self.stream.flush()


def duration(seconds: float) -> str:
    """4.2s, 3:07 (min:s) or 1:02:03 (h:min:s)."""
    if seconds < 59.95:  # "60.0s" reads as 1:00
        return f"{seconds:.1f}s"
    m, s = divmod(round(seconds), 60)
    return f"{m}:{s:02d}" if m < 60 else f"{m // 60}:{m % 60:02d}:{s:02d}"
