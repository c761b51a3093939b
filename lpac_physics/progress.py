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

    def __enter__(self) -> Progress:
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self.enabled:
            self._draw()

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        elapsed = now - self._start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        frac = self.done / self.total if self.total else 1.0
        filled = int(24 * frac)
        bar = "#" * filled + "-" * (24 - filled)
        eta = f"{left:5.1f}s" if left == left else "  ?  "
        self.stream.write(
            f"\r{self.label:>18} [{bar}] {self.done}/{self.total} "
            f"{rate:7.1f} {self.unit}/s ETA {eta}"
        )
        self.stream.flush()
