"""Where the tests' golden data lie (``tests/data``, described in its README)."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).parent / "data"
# a world, its starts and the reference's three CVT runs on it (900 steps)
REFERENCE_SEED0 = DATA / "instance_seed0"
# the same for seeds 201-203, where the textbook law and the reference's rules part
REFERENCE_INSTANCES = tuple(DATA / f"instance_seed{seed}" for seed in (0, 201, 202, 203))
