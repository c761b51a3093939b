"""The suite runs from a clone alone: no test reaches outside the repository for its data."""

from __future__ import annotations

import re
from pathlib import Path

TESTS = Path(__file__).parent
# a path built above the repository (parents[2] of a test file) or a literal ../shared
OUTSIDE = re.compile(r"parents\[[2-9]\]|\.\./shared|/work/shared")


def test_no_test_reads_outside_the_repository() -> None:
    offenders = [
        f"{path.name}:{n}: {line.strip()}"
        for path in sorted(TESTS.rglob("*.py"))
        if path.name != Path(__file__).name
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    fix = "tests read data outside the repository (commit it under tests/data):"
    assert not offenders, "\n".join([fix, *offenders])
