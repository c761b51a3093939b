"""The summary table printed at the end of every `run`, against the run's summary.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_cli import SMALL_TOML

from lpac_physics.cli import main
from lpac_physics.config import BASELINE_NAMES
from lpac_physics.sim.outputs import summary_table
from lpac_physics.sim.runner import ControllerResult

COLUMNS = ["controller", "final cost", "/ clairvoyant", "observed", "wall s", "RTF",
           "collisions", "events"]  # fmt: skip


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "small.toml"
    path.write_text(SMALL_TOML, encoding="utf-8")
    return path


def run_printing(
    scenario: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str
) -> tuple[str, dict[str, Any]]:
    assert main(["run", str(scenario), "--steps", "8", "--out", str(out), *extra]) == 0
    text = capsys.readouterr().out
    return text, json.loads((out / "summary.json").read_text(encoding="utf-8"))


def table_rows(text: str) -> dict[str, list[str]]:
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("controller"))
    for column in COLUMNS:
        assert column in lines[head], column
    assert set(lines[head + 1]) == {"-"}
    rows = {}
    for line in lines[head + 2 :]:
        if line.startswith("wrote "):
            break
        cells = line.split()
        rows[cells[0]] = cells[1:]
    return rows


def test_the_table_shows_each_controllers_figures_from_summary_json(
    scenario_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, summary = run_printing(scenario_file, tmp_path / "o", capsys)
    assert summary["complete"] is True
    rows = table_rows(text)
    assert list(rows) == list(BASELINE_NAMES)
    controllers = summary["controllers"]
    base = controllers["clairvoyant"]["normalized_cost"][-1]
    for name, (final, ratio, observed, wall, rtf, collisions, events) in rows.items():
        c = controllers[name]
        assert final == f"{c['normalized_cost'][-1]:.4f}"
        assert ratio == f"{c['normalized_cost'][-1] / base:.3f}"
        assert observed == f"{c['observed_fraction'][-1]:.3f}"
        assert wall == f"{c['wall_time_s']:.2f}"
        assert rtf == f"{c['real_time_factor']:.1f}x"
        assert int(collisions) == c["collisions"] == 0
        assert int(events) == len(c["events"]) == 0
    assert rows["clairvoyant"][1] == "1.000"
    assert text.rstrip().endswith("scenario.toml")  # then where the files are


def test_without_clairvoyant_there_is_no_ratio(
    scenario_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, _ = run_printing(scenario_file, tmp_path / "o", capsys, "--controller", "centralized-cvt")
    assert table_rows(text)["centralized-cvt"][1] == "-"


def test_quiet_prints_nothing_and_writes_the_same(
    scenario_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    loud, loud_summary = run_printing(scenario_file, tmp_path / "a", capsys)
    quiet, quiet_summary = run_printing(scenario_file, tmp_path / "b", capsys, "--quiet")
    assert loud and quiet == ""
    for name in BASELINE_NAMES:
        a, b = loud_summary["controllers"][name], quiet_summary["controllers"][name]
        assert a["normalized_cost"] == b["normalized_cost"]


def _result(name: str, final: float, **kw: Any) -> ControllerResult:
    return ControllerResult(
        name=name, normalized_cost=np.array([1.0, final]), observed_fraction=np.array([0.1, 0.5]),
        final_positions_m=np.zeros((2, 2)), initial_cost=1.0, converged_step=None,
        wall_time_s=2.5, **kw,
    )  # fmt: skip


def test_mujoco_figures_collisions_events_and_an_unknown_rtf() -> None:
    event = {"step": 3, "robot": 1, "kind": "crash", "time_s": 0.6, "position_m": [1, 2, 0]}
    rows = table_rows(
        summary_table(
            [
                _result("clairvoyant", 0.5, real_time_factor=26.04, collisions=0),
                _result("decentralized-cvt", 0.6, real_time_factor=25.0, collisions=2,
                        events=(event,)),
                _result("centralized-cvt", 0.55),  # no RTF measured
            ]
        )
    )  # fmt: skip
    assert rows["clairvoyant"] == ["0.5000", "1.000", "0.500", "2.50", "26.0x", "0", "0"]
    assert rows["decentralized-cvt"] == ["0.6000", "1.200", "0.500", "2.50", "25.0x", "2", "1"]
    assert rows["centralized-cvt"][4] == "-"
