"""Robot failures (``[[faults]]``): stop, vanish, sensor on every backend, motor on MuJoCo."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_backend_mujoco import SMALL_TOML, world_of
from test_controllers import Recorder, small, small_world

from lpac_physics.config import ConfigError, FaultConfig, Scenario, from_dict, to_toml
from lpac_physics.mavlink.driver import OffboardDriver
from lpac_physics.mavlink.settings import FlyConfig
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller


def faults(*entries: tuple[int, int, str]) -> list[dict]:
    return [{"robot": r, "step": t, "kind": k} for r, t, k in entries]


def run(name: str, scenario: Scenario, starts=None, observers=()):
    field, default_starts = small_world(scenario)
    starts = default_starts if starts is None else starts
    return run_controller(make_controller(name, scenario, field), scenario, field, starts,
                          scenario.run.steps, observers=observers)  # fmt: skip


@pytest.mark.parametrize(
    ("entries", "words"),
    [
        (faults((6, 3, "stop")), r"faults\[0\].robot = 6: there are 6 robots, 0 .. 5"),
        (faults((1, 60, "stop")), r"faults\[0\].step = 60 is not within the run's 60 steps"),
        (faults((1, 3, "motor")), r'needs run.backend = "mujoco"'),
        (faults((1, 3, "stop"), (1, 9, "stop")), r'robot 1 already has a "stop" fault'),
        ([{"robot": 1, "kind": "stop"}], r"faults\[0\]: give step"),
        ([{"robot": 1, "step": 2, "kind": "fall"}], r"faults\[0\].kind = 'fall' is not known"),
        ([{"robot": -1, "step": 2, "kind": "stop"}], r"faults\[0\].robot = -1 is out of range"),
        ("stop", r"faults must be a list of tables"),
    ],
)
def test_bad_faults_name_the_entry_and_the_field(entries, words):
    with pytest.raises(ConfigError, match=words):
        small(faults=entries)


def test_faults_load_from_toml_and_save_back():
    s = small(faults=faults((2, 10, "vanish"), (0, 0, "sensor")))
    assert s.faults == (FaultConfig(2, 10, "vanish"), FaultConfig(0, 0, "sensor"))
    text = to_toml(s)
    assert text.count("[[faults]]") == 2
    import tomllib

    assert from_dict(tomllib.loads(text)) == s


def test_a_stopped_robot_holds_still_and_talks_to_nobody():
    s = small(faults=faults((2, 5, "stop")), **{"run.steps": 30})
    edges = []

    class Graphs(Recorder):
        def on_step(self, state) -> None:
            super().on_step(state)
            edges.append(state.observation.graph.edges())

    seen = Graphs()
    r = run("decentralized-cvt", s, observers=(seen,))
    positions = np.array(seen.positions)
    assert np.all(positions[5:, 2] == positions[5, 2])
    assert not np.all(positions[:6, 2] == positions[0, 2])  # it was moving before
    assert any((e == 2).any() for e in edges[:5])
    assert not any((e == 2).any() for e in edges[5:])
    assert r.faults == ({"robot": 2, "step": 5, "kind": "stop", "time_s": pytest.approx(1.0)},)


def test_a_vanished_robots_cells_go_to_the_others():
    """Two robots, one vanishing at step 0, fly as the other alone."""
    s2 = small(faults=faults((1, 0, "vanish")), **{"robots.count": 2, "run.steps": 40})
    s1 = small(**{"robots.count": 1, "run.steps": 40})
    field, starts = small_world(s2)
    for name in ("clairvoyant", "centralized-cvt"):
        two = run_controller(make_controller(name, s2, field), s2, field, starts, 40)
        one = run_controller(make_controller(name, s1, field), s1, field, starts[:1], 40)
        np.testing.assert_array_equal(two.final_positions_m[0], one.final_positions_m[0])
        np.testing.assert_allclose(two.normalized_cost, one.normalized_cost, rtol=1e-12)
        np.testing.assert_array_equal(two.final_positions_m[1], starts[1])


def test_a_robot_vanishing_mid_run_leaves_the_cost_and_the_others_move_into_its_place():
    seeing = {"run.steps": 60, "sensor.fov_m": 48.0}
    gone = run("centralized-cvt", small(faults=faults((3, 20, "vanish")), **seeing))
    kept = run("centralized-cvt", small(**seeing))
    np.testing.assert_array_equal(gone.normalized_cost[:20], kept.normalized_cost[:20])
    assert gone.normalized_cost[20] > kept.normalized_cost[20]  # one robot fewer covers
    assert gone.normalized_cost[-1] < gone.normalized_cost[20]  # and the others close the gap
    assert gone.faults[0]["kind"] == "vanish"


def test_a_failed_sensor_senses_nothing_but_the_robot_still_flies():
    s = small(faults=faults((1, 0, "sensor")), **{"run.steps": 20})
    field, starts = small_world(s)
    masks = []

    class Masks(Recorder):
        def on_step(self, state) -> None:
            super().on_step(state)
            masks.append(state.sensed.robots.dense(1).sum())

    seen = Masks()
    run_controller(make_controller("centralized-cvt", s, field), s, field, starts, 20,
                   observers=(seen,))  # fmt: skip
    assert masks == [0] * 21
    assert np.linalg.norm(seen.positions[-1][1] - seen.positions[0][1]) > 1.0


def test_a_fault_changes_nothing_before_its_step_and_runs_reproduce():
    s = small(faults=faults((0, 15, "stop"), (4, 25, "vanish")), **{"run.steps": 40})
    a, b = run("decentralized-cvt", s), run("decentralized-cvt", s)
    np.testing.assert_array_equal(a.normalized_cost, b.normalized_cost)
    clean = run("decentralized-cvt", small(**{"run.steps": 40}))
    np.testing.assert_array_equal(a.normalized_cost[:15], clean.normalized_cost[:15])
    assert [f["step"] for f in a.faults] == [15, 25]


def test_summary_json_says_which_robot_failed_when(tmp_path):
    from lpac_physics.cli import main

    toml = tmp_path / "s.toml"
    toml.write_text(
        'name = "faulty"\n[world]\nsize_m = 128.0\nnum_features = 4\n[robots]\ncount = 5\n'
        "[sensor]\nfov_m = 16.0\n[control]\nlocal_window_m = 64.0\n[run]\nsteps = 10\n"
        'controllers = ["centralized-cvt"]\n'
        '[[faults]]\nrobot = 4\nstep = 3\nkind = "vanish"\n'
    )
    assert main(["run", str(toml), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    entry = json.loads((tmp_path / "out" / "summary.json").read_text())["controllers"]
    assert entry["centralized-cvt"]["faults"] == [
        {"robot": 4, "step": 3, "kind": "vanish", "time_s": pytest.approx(0.6)}]
    assert "[[faults]]" in (tmp_path / "out" / "scenario.toml").read_text()


def test_flying_px4_vehicles_refuses_simulated_faults():
    s = small(faults=faults((0, 1, "stop")))
    field, _ = small_world(s)
    with pytest.raises(ConfigError, match="remove the \\[\\[faults\\]\\] entries to fly"):
        OffboardDriver(s, field, make_controller("centralized-cvt", s, field), FlyConfig(1))


# ------------------------------------------------------------------ MuJoCo
def mujoco(**changes) -> Scenario:
    import tomllib

    return from_dict(tomllib.loads(SMALL_TOML)).replace(**changes)


def test_a_drone_whose_motors_fail_falls_and_the_run_goes_on():
    s = mujoco(faults=faults((1, 2, "motor")), **{"run.steps": 15})
    field, starts = world_of(s)
    r = run_controller(make_controller("centralized-cvt", s, field), s, field, starts, 15)
    assert len(r.normalized_cost) == 16 and np.isfinite(r.normalized_cost).all()
    assert r.faults[0]["robot"] == 1 and r.faults[0]["kind"] == "motor"
    lost = [e for e in r.events if e["robot"] == 1]
    assert lost and lost[0]["kind"] in ("crash", "flip") and lost[0]["step"] >= 2
    assert not [e for e in r.events if e["robot"] != 1]


def test_a_vanished_drone_leaves_the_run_without_an_event():
    s = mujoco(faults=faults((0, 3, "vanish")), **{"run.steps": 8})
    field, starts = world_of(s)
    r = run_controller(make_controller("centralized-cvt", s, field), s, field, starts, 8)
    assert r.events == () and r.collisions == 0
    assert r.faults[0]["kind"] == "vanish"


def test_a_team_that_all_vanishes_runs_on_without_moving():
    s = small(faults=faults(*[(r, 4, "vanish") for r in range(6)]), **{"run.steps": 10})
    for name in ("clairvoyant", "centralized-cvt", "decentralized-cvt"):
        seen = Recorder()
        r = run(name, s, observers=(seen,))
        assert len(r.normalized_cost) == 11 and np.isfinite(r.normalized_cost).all()
        assert np.all(np.array(seen.positions[4:]) == seen.positions[4])
