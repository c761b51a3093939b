"""Tests for the ``lpac-physics`` command line: run outputs, overrides, errors, bench, schema."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lpac_physics.cli import main
from lpac_physics.config import BASELINE_NAMES, Scenario, load_scenario, schema_rows

SMALL_TOML = """\
name = "small"
seed = 0

[world]
size_m = 128.0
num_features = 4

[robots]
count = 6

[sensor]
fov_m = 16.0

[comm]
range_m = 48.0

[control]
local_window_m = 64.0
"""
STEPS = 5
SIZE_M = 128.0
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
GRID_SHAPE = (48, 32)


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


def curves(out: Path) -> dict[str, tuple[list[float], list[float], list[list[float]]]]:
    return {
        name: (c["normalized_cost"], c["observed_fraction"], c["final_positions"])
        for name, c in summary(out)["controllers"].items()
    }


def run_ok(*args: str) -> None:
    assert main(["run", *args, "--quiet"]) == 0


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Input files shared by the module: the small scenario, a grid, position files."""
    d = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(3)
    np.save(d / "grid.npy", rng.random(GRID_SHAPE))
    return {
        "dir": d,
        "small": write(d / "small.toml", SMALL_TOML),
        "grid": d / "grid.npy",
        "starts": write(d / "starts.csv", "x,y\n1.5,2.0\n40,30\n20.25,10\n"),
    }


@pytest.fixture(scope="module")
def small_run(files: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small_run") / "out"
    run_ok(str(files["small"]), "--steps", str(STEPS), "--out", str(out))
    return out


@pytest.fixture(scope="module")
def idf_run(files: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("idf_run") / "out"
    run_ok(str(files["small"]), "--steps", "3", "--out", str(out), "--idf", str(files["grid"]))
    return out


# --------------------------------------------------------------------------- run outputs


def test_run_writes_summary(small_run: Path) -> None:
    data = summary(small_run)
    assert data["scenario"] == "small"
    assert data["seed"] == 0
    assert data["steps"] == STEPS
    assert list(data["controllers"]) == list(BASELINE_NAMES)
    for name, c in data["controllers"].items():
        cost = c["normalized_cost"]
        seen = c["observed_fraction"]
        assert len(cost) == STEPS + 1, name
        assert cost[0] == 1.0
        assert all(isinstance(v, float) and math.isfinite(v) and v >= 0 for v in cost)
        assert len(seen) == STEPS + 1
        assert all(0.0 < v <= 1.0 for v in seen)
        assert all(b >= a for a, b in itertools.pairwise(seen))  # sensing accumulates
        pos = np.asarray(c["final_positions"])
        assert pos.shape == (6, 2)
        assert np.all((pos >= 0) & (pos <= SIZE_M))
        assert isinstance(c["wall_time_s"], float) and c["wall_time_s"] > 0
    # the clairvoyant controller, which sees the whole field, lowers the cost in 5 steps
    assert data["controllers"]["clairvoyant"]["normalized_cost"][-1] < 1.0


def test_run_writes_cost_csv(small_run: Path) -> None:
    with (small_run / "cost.csv").open(encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["step", *BASELINE_NAMES]
    assert len(rows) == STEPS + 2
    assert [int(r[0]) for r in rows[1:]] == list(range(STEPS + 1))
    data = summary(small_run)["controllers"]
    for j, name in enumerate(BASELINE_NAMES, start=1):
        column = [float(r[j]) for r in rows[1:]]
        np.testing.assert_allclose(column, data[name]["normalized_cost"], rtol=1e-9)


def test_run_writes_png(small_run: Path) -> None:
    data = (small_run / "cost.png").read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 1000


def test_run_writes_scenario_that_loads_back(small_run: Path, files: dict[str, Path]) -> None:
    written = load_scenario(small_run / "scenario.toml")
    expected = load_scenario(files["small"]).replace(**{"run.steps": STEPS})
    assert written == expected
    assert written.world.size_m == SIZE_M and written.robots.count == 6
    assert not list(small_run.glob("*.tmp"))


def test_run_prints_a_summary_table(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    assert main(["run", str(files["small"]), "--steps", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in BASELINE_NAMES:
        assert name in text
    assert "summary.json" in text
    assert (out / "summary.json").is_file()


# --------------------------------------------------------------------------- overrides


def test_controller_option_restricts_and_reorders(
    files: dict[str, Path], small_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "o"
    names = ["decentralized-cvt", "clairvoyant"]
    run_ok(str(files["small"]), "--steps", str(STEPS), "--out", str(out),
           "--controller", names[0], "--controller", names[1])  # fmt: skip
    assert list(summary(out)["controllers"]) == names
    header = (out / "cost.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header == "step," + ",".join(names)
    assert load_scenario(out / "scenario.toml").run.controllers == tuple(names)
    # same world and starts whatever controllers run: curves equal the full run's
    full = curves(small_run)
    for name, c in curves(out).items():
        assert c == full[name]


def test_same_seed_is_bit_identical(
    files: dict[str, Path], small_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "again"
    run_ok(str(files["small"]), "--steps", str(STEPS), "--out", str(out), "--seed", "0")
    assert curves(out) == curves(small_run)


def test_seed_changes_the_result(files: dict[str, Path], small_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "seed1"
    run_ok(str(files["small"]), "--steps", str(STEPS), "--out", str(out), "--seed", "1")
    assert summary(out)["seed"] == 1
    assert load_scenario(out / "scenario.toml").seed == 1
    new, old = curves(out), curves(small_run)
    for name in BASELINE_NAMES:
        assert new[name][0] != old[name][0]
        assert new[name][2] != old[name][2]


def test_idf_sets_the_world_from_the_grid_shape(idf_run: Path, files: dict[str, Path]) -> None:
    data = summary(idf_run)
    width, height = GRID_SHAPE  # resolution 1 m
    for c in data["controllers"].values():
        pos = np.asarray(c["final_positions"])
        assert pos.shape == (6, 2)
        assert np.all(pos >= 0)
        assert np.all(pos[:, 0] <= width) and np.all(pos[:, 1] <= height)
        assert len(c["normalized_cost"]) == 4
    scenario_text = (idf_run / "scenario.toml").read_text(encoding="utf-8")
    assert str(files["grid"].resolve()) in scenario_text


def test_idf_run_scenario_toml_loads_back(idf_run: Path, files: dict[str, Path]) -> None:
    # the written scenario.toml must load back equal, also when the world comes from a file
    written = load_scenario(idf_run / "scenario.toml")
    assert written.world.idf_file == str(files["grid"].resolve())
    assert written.run.steps == 3


def test_positions_override_the_starts(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "o"
    run_ok(str(files["small"]), "--steps", "2", "--out", str(out),
           "--idf", str(files["grid"]), "--positions", str(files["starts"]))  # fmt: skip
    starts = np.array([[1.5, 2.0], [40.0, 30.0], [20.25, 10.0]])
    for name, c in summary(out)["controllers"].items():
        pos = np.asarray(c["final_positions"])
        assert pos.shape == (3, 2), name
        assert np.all(pos >= 0) and np.all(pos <= GRID_SHAPE)
        # two steps at 5 m/s and 0.2 s move a robot at most 2 m from its start
        assert np.all(np.linalg.norm(pos - starts, axis=1) <= 2.0 + 1e-9)


def test_positions_alone_set_the_robot_count(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "o"
    run_ok(str(files["small"]), "--steps", "1", "--out", str(out),
           "--positions", str(files["starts"]), "--controller", "clairvoyant")  # fmt: skip
    assert len(summary(out)["controllers"]["clairvoyant"]["final_positions"]) == 3
    assert load_scenario(out / "scenario.toml").robots.count == 3


def test_default_scenario_is_the_papers(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    run_ok("--steps", "1", "--out", str(out))
    data = summary(out)
    assert data["scenario"] == "paper"
    assert list(data["controllers"]) == list(BASELINE_NAMES)
    for c in data["controllers"].values():
        pos = np.asarray(c["final_positions"])
        assert pos.shape == (32, 2)
        assert np.all((pos >= 0) & (pos <= 1024.0))
        assert pos.max() > 256.0  # spread over the big world, not a small one
        assert len(c["normalized_cost"]) == 2
    assert load_scenario(out / "scenario.toml") == Scenario().replace(**{"run.steps": 1})


# --------------------------------------------------------------------------- bad input


def _bad_inputs(d: Path) -> dict[str, tuple[list[str], list[str]]]:
    """name -> (extra run arguments, fragments the error line must contain)."""
    typo = write(d / "typo.toml", "[robots]\ncout = 3\n")
    broken = write(d / "broken.toml", "[world\n")
    malformed = write(d / "malformed.csv", "1,2\n3,4,5\n")
    not_numbers = write(d / "words.csv", "x,y\n1,2\nabc,4\n")
    empty = write(d / "empty.csv", "# nothing\n")
    outside = write(d / "outside.csv", "10,10\n500,30\n")
    outside_grid = write(d / "outside_grid.csv", "10,10\n100,10\n")  # inside 128 m, not the grid
    negative = d / "negative.npy"
    np.save(negative, -np.ones((8, 8)))
    np.save(d / "zero.npy", np.zeros((8, 8)))
    np.save(d / "huge.npy", np.full((8, 8), 1e306))
    outside_features = write(d / "far.json", '[{"mean": [5000, 5000], "sigma": 10, "scale": 5}]')
    far = write(d / "far.toml", SMALL_TOML.replace("num_features = 4", f"features_file = "
                                                   f"'{outside_features}'"))  # fmt: skip
    two = write(d / "two.csv", "10,10\n20,20\n")
    count = write(d / "count.toml", SMALL_TOML.replace("count = 6", f"count = 6\npositions_file"
                                                       f" = '{two}'"))  # fmt: skip
    nested = write(d / "nested.json", "[" * 100_000 + "]" * 100_000)
    deep = write(d / "deep.toml", SMALL_TOML.replace("num_features = 4", f"features_file = "
                                                     f"'{nested}'"))  # fmt: skip
    long_name = d / "long.toml"  # written once: 50 MB
    if not long_name.exists():
        write(long_name, SMALL_TOML.replace('"small"', '"' + "x" * 50_000_000 + '"'))
    small = str(d / "small.toml")
    return {
        "positions_file of another count": (
            [str(count)],
            ["two.csv", "has 2 positions", "robots.count = 6"],
        ),
        "deeply nested features file": ([str(deep)], ["nested.json", "nested too deeply"]),
        "50 MB name": ([str(long_name)], ["long.toml", "name"]),
        "unknown controller": (
            [small, "--controller", "clairvoyent"],
            ["clairvoyent", "clairvoyant"],
        ),
        "typo key": ([str(typo)], [str(typo), "robots.cout", "robots.count"]),
        "invalid toml": ([str(broken)], [str(broken), "TOML"]),
        "missing scenario": ([str(d / "nope.toml")], ["nope.toml", "not found"]),
        "missing idf": ([small, "--idf", str(d / "nope.npy")], ["nope.npy", "not found"]),
        "negative idf": ([small, "--idf", str(negative)], ["negative.npy", "negative"]),
        "malformed positions": (
            [small, "--positions", str(malformed)],
            ["malformed.csv", "line 2"],
        ),
        "non-numeric positions": (
            [small, "--positions", str(not_numbers)],
            ["words.csv", "'abc'", "not a number"],
        ),
        "empty positions": ([small, "--positions", str(empty)], ["empty.csv", "no positions"]),
        "positions outside": ([small, "--positions", str(outside)], ["outside.csv", "outside"]),
        "positions outside the grid": (
            [small, "--idf", str(d / "grid.npy"), "--positions", str(outside_grid)],
            ["outside_grid.csv", "outside", "48"],
        ),
        "negative steps": ([small, "--steps", "-1"], ["run.steps", "-1"]),
        "no steps": ([small, "--steps", "0"], ["run.steps = 0", "[1,"]),
        "zero idf": ([small, "--idf", str(d / "zero.npy")], ["zero.npy", "zero everywhere"]),
        "overflowing idf": ([small, "--idf", str(d / "huge.npy")], ["huge.npy", "too large"]),
        "features outside": ([str(far)], ["far.json", "zero everywhere", "inside the world"]),
    }


BAD_NAMES = [
    "positions_file of another count",
    "deeply nested features file",
    "50 MB name",
    "unknown controller",
    "typo key",
    "invalid toml",
    "missing scenario",
    "missing idf",
    "negative idf",
    "malformed positions",
    "non-numeric positions",
    "empty positions",
    "positions outside",
    "positions outside the grid",
    "negative steps",
    "no steps",
    "zero idf",
    "overflowing idf",
    "features outside",
]


@pytest.mark.parametrize("case", BAD_NAMES)
def test_bad_input_exits_2_with_one_error_line(
    case: str, files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args, fragments = _bad_inputs(files["dir"])[case]
    out = tmp_path / "o"
    steps = [] if "--steps" in args else ["--steps", "1"]
    code = main(["run", *args, *steps, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("lpac-physics: error: "), err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert len(err) < 1000, err[:300]  # a 50 MB value is not echoed back
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert not (out / "summary.json").exists()


def test_ctrl_c_in_the_only_controller_keeps_its_steps(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Ctrl-C (here raised at the 8th step, as the signal handler would) during a run of one
    controller: exit 130 and the one line, and summary.json with the steps done, complete false."""
    from lpac_physics.sim.runner import Episode

    real, calls = Episode.step, []

    def step(self, commands):
        calls.append(1)
        if len(calls) == 8:
            raise KeyboardInterrupt
        return real(self, commands)

    monkeypatch.setattr(Episode, "step", step)
    out = tmp_path / "o"
    code = main(["run", str(files["small"]), "--controller", "clairvoyant", "--steps", "50",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 130 and capsys.readouterr().err == "lpac-physics: interrupted\n"
    data = summary(out)
    assert data["complete"] is False
    run = data["controllers"]["clairvoyant"]
    assert run["interrupted"] and len(run["normalized_cost"]) == 8  # steps 0-7 done


def test_run_never_overwrites_an_earlier_run_without_force(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    run_ok(str(files["small"]), "--steps", "2", "--out", str(out), "--controller", "clairvoyant")
    before = (out / "summary.json").read_bytes()
    capsys.readouterr()
    code = main(["run", str(files["small"]), "--steps", "3", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "earlier run" in err and "--force" in err and err.count("\n") == 1
    assert (out / "summary.json").read_bytes() == before  # nothing lost
    run_ok(str(files["small"]), "--steps", "3", "--out", str(out), "--force")
    assert summary(out)["steps"] == 3
    a_file = write(tmp_path / "file", "x")
    assert main(["run", str(files["small"]), "--steps", "1", "--out", str(a_file),
                 "--quiet"]) == 2  # fmt: skip
    assert "is a file; name a folder" in capsys.readouterr().err


def test_a_grid_that_would_not_fit_is_refused_from_its_header(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """A small .npz that would inflate to 12.8 GB (a 40000 x 40000 header): refused with the
    estimate and the limit before its data is read; a grid wider than 65536 cells too."""
    import zipfile

    from lpac_physics import config

    monkeypatch.setattr(config, "memory_limit_bytes", lambda: 16 << 30)
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z, z.open("grid.npy", "w") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f8", "fortran_order": False, "shape": (40000, 40000)})
        f.write(bytes(8))
    long = tmp_path / "long.npy"
    np.save(long, np.ones((1, 70000)))
    for grid, says in ((bomb, "needs about 59.6 GiB"), (long, "1 x 70000 cells; at most 65536")):
        assert main(["run", str(files["small"]), "--idf", str(grid), "--steps", "1", "--out",
                     str(tmp_path / "o"), "--quiet"]) == 2  # fmt: skip
        err = capsys.readouterr().err
        assert str(grid) in err and says in err and err.count("\n") == 1, err


def test_the_viewer_without_its_package_is_one_line_with_the_install(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    monkeypatch.setitem(sys.modules, "meshcat", None)  # as if it were not installed
    code = main(["run", str(files["small"]), "--steps", "1", "--out", str(tmp_path / "o"),
                 "--viewer", "meshcat", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "needs the meshcat package: pip install" in err


def test_bad_input_cases_are_all_tested(files: dict[str, Path]) -> None:
    assert sorted(_bad_inputs(files["dir"])) == sorted(BAD_NAMES)


# --------------------------------------------------------------------------- bench and schema


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--json", "--repeats", "3"]) == 0
    text = capsys.readouterr().out.strip()
    assert "\n" not in text
    figures = json.loads(text)
    assert isinstance(figures, dict)
    keys = {
        "ms_cost",
        "ms_step_clairvoyant",
        "ms_step_centralized",
        "ms_step_decentralized",
        "ms_world_build",
    }
    assert keys <= set(figures)
    for key in keys:
        value = figures[key]
        assert isinstance(value, int | float) and not isinstance(value, bool), key
        assert math.isfinite(value) and value > 0, (key, value)


def test_schema_prints_every_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| key |")
    assert set(lines[1].replace("|", "").split()) == {"---"}
    rows = schema_rows()
    assert len(lines) == len(rows) + 2
    for line, (key, *_rest) in zip(lines[2:], rows, strict=True):
        assert line.startswith(f"| `{key}` |"), line
        assert line.endswith(" |")
        assert line.count(" | ") >= 4


# --------------------------------------------------------------------------- real process


def _command() -> list[str]:
    script = Path(sys.executable).parent / "lpac-physics"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "lpac_physics"]


def test_console_script_in_a_subprocess(
    files: dict[str, Path], small_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "sub"
    proc = subprocess.run(
        [
            *_command(),
            "run",
            str(files["small"]),
            "--steps",
            str(STEPS),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    for name in ("summary.json", "cost.csv", "cost.png", "scenario.toml"):
        assert (out / name).is_file(), name
    # deterministic across processes: the same curves as the in-process run
    assert curves(out) == curves(small_run)


FLOOD_SCHEMA = """
import sys
from lpac_physics import cli

def flood(args):
    for _ in range(200_000):  # far more than a pipe holds
        print("x" * 50)
    return 0

cli.cmd_schema = flood
sys.exit(cli.main(["schema"]))
"""


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """`lpac-physics ... | head`: exit 0 and no error or traceback once the pipe closes."""
    proc = subprocess.Popen([sys.executable, "-c", FLOOD_SCHEMA], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout is not None and proc.stdout.readline() == "x" * 50 + "\n"
    proc.stdout.close()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Broken pipe" not in err and "Traceback" not in err and "Exception" not in err, err


# --------------------------------------------------------------------------- the live viewer


def test_run_with_the_viewer_says_how_many_frames_it_drew(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``run --viewer meshcat`` without a terminal: the viewer's address, then, once the run
    is done and the view closed, how many frames it drew and the loop time the view cost as
    it measured it (no page open: none on the CPU)."""
    args = ["run", str(files["small"]), "--steps", "200", "--controller", "centralized-cvt",
            "--out", str(tmp_path / "o"), "--viewer", "meshcat"]  # fmt: skip
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("viewer: open http://127.0.0.1:") for line in lines)
    drawn = [line for line in lines if line.startswith("viewer: ") and "drawn live" in line]
    assert len(drawn) == 1 and int(drawn[0].split()[1]) >= 2  # the first and last steps'
    assert "CPU" not in drawn[0], drawn[0]
    # with no page open, frames come at most once a second: a short run may have no frame in
    # its loop to measure, only the observer's own time
    both = re.search(r"costing the run's loop (-?\d+\.\d) % of its time \(measured: "
                     r"(-?\d+\.\d) % its frames, (\d+\.\d) % copying", drawn[0])
    copying_only = re.search(r"costing the run's loop (\d+\.\d) % of its time copying its "
                             r"state \(measured; its frames' cost was not\)", drawn[0])
    assert (both is None) != (copying_only is None), drawn[0]
    if both is not None:
        total, frames, copying = (float(v) for v in both.groups())
        # a share printed to 0.1 %: on a loaded machine the copies' share rounds to 0.0
        assert 0 <= copying < 20 and abs(total - frames - copying) <= 0.11, drawn[0]
    else:
        assert 0 <= float(copying_only.group(1)) < 20, drawn[0]


def test_the_viewer_line_names_a_page_that_renders_on_the_cpu() -> None:
    from lpac_physics.viz.session import live_view_line

    assert live_view_line(1, 0) == "viewer: 1 frame drawn live"
    assert live_view_line(12, 0) == "viewer: 12 frames drawn live"
    assert live_view_line(12, 0, 0.0214) == (
        "viewer: 12 frames drawn live, costing the run's loop 2.1 % of its time (measured)")
    assert live_view_line(12, 0, 0.0214, 0.0093) == (
        "viewer: 12 frames drawn live, costing the run's loop 3.1 % of its time (measured: "
        "2.1 % its frames, 0.9 % copying the run's state)")
    assert live_view_line(1, 0, None, 0.0093) == (
        "viewer: 1 frame drawn live, costing the run's loop 0.9 % of its time copying its "
        "state (measured; its frames' cost was not)")
    cpu = live_view_line(12, 12)
    assert cpu.startswith("viewer: 12 frames drawn live; the page renders WebGL on the CPU")
    assert "chrt --idle 0" in cpu


def test_every_option_with_a_default_shows_it_in_its_help():
    import argparse

    from lpac_physics.cli import _no_default, build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    checked = 0
    for name, sub in commands.choices.items():
        text = " ".join(sub.format_help().split())
        for action in sub._actions:
            if not action.option_strings or _no_default(action.default):
                continue  # 0 is a default to show
            if action.help == argparse.SUPPRESS:
                continue
            checked += 1
            assert "default" in " ".join((action.help or "").split()) or (
                f"(default: {action.default})" in text
            ), f"{name} {action.option_strings[0]} hides its default {action.default!r}"
    assert checked > 20
