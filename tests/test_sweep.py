"""``lpac-physics sweep``: a grid of evaluations, resumable, validated before it runs."""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lpac_physics.cli import main
from lpac_physics.parallel import SerialMap
from lpac_physics.sim.evaluation import evaluate
from lpac_physics.sim.sweep import (
    PaperClaim,
    SweepError,
    SweepFolderError,
    load_sweep,
    run_sweep,
)
from lpac_physics.viz.figures import write_sweep_figures

BASE = """\
[world]
size_m = 96.0
num_features = 3

[robots]
count = 4

[sensor]
fov_m = 16.0

[comm]
range_m = 40.0

[control]
local_window_m = 48.0
"""
SWEEP = """\
[sweep]
scenario = "base.toml"
controllers = ["clairvoyant", "centralized-cvt", "decentralized-cvt"]
worlds = 2
steps = 6
seed = 11
paired_against = "decentralized-cvt"
{extra}
[grid]
{grid}
"""
GRID_2D = '"robots.count" = [3, 5]\n"world.num_features" = [2, 4, 6]'


def write_sweep(tmp: Path, grid: str = GRID_2D, extra: str = "") -> Path:
    (tmp / "base.toml").write_text(BASE, encoding="utf-8")
    path = tmp / "sweep.toml"
    path.write_text(SWEEP.format(grid=grid, extra=extra), encoding="utf-8")
    return path


class CountingMap:
    """SerialMap that counts the tasks it runs and can fail after ``stop_after`` of them."""

    def __init__(self, stop_after: int | None = None) -> None:
        self.ran = 0
        self.stop_after = stop_after

    def __call__(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for i, task in enumerate(tasks):
            if self.stop_after is not None and self.ran == self.stop_after:
                raise KeyboardInterrupt
            self.ran += 1
            yield i, fn(task)


def test_grid_cells_in_order_with_their_scenarios(tmp_path):
    spec = load_sweep(write_sweep(tmp_path))
    assert [dict(c.params) for c in spec.cells] == [
        {"robots.count": r, "world.num_features": f} for r in (3, 5) for f in (2, 4, 6)
    ]
    for cell in spec.cells:
        params = dict(cell.params)
        assert cell.scenario.robots.count == params["robots.count"]
        assert cell.scenario.world.num_features == params["world.num_features"]
        assert cell.scenario.world.size_m == 96.0  # from the base scenario
        assert cell.scenario.run.steps == 6


def test_each_cell_equals_an_eval_of_its_scenario(tmp_path):
    spec = load_sweep(write_sweep(tmp_path))
    report = run_sweep(tmp_path / "out", spec, SerialMap(), progress=False)
    data = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert len(data["cells"]) == 6 and data["worlds"] == 2
    for k in (0, 4):
        cell = spec.cells[k]
        alone = evaluate(tmp_path / f"alone-{k}", cell.scenario, 2, 11, SerialMap(), False,
                         "decentralized-cvt")  # fmt: skip
        assert data["cells"][k]["params"] == dict(cell.params)
        for c in alone.controllers:
            got = report.reports[k].controller(c.name)
            np.testing.assert_array_equal(got.final_per_world, c.final_per_world)
            assert data["cells"][k]["controllers"][c.name]["final_mean"] == c.final_mean
        paired = data["cells"][k]["controllers"]["clairvoyant"]["paired"]
        assert paired["against"] == "decentralized-cvt" and paired["worlds"] == 2
    rows = (tmp_path / "out" / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("robots.count,world.num_features,controller,final_mean")
    assert len(rows) == 1 + 6 * 3


def test_interrupted_sweep_resumes_without_rerunning_or_losing_worlds(tmp_path):
    spec = load_sweep(write_sweep(tmp_path))
    first = CountingMap(stop_after=5)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(tmp_path / "out", spec, first, progress=False)
    assert not (tmp_path / "out" / "sweep.json").exists()
    rest = CountingMap()
    resumed = run_sweep(tmp_path / "out", spec, rest, progress=False)
    assert first.ran + rest.ran == 6 * 2  # every world once
    again = CountingMap()
    run_sweep(tmp_path / "out", spec, again, progress=False)
    assert again.ran == 0  # a finished sweep is not rerun
    whole = run_sweep(tmp_path / "whole", spec, SerialMap(), progress=False)
    for a, b in zip(resumed.reports, whole.reports, strict=True):
        for c in a.controllers:
            np.testing.assert_array_equal(c.final_per_world, b.controller(c.name).final_per_world)


def test_a_sweep_folder_grows_to_more_worlds_running_only_the_new_ones(tmp_path):
    spec = load_sweep(write_sweep(tmp_path, '"robots.count" = [3, 5]'))
    look = CountingMap()
    run_sweep(tmp_path / "out", dataclasses.replace(spec, worlds=1), look, progress=False)
    grow = CountingMap()
    grown = run_sweep(tmp_path / "out", spec, grow, progress=False)
    assert (look.ran, grow.ran) == (2, 2)  # a world a cell, then the second world of each
    assert json.loads((tmp_path / "out" / "sweep.json").read_text())["worlds"] == 2
    whole = run_sweep(tmp_path / "whole", spec, SerialMap(), progress=False)
    for a, b in zip(grown.reports, whole.reports, strict=True):
        for c in a.controllers:
            np.testing.assert_array_equal(c.final_per_world, b.controller(c.name).final_per_world)


def test_zip_varies_keys_together(tmp_path):
    grid = '"world.size_m" = [64.0, 96.0, 128.0]\n"robots.count" = [2, 4, 8]'
    spec = load_sweep(write_sweep(tmp_path, grid, 'zip = [["world.size_m", "robots.count"]]'))
    assert [dict(c.params) for c in spec.cells] == [
        {"world.size_m": 64.0, "robots.count": 2},
        {"world.size_m": 96.0, "robots.count": 4},
        {"world.size_m": 128.0, "robots.count": 8},
    ]
    assert len(spec.axes) == 1 and spec.axes[0].label == "world.size_m / robots.count"


def test_figures_of_a_line_and_of_heatmaps(tmp_path):
    spec = load_sweep(write_sweep(tmp_path, '"robots.count" = [3, 5]'))
    line = write_sweep_figures(run_sweep(tmp_path / "a", spec, SerialMap(), False), tmp_path / "a")
    assert [p.name for p in line] == ["sweep.png", "sweep-violins.png"]
    spec = load_sweep(write_sweep(tmp_path))
    maps = write_sweep_figures(run_sweep(tmp_path / "b", spec, SerialMap(), False), tmp_path / "b")
    # one heatmap per controller but Clairvoyant (the ratios' reference) and the paired one
    assert [p.name for p in maps] == ["sweep-0.png"]
    spec = load_sweep(write_sweep(tmp_path, '"robots.count" = [3]'))
    one = write_sweep_figures(run_sweep(tmp_path / "c", spec, SerialMap(), False), tmp_path / "c")
    assert [p.name for p in one] == ["sweep.png", "sweep-best-count.png"]  # cost over time
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in line + maps + one)


def test_cli_runs_a_sweep(tmp_path, capsys):
    path = write_sweep(tmp_path, '"robots.count" = [3]')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1"]) == 0
    assert "1 cells x 2 worlds" in capsys.readouterr().out
    assert (tmp_path / "out" / "cells" / "cell-0000" / "eval.json").is_file()


def test_same_folder_with_another_sweep_is_refused(tmp_path):
    run_sweep(tmp_path / "out", load_sweep(write_sweep(tmp_path, '"robots.count" = [3]')),
              SerialMap(), False)  # fmt: skip
    other = load_sweep(write_sweep(tmp_path, '"robots.count" = [5]'))
    with pytest.raises(SweepFolderError, match="holds a sweep with other settings"):
        run_sweep(tmp_path / "out", other, SerialMap(), False)


@pytest.mark.parametrize(
    ("grid", "extra", "message"),
    [
        ('"robots.cont" = [3]', "", "did you mean 'robots.count'"),
        ('"robots.count" = ["many"]', "", "robots.count"),
        ('"robots.count" = [0]', "", "out of range"),
        ('"robots.count" = 3', "", "must be a non-empty list"),
        ('"run.steps" = [3]', "", "set by sweep.steps"),
        ('"robots.count" = [3]\n"world.size_m" = [64.0, 96.0]',
         'zip = [["robots.count", "world.size_m"]]', "lists of one length"),
        ('"robots.count" = [3]', 'zip = [["robots.count", "world.size_m"]]', "not a [grid] key"),
        ('"robots.count" = [3]', "workers = 2", "unknown key sweep.workers"),
        ('"robots.count" = [3]', "", "sweep.paired_against = 'decentralized-cvt' is not one"),
    ],
)
def test_bad_sweep_files_fail_in_one_line_before_anything_runs(tmp_path, capsys, grid, extra,
                                                               message):  # fmt: skip
    path = write_sweep(tmp_path, grid, extra)
    if message.startswith("sweep.paired_against"):  # pairs with a controller it does not evaluate
        text = path.read_text().replace('"centralized-cvt", ', "")
        path.write_text(text.replace('"decentralized-cvt"', '"centralized-cvt"', 1))
    with pytest.raises(SweepError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_sweep(path)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err
    assert not (tmp_path / "out").exists()


PAPER = """
[paper]
reference = "Fig. 9"
finding = "better everywhere"
worlds = 100
[paper.ratio_to_clairvoyant]
centralized-cvt = 2.5
"""


def test_a_paper_table_is_read_and_changes_nothing_that_runs(tmp_path):
    plain = load_sweep(write_sweep(tmp_path, '"robots.count" = [3]'))
    path = write_sweep(tmp_path, '"robots.count" = [3]')
    path.write_text(path.read_text() + PAPER)
    spec = load_sweep(path)
    assert spec.paper == PaperClaim("Fig. 9", "better everywhere", worlds=100,
                                    ratio_to_clairvoyant=(("centralized-cvt", 2.5),))  # fmt: skip
    assert spec.settings() == plain.settings() and plain.paper is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('finding = "better everywhere"', 'finding = "x"\nfig = 9'), "unknown key paper.fig"),
        (('finding = "better everywhere"\n', ""), "paper.finding is missing"),
        (("worlds = 100", 'worlds = "all"'), "paper.worlds = 'all': expected int"),
        (("centralized-cvt = 2.5", "lpac = 2.0"), "paper.ratio_to_clairvoyant.lpac: not one of"),
        (("centralized-cvt = 2.5", "centralized-cvt = 0"), "expected a number > 0"),
        (("[paper]", "[papers]"), "unknown table [papers]"),
    ],
)
def test_a_bad_paper_table_is_one_line(tmp_path, change, message):
    path = write_sweep(tmp_path, '"robots.count" = [3]')
    path.write_text(path.read_text() + PAPER.replace(*change))
    with pytest.raises(SweepError, match=re.escape(message)):
        load_sweep(path)


def test_missing_required_key_and_missing_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\ncontrollers = ["clairvoyant"]\nworlds = 1\n', encoding="utf-8")
    with pytest.raises(SweepError, match=r"sweep\.steps is missing"):
        load_sweep(path)
    with pytest.raises(SweepError, match="sweep file not found"):
        load_sweep(tmp_path / "none.toml")


def test_the_guide_example_is_a_valid_sweep(tmp_path):
    root = Path(__file__).resolve().parents[1]
    guide = (root / "docs" / "GUIDE.md").read_text(encoding="utf-8")
    block = guide.split("```toml\n[sweep]\n", 1)[1].split("```", 1)[0]
    text = "[sweep]\n" + block.replace('"paper.toml"', f'"{root / "scenarios" / "paper.toml"}"')
    (tmp_path / "sweep.toml").write_text(text, encoding="utf-8")
    spec = load_sweep(tmp_path / "sweep.toml")
    assert [dict(c.params) for c in spec.cells] == [
        {"world.size_m": s, "robots.count": n, "world.num_features": f}
        for s, n in ((1024.0, 32), (2048.0, 128)) for f in (16, 32)
    ]  # fmt: skip


EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@pytest.mark.parametrize(
    "path",
    [p for p in sorted(EXPERIMENTS.glob("*.toml")) if "\n[sweep]" in p.read_text(encoding="utf-8")],
    ids=lambda p: p.name,
)
def test_every_shipped_experiment_is_a_valid_sweep(path):
    spec = load_sweep(path)
    paper = spec.paper
    worlds = paper.worlds if paper is not None and paper.worlds else 100
    steps = paper.steps if paper is not None and paper.steps else 900  # 1500: the hop count
    assert spec.worlds == worlds and spec.steps == steps and spec.cells  # as the paper evaluates
