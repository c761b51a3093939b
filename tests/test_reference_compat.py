"""``control.reference_compat``: the three CVTs as the paper's reference implementation, on its
four exported instances (tests/data/instance_seed*, README), and the rules it is made of."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from golden import REFERENCE_INSTANCES

from lpac_physics.cli import main
from lpac_physics.config import ConfigError, Scenario, load_scenario
from lpac_physics.control.control_law import REFERENCE_HISTORY_SIZE, GoalSeekingLaw
from lpac_physics.coverage.polygon import box_polygon, vertex_mean, voronoi_polygon
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.field import ImportanceField

NAMES = {
    "clairvoyant": "ClairvoyantCVT",
    "centralized-cvt": "CentralizedCVT",
    "decentralized-cvt": "DecentralizedCVT",
}
COMPAT = Scenario().replace(**{"control.reference_compat": True})


@pytest.fixture(scope="module", params=REFERENCE_INSTANCES, ids=lambda p: p.name)
def instance(request):
    folder = request.param
    field = ImportanceField(np.load(folder / "world_map.npz")["world_map"])
    return folder, field, np.loadtxt(folder / "instance.pos")


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_compat_curve_matches_the_reference_at_every_step(instance, name):
    folder, field, starts = instance
    ref = np.loadtxt(folder / f"curve_{NAMES[name]}.csv")
    got = run_controller(make_controller(name, COMPAT, field), COMPAT, field, starts, 900)
    assert got.normalized_cost.shape == ref.shape == (901,)
    # measured: 5e-9 (the curve files' precision) everywhere but D-CVT on seed 0, 3.3e-5; the
    # issue's bounds are 1e-3 for Clairvoyant and 0.05 (final 0.02) for C-CVT and D-CVT
    assert np.abs(got.normalized_cost - ref).max() < 1e-4


@pytest.mark.slow
def test_textbook_and_reference_part_on_seed_201():
    folder = next(p for p in REFERENCE_INSTANCES if p.name == "instance_seed201")
    field = ImportanceField(np.load(folder / "world_map.npz")["world_map"])
    starts = np.loadtxt(folder / "instance.pos")
    ref = np.loadtxt(folder / "curve_CentralizedCVT.csv")
    textbook = make_controller("centralized-cvt", Scenario(), field)
    got = run_controller(textbook, Scenario(), field, starts, 900).normalized_cost
    # the default is the textbook law (area centroid of an empty cell): 0.6466 against 0.7177
    assert got[-1] < ref[-1] - 0.05


def test_cell_of_two_sites_is_half_the_box():
    box = box_polygon(0.0, 0.0, 10.0, 4.0)
    cell = voronoi_polygon(np.array([2.0, 1.0]), np.array([[8.0, 1.0]]), box)
    assert sorted(map(tuple, cell.round(12))) == [(0, 0), (0, 4), (5, 0), (5, 4)]
    np.testing.assert_allclose(vertex_mean(cell), [2.5, 2.0])


def test_vertex_mean_is_not_the_area_centroid():
    # the corner cell is a kite: its vertex mean (1.742, 1.742) lies off its area centroid
    # (1.689, 1.689)
    box = box_polygon(0.0, 0.0, 10.0, 10.0)
    cell = voronoi_polygon(np.array([1.0, 1.0]), np.array([[6.0, 2.0], [2.0, 6.0]]), box)
    assert len(cell) == 4
    x, y = cell[:, 0], cell[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    centroid = [((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]
    centroid = np.array(centroid) / (6 * area)
    assert area > 0  # counter-clockwise
    np.testing.assert_allclose(centroid, [1.68888889, 1.68888889], atol=1e-6)
    np.testing.assert_allclose(vertex_mean(cell), [1.74166667, 1.74166667], atol=1e-6)


def test_polygon_equals_the_nearest_site_region_on_a_fine_grid():
    rng = np.random.default_rng(3)
    sites = rng.uniform(0, 50, (9, 2))
    box = box_polygon(0.0, 0.0, 50.0, 50.0)
    g = (np.arange(500) + 0.5) / 10
    points = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    owner = np.argmin(((points[:, None] - sites[None]) ** 2).sum(axis=2), axis=1)
    for k in range(len(sites)):
        cell = voronoi_polygon(sites[k], np.delete(sites, k, axis=0), box)
        x, y = cell[:, 0], cell[:, 1]
        area = (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() / 2
        # the polygon's area against the grid's count of points nearest to site k
        assert area == pytest.approx((owner == k).sum() / 100, rel=0.02)


def test_site_on_another_site_imposes_nothing():
    box = box_polygon(0.0, 0.0, 4.0, 4.0)
    cell = voronoi_polygon(np.array([1.0, 1.0]), np.array([[1.0, 1.0]]), box)
    np.testing.assert_allclose(vertex_mean(cell), [2.0, 2.0])


def _first_frozen(law: GoalSeekingLaw, stop_step: int, steps: int = 80) -> int:
    """A robot that moves 1 m a step until ``stop_step`` and rests there: the first step at
    which the law freezes it."""
    for t in range(steps):
        p = np.array([[float(min(t, stop_step)), 0.0]])
        if law.frozen(p)[0]:
            return t
    raise AssertionError("never froze")


def test_reference_history_freezes_as_the_reference_does():
    assert REFERENCE_HISTORY_SIZE == 40
    # before the list is full both record every step: frozen at the third equal position
    assert _first_frozen(GoalSeekingLaw(5.0, 0.2), 20) == 22
    assert _first_frozen(GoalSeekingLaw(5.0, 0.2, reference_history=True), 20) == 22
    # full: the reference records only odd steps from 41 on (an even step drops the oldest
    # entry instead), so the third equal entry is p_55: positions 51, 53, 55
    assert _first_frozen(GoalSeekingLaw(5.0, 0.2), 50) == 52
    assert _first_frozen(GoalSeekingLaw(5.0, 0.2, reference_history=True), 50) == 55


def test_reference_history_needs_exact_positions():
    with pytest.raises(ValueError, match="exact positions"):
        GoalSeekingLaw(5.0, 0.2, position_noise_m=1.0, reference_history=True)


@pytest.mark.parametrize("backend", ["mujoco", "kinematic-gps"])
def test_compat_refuses_a_backend_without_exact_positions(backend):
    with pytest.raises(ConfigError, match=r"reference_compat needs run\.backend"):
        Scenario().replace(**{"control.reference_compat": True, "run.backend": backend})


def test_cli_refuses_compat_on_mujoco_in_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "lpac_physics.cli", "run", "--reference-compat",
         "--backend", "mujoco", "--steps", "2", "--out", str(tmp_path / "out")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "reference_compat needs run.backend" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_compat_controllers_say_so_in_their_repr():
    field = ImportanceField(np.ones((64, 64)))
    for name in NAMES:
        text = repr(make_controller(name, COMPAT, field))
        assert "reference_compat=True" in text and "reference_history=True" in text
        assert "reference_compat=True" not in repr(make_controller(name, Scenario(), field))


SMALL = """\
[world]
size_m = 96.0
num_features = 3

[robots]
count = 5

[sensor]
fov_m = 16.0

[comm]
range_m = 40.0

[control]
local_window_m = 48.0
"""


@pytest.mark.parametrize("command", ["run", "eval"])
def test_flag_reaches_the_saved_scenario(tmp_path, command):
    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL, encoding="utf-8")
    out = tmp_path / "out"
    extra = ["--worlds", "2", "--workers", "1"] if command == "eval" else []
    args = [command, str(scenario), "--reference-compat", "--steps", "4", "--quiet",
            "--controller", "centralized-cvt", "--out", str(out), *extra]  # fmt: skip
    assert main(args) == 0
    saved = load_scenario(out / "scenario.toml")
    assert saved.control.reference_compat


def test_reference_instance_scenario_reads_the_test_data():
    root = Path(__file__).resolve().parents[1]
    s = load_scenario(root / "scenarios" / "reference-instance.toml")
    assert s.control.reference_compat and s.robots.count == 32
    assert Path(s.world.idf_file) == REFERENCE_INSTANCES[0] / "world_map.npz"
