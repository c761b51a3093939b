"""``lpac-physics results``: the results page from finished sweep folders."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_sweep import BASE

from lpac_physics.cli import main

SWEEP = """\
# Robustness to something (the paper: nothing about it): a short header.
# Second line of the header.
# Time: a few seconds.
#   lpac-physics sweep robust.toml
[sweep]
scenario = "base.toml"
controllers = ["clairvoyant", "centralized-cvt", "decentralized-cvt", "lpac"]
worlds = 3
steps = 5
seed = 4
[grid]
"comm.packet_loss" = [0.0, 0.5]
[paper]
reference = "Fig. 1"
finding = "D-CVT ends at 3 times Clairvoyant's cost."
worlds = 100
steps = 900
differs = "Its policy was trained longer."
[paper.ratio_to_clairvoyant]
decentralized-cvt = 3.0
"""


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("results")
    (tmp / "base.toml").write_text(BASE, encoding="utf-8")
    (tmp / "robust.toml").write_text(SWEEP, encoding="utf-8")
    out = tmp / "robust"
    assert main(["sweep", str(tmp / "robust.toml"), "--out", str(out), "--workers", "1",
                 "--quiet"]) == 0  # fmt: skip
    return out


def test_the_page_has_a_row_per_cell_the_paired_column_and_the_figure(finished, tmp_path):
    page = tmp_path / "docs" / "RESULTS.md"
    intro = tmp_path / "intro.md"
    intro.write_text("What agrees and what does not.\n")
    assert main(["results", str(finished), "--out", str(page), "--intro", str(intro),
                 "--quiet"]) == 0  # fmt: skip
    text = page.read_text()
    assert text.startswith("# Results\n\nWhat agrees and what does not.\n")
    assert "## Robustness to something\n" in text
    assert "Second line of the header." in text and "Time:" not in text
    assert re.search(r"3 worlds a cell \(seed 4\), 5 steps, \d+ CPU-min in the run loops", text)
    assert ("**The paper** (Fig. 1): D-CVT ends at 3 times Clairvoyant's cost. It ran 100 worlds "
            "and 900 steps. Its policy was trained longer.\n") in text  # fmt: skip
    assert "| the paper |  | 3.0 |  |  |\n" in text
    rows = [line for line in text.splitlines() if line.startswith("| 0")]
    assert [r.split(" | ")[0] for r in rows] == ["| 0", "| 0.5"]
    sweep = json.loads((finished / "sweep.json").read_text())
    for row, cell in zip(rows, sweep["cells"], strict=True):
        c = cell["controllers"]
        ratio = c["decentralized-cvt"]["ratio_to_clairvoyant"]
        assert row.split(" | ")[2] == f"{ratio:.3f}"
        finals = {n: [] for n in ("decentralized-cvt", "lpac")}
        for world in sorted((finished / cell["folder"] / "worlds").glob("*.json")):
            for n in finals:
                finals[n].append(json.loads(world.read_text())["controllers"][n]
                                 ["normalized_cost"][-1])  # fmt: skip
        d = np.subtract(finals["lpac"], finals["decentralized-cvt"])
        assert row.split(" | ")[4].startswith(f"{d.mean():+.3f} ± ")
        assert row.endswith(f"({int((d < 0).sum())}/3) |")
    assert (page.parent / "results" / "robust.png").is_file()
    assert "](results/robust.png)" in text


def test_lpac_is_paired_with_the_controller_the_sweep_names(finished, tmp_path):
    """A sweep's ``paired_against`` picks the paired column's baseline (D-CVT by default)."""
    named = tmp_path / "named"
    shutil.copytree(finished, named)
    sweep = json.loads((named / "sweep.json").read_text())
    assert sweep["paired_against"] is None
    (named / "sweep.json").write_text(json.dumps({**sweep, "paired_against": "centralized-cvt"}))
    pages = {}
    for folder in (finished, named):
        assert main(["results", str(folder), "--out", str(tmp_path / "R.md"), "--quiet"]) == 0
        pages[folder] = (tmp_path / "R.md").read_text()
    assert "| LPAC-K3 (shipped) - Decentralized CVT (lower in) |" in pages[finished]
    assert "| LPAC-K3 (shipped) - Centralized CVT (lower in) |" in pages[named]
    assert "final J / J0 of LPAC minus Centralized CVT's" in pages[named]
    row = next(line for line in pages[named].splitlines() if line.startswith("| 0 |"))
    finals = {n: [] for n in ("centralized-cvt", "lpac")}
    for world in sorted((named / sweep["cells"][0]["folder"] / "worlds").glob("*.json")):
        for n in finals:
            finals[n].append(json.loads(world.read_text())["controllers"][n]["normalized_cost"][-1])
    d = np.subtract(finals["lpac"], finals["centralized-cvt"])
    assert row.split(" | ")[4].startswith(f"{d.mean():+.3f} ± ")


def test_without_clairvoyant_the_table_gives_final_costs(finished, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(finished, bare)
    sweep = json.loads((bare / "sweep.json").read_text())
    sweep["controllers"].remove("clairvoyant")
    (bare / "sweep.json").write_text(json.dumps(sweep))
    for world in bare.glob("cells/*/worlds/*.json"):
        run = json.loads(world.read_text())
        del run["controllers"]["clairvoyant"]
        world.write_text(json.dumps(run))
    assert main(["results", str(bare), "--out", str(tmp_path / "R.md"), "--quiet"]) == 0
    text = (tmp_path / "R.md").read_text()
    assert "| Decentralized CVT (final J / J0) | LPAC-K3 (shipped) (final J / J0) |" in text
    assert "/ Clairvoyant" not in text
    row = next(line for line in text.splitlines() if line.startswith("| 0 |"))
    finals = [json.loads(w.read_text())["controllers"]["lpac"]["normalized_cost"][-1]
              for w in sorted((bare / sweep["cells"][0]["folder"] / "worlds").glob("*.json"))]
    assert row.split(" | ")[3] == f"{np.mean(finals):.3f}"


def test_a_2d_sweep_shows_its_heatmaps(finished, tmp_path):
    grid = tmp_path / "grid"
    shutil.copytree(finished, grid)
    (grid / "sweep.png").rename(grid / "sweep-0.png")
    shutil.copyfile(grid / "sweep-0.png", grid / "sweep-1.png")
    page = tmp_path / "docs" / "R.md"
    assert main(["results", str(grid), "--out", str(page), "--quiet"]) == 0
    text = page.read_text()
    assert "](results/grid-0.png)" in text and "](results/grid-1.png)" in text
    assert "sweep-violins" not in text and "grid-violins" not in text
    assert (page.parent / "results" / "grid-1.png").is_file()


def test_a_folder_holding_more_worlds_reports_its_first(finished, tmp_path):
    grown = tmp_path / "grown"
    shutil.copytree(finished, grown)
    for cell in (grown / "cells").iterdir():  # as if grown to 4 worlds, then run with --worlds 3
        extra = json.loads((cell / "worlds" / "world-000000.json").read_text())
        for c in extra["controllers"].values():
            c["normalized_cost"][-1] = 99.0
        (cell / "worlds" / "world-000003.json").write_text(json.dumps(extra))
    pages = [tmp_path / "a.md", tmp_path / "b.md"]
    for folder, page in zip((finished, grown), pages, strict=True):
        assert main(["results", str(folder), "--out", str(page), "--quiet"]) == 0
    table = [[line for line in p.read_text().splitlines() if line.startswith("| 0")] for p in pages]
    assert table[0] == table[1] and len(table[0]) == 2


def test_lpac_is_named_by_the_policy_file_its_cells_flew(finished, tmp_path):
    def header(folder: Path) -> str:
        assert main(["results", str(folder), "--out", str(tmp_path / "R.md"), "--quiet"]) == 0
        return next(line for line in (tmp_path / "R.md").read_text().splitlines()
                    if line.startswith("| comm.packet_loss |"))  # fmt: skip

    assert "| LPAC-K3 (shipped) / Clairvoyant |" in header(finished)
    varied = tmp_path / "varied"
    shutil.copytree(finished, varied)
    for k, cell in enumerate(sorted((varied / "cells").iterdir())):  # as a grid of policy files
        report = json.loads((cell / "eval.json").read_text())
        (cell / "eval.json").write_text(json.dumps({**report, "lpac_policy": f"p{k}/policy.pt"}))
    assert "| LPAC (run.policy_file) / Clairvoyant |" in header(varied)


def test_an_unfinished_sweep_is_named_in_one_line(finished, tmp_path, capsys):
    partial = tmp_path / "partial"
    shutil.copytree(finished, partial)
    next((partial / "cells").glob("*/worlds/*.json")).unlink()
    assert main(["results", str(partial), "--out", str(tmp_path / "R.md")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "2 of 3 worlds; finish the sweep first" in err
    assert main(["results", str(tmp_path), "--out", str(tmp_path / "R.md")]) == 2
    assert "no sweep.json" in capsys.readouterr().err
    assert not (tmp_path / "R.md").exists()


def test_a_paired_difference_of_one_world_has_no_standard_error():
    from lpac_physics.viz.results_page import _paired

    assert _paired(np.array([0.5]), np.array([0.75])) == "-0.250 (1/1)"
    assert _paired(np.array([0.5, 0.7]), np.array([0.75, 0.6])) == "-0.075 ± 0.175 (1/2)"
