"""The progress bar: rate and ETA on a terminal, nothing otherwise or when disabled."""

from __future__ import annotations

import io
import re
import subprocess
import sys

import pytest

from lpac_physics.progress import Progress, duration


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def run_bar(stream: io.StringIO, enabled: bool | None, total: int = 5) -> str:
    with Progress(total, "clairvoyant", unit="step", enabled=enabled, stream=stream) as bar:
        for _ in range(total):
            bar.advance()
    return stream.getvalue()


def test_on_a_terminal_it_shows_count_rate_eta_and_elapsed() -> None:
    stream = Terminal()
    with Progress(4, "eval", unit="world", stream=stream) as bar:
        bar.advance()
        first = stream.getvalue()
        bar.advance(3)
    assert re.search(r"eval \[#{6}-{18}\] 1/4 +[0-9.]+ world/s ETA [0-9.:]+s?$", first), first
    last = stream.getvalue().split("\r")[-1]
    assert re.search(r"\[#{24}\] 4/4 +[0-9.]+ world/s in [0-9.]+s *\n$", last), last


def test_silent_when_not_a_terminal_or_disabled() -> None:
    assert run_bar(io.StringIO(), enabled=None) == ""
    assert run_bar(Terminal(), enabled=False) == ""
    assert run_bar(io.StringIO(), enabled=True) != ""  # forced on, e.g. by a caller


def test_a_shorter_line_overwrites_a_longer_one() -> None:
    stream = Terminal()
    with Progress(1000, "x", stream=stream) as bar:
        bar.advance(1000)
        bar._draw(force=True)
        long_line = stream.getvalue().split("\r")[-1]
        bar.done = 1
        bar._draw(force=True)
    short_line = stream.getvalue().split("\r")[-2]
    assert len(short_line) >= len(long_line)


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(0, "0.0s"), (4.24, "4.2s"), (59.96, "1:00"), (187, "3:07"), (3723, "1:02:03")],
)
def test_duration(seconds: float, text: str) -> None:
    assert duration(seconds) == text


def test_quiet_on_a_real_pipe() -> None:
    """stderr a pipe, as under cron or CI: the default (enabled=None) draws nothing."""
    script = (
        "from lpac_physics.progress import Progress\n"
        "with Progress(3, 'run') as bar:\n    bar.advance(3)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True
    )
    assert proc.stderr == "" and proc.stdout == ""
