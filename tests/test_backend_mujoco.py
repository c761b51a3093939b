"""The MuJoCo backend in the run loop: configuration ([physics], run.backend, rate checks), the
backend interface, the agreement with the kinematic world, every controller through the command
line, events and collisions in summary.json, determinism."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from lpac_physics.cli import main
from lpac_physics.config import (
    BASELINE_NAMES,
    ConfigError,
    PhysicsSection,
    Scenario,
    from_dict,
    load_scenario,
    physics_config,
)
from lpac_physics.control.backend import Backend
from lpac_physics.coverage.voronoi import voronoi_cells
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.scene import build_swarm_spec
from lpac_physics.physics.swarm import MujocoSwarm
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.sim.outputs import summary_table
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.swarms import make_backend
from lpac_physics.sim.worlds import (
    build_field,
    initial_positions,
    physics_rng,
    scenario_rngs,
)

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))

# 4 drones on a 128 m world; the camera sees 32 m x 32 m at the 20 m cruise altitude
SMALL_TOML = """\
name = "small-mujoco"
seed = 1

[world]
size_m = 128.0
num_features = 4

[robots]
count = 4

[sensor]
fov_m = 32.0

[comm]
range_m = 200.0

[control]
local_window_m = 64.0

[run]
steps = 8
backend = "mujoco"
"""
NEW_FIELDS = ("backend", "real_time_factor", "collisions", "events")


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


def world_of(scenario: Scenario):
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    return field, initial_positions(scenario, field, robots_rng)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("scenario") / "small.toml", SMALL_TOML)


# --------------------------------------------------------------------------- configuration


def test_physics_defaults_are_the_physics_layers_own():
    # one source: the [physics] defaults build exactly PhysicsConfig() (camera included: the
    # paper's 64 m square at the 20 m cruise altitude)
    scenario = Scenario().replace(**{"run.backend": "mujoco"})
    assert physics_config(scenario) == PhysicsConfig()
    assert Scenario().run.backend == "kinematic"


def test_physics_keys_reach_the_physics_config():
    scenario = from_dict({
        "seed": 9, "sensor": {"fov_m": 48.0},
        "physics": {"cruise_altitude_m": 15.0, "gps_noise_sigma_m": 10.0, "gps_rate_hz": 5.0,
                    "gps_dropout_probability": 0.1, "dt_s": 0.001, "lowlevel_rate_hz": 500.0},
        "run": {"backend": "mujoco"},
    })  # fmt: skip
    config = physics_config(scenario)
    assert config.cruise_altitude_m == 15.0 and config.physics_dt_s == 0.001
    assert config.lowlevel_rate_hz == 500.0 and config.seed == 9
    assert config.gps.noise_sigma_m == 10.0 and config.gps.rate_hz == 5.0
    assert config.gps.dropout_probability == 0.1
    assert config.camera.half_fov_tan == pytest.approx(48.0 / (2 * 15.0))
    # untouched keys keep the physics layer's values
    assert config.gps.bias_sigma_m == PhysicsConfig().gps.bias_sigma_m
    assert config.vehicle == PhysicsConfig().vehicle


@pytest.mark.parametrize(
    ("physics", "control", "key", "fix"),
    [
        ({"lowlevel_rate_hz": 300.0}, {}, "physics.lowlevel_rate_hz",
         "e.g. physics.lowlevel_rate_hz = 250"),
        ({"gps_rate_hz": 7.0}, {}, "physics.gps_rate_hz", "e.g. physics.gps_rate_hz = 5"),
        ({}, {"dt_s": 0.25}, "control.dt_s", "e.g. physics.lowlevel_rate_hz = 100"),
        ({"dt_s": 0.003}, {}, "physics.dt_s", "pick a physics.dt_s that divides control.dt_s"),
    ],
)  # fmt: skip
def test_bad_rates_in_a_scenario_file_name_the_key_and_the_fix(
    tmp_path: Path, physics: dict, control: dict, key: str, fix: str
) -> None:
    lines = ['[run]\nbackend = "mujoco"\n[physics]']
    lines += [f"{k} = {v!r}" for k, v in physics.items()]
    lines += ["[control]"] + [f"{k} = {v!r}" for k, v in control.items()]
    path = write(tmp_path / "rates.toml", "\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    print(msg)
    assert str(path) in msg and key in msg and fix in msg


def test_rates_are_checked_only_for_the_mujoco_backend(tmp_path: Path, capsys) -> None:
    # a kinematic scenario whose control period fits no low-level rate stays valid; asking for
    # mujoco on it (here from the command line) is the error
    path = write(tmp_path / "k.toml", "[control]\ndt_s = 0.25\n[robots]\ncount = 2\n")
    assert load_scenario(path).control.dt_s == 0.25
    code = main(["run", str(path), "--steps", "1", "--backend", "mujoco", "--quiet",
                 "--out", str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "control.dt_s = 0.25" in err and "physics.lowlevel_rate_hz = 100" in err


@pytest.mark.parametrize(
    ("physics", "fragments"),
    [
        ({"cruise_altitude_m": 0.5}, ["physics.cruise_altitude_m", "physics.min_altitude_m"]),
        ({"cruise_altitude_m": 40.0}, ["physics.cruise_altitude_m", "physics.camera_max_depth_m"]),
        ({"gps_dropout_probability": 1.0}, ["physics.gps_dropout_probability", "0.99"]),
        ({"gps_noise": 5.0}, ["'physics.gps_noise'", "'physics.gps_noise_sigma_m'"]),
    ],
)
def test_bad_physics_values_name_their_keys(physics: dict, fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        from_dict({"physics": physics, "run": {"backend": "mujoco"}})
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_unknown_backend_suggests_the_closest() -> None:
    with pytest.raises(ConfigError, match="did you mean 'mujoco'"):
        from_dict({"run": {"backend": "mujuco"}})


def test_every_physics_key_says_which_backends_read_it() -> None:
    """The GPS keys and camera_mapped_at serve kinematic-gps too; the rest only MuJoCo."""
    both = {"camera_mapped_at"} | {f.name for f in dataclasses.fields(PhysicsSection)
                                   if f.name.startswith("gps_")}  # fmt: skip
    for f in dataclasses.fields(PhysicsSection):
        prefix = "mujoco, kinematic-gps: " if f.name in both else "mujoco: "
        assert f.metadata["doc"].startswith(prefix), f.name


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_scenario_loads(path: Path) -> None:
    scenario = load_scenario(path)
    if scenario.run.backend == "mujoco":
        physics_config(scenario)


def test_px4_demo_flies_on_mujoco_and_the_paper_stays_kinematic() -> None:
    demo = load_scenario(ROOT / "scenarios" / "px4-demo.toml")
    assert demo.run.backend == "mujoco"
    assert (demo.world.size_m, demo.robots.count, demo.world.num_features) == (250.0, 8, 8)
    assert demo.comm.range_m == 64.0
    assert load_scenario(ROOT / "scenarios" / "paper.toml").run.backend == "kinematic"


# --------------------------------------------------------------------------- backend interface


def test_both_backends_satisfy_the_backend_protocol() -> None:
    scenario = Scenario().replace(**{"world.size_m": 128.0, "robots.count": 3})
    field, starts = world_of(scenario)
    kinematic = make_backend(scenario, field, starts)
    physics = make_backend(scenario.replace(**{"run.backend": "mujoco"}), field, starts)
    assert isinstance(kinematic, KinematicSwarm) and isinstance(physics, MujocoSwarm)
    for backend in (kinematic, physics):
        assert isinstance(backend, Backend)
        assert backend.active.tolist() == [True] * 3
        assert backend.collisions == 0 and backend.events == []
    kinematic.takeoff()
    assert kinematic.time_s == 0.0
    physics.takeoff()
    assert physics.time_s > 5.0  # 20 m at <= 3 m/s
    np.testing.assert_allclose(physics.true_positions_m, starts, atol=0.1)


def test_physics_stream_leaves_the_world_and_robot_streams_alone() -> None:
    world, robots = scenario_rngs(7)
    two = np.random.SeedSequence(7).spawn(2)
    assert world.random() == np.random.default_rng(two[0]).random()
    assert robots.random() == np.random.default_rng(two[1]).random()
    gps = physics_rng(7).random(3)
    np.testing.assert_array_equal(gps, physics_rng(7).random(3))
    world, robots = scenario_rngs(7)
    assert not np.isin(gps, np.concatenate([world.random(3), robots.random(3)])).any()


def test_missing_assets_are_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"nope\.xml; pass the path .* reinstall"):
        build_swarm_spec(np.zeros((1, 2)), (10.0, 10.0), 0.002, 0.229,
                         quadrotor_xml=tmp_path / "nope.xml")  # fmt: skip


# --------------------------------------------------------------------------- agreement


def agreement(scenario: Scenario, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Clairvoyant's normalised cost curves on the kinematic and the physics backend, same world
    and starts, GPS without noise or bias."""
    runs = noise_free_runs(scenario, steps, ["clairvoyant"], body=False)
    return tuple(runs["clairvoyant", k][0].normalized_cost for k in ("kinematic", "mujoco"))


class RecordedSwarm(MujocoSwarm):
    """A MujocoSwarm that the run loop builds and the test can look at afterwards."""

    made: ClassVar[list[MujocoSwarm]] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        RecordedSwarm.made.append(self)


Runs = dict[tuple[str, str], tuple[Any, MujocoSwarm | None]]


def noise_free_runs(scenario: Scenario, steps: int, names: list[str], body: bool = True) -> Runs:
    """``names`` run on one world and starts on the kinematic backend, on MuJoCo with the
    default gimbal camera ("mujoco") and, with ``body``, on MuJoCo with the camera fixed to the
    airframe ("body"); GPS without noise or bias.
    (name, label) -> (ControllerResult, the MujocoSwarm it flew or None)."""
    import lpac_physics.physics.swarm as swarm_module

    scenario = scenario.replace(**{"physics.gps_noise_sigma_m": 0.0,
                                   "physics.gps_bias_sigma_m": 0.0})  # fmt: skip
    field, starts = world_of(scenario)
    kinds = [("kinematic", "kinematic", None, "gimbal"),
             ("mujoco", "mujoco", RecordedSwarm, "gimbal")]  # fmt: skip
    kinds += [("body", "mujoco", RecordedSwarm, "body")] if body else []
    runs: Runs = {}
    for name in names:
        for label, backend, cls, mount in kinds:
            s = scenario.replace(**{"run.backend": backend, "physics.camera_mount": mount})
            with pytest.MonkeyPatch.context() as mp:
                if cls is not None:
                    mp.setattr(swarm_module, "MujocoSwarm", cls)
                result = run_controller(make_controller(name, s, field), s, field, starts, steps)
            assert result.events == () and result.collisions == 0, (name, label)
            runs[name, label] = (result, RecordedSwarm.made.pop() if cls is not None else None)
    return runs


@pytest.fixture(scope="module")
def px4_runs() -> Runs:
    """Clairvoyant and C-CVT on the px4-demo world (250 m, 8 drones), 300 steps, noise-free GPS."""
    scenario = load_scenario(ROOT / "scenarios" / "px4-demo.toml")
    return noise_free_runs(scenario, 300, ["clairvoyant", "centralized-cvt"])


def report(kinematic: np.ndarray, physics: np.ndarray) -> float:
    rel = abs(physics[-1] / kinematic[-1] - 1.0)
    gap = np.abs(physics - kinematic).max()
    print(f"clairvoyant final cost: kinematic {kinematic[-1]:.5f}, mujoco {physics[-1]:.5f} "
          f"({100 * rel:.3f} % apart); largest gap along the curve {gap:.4f}")  # fmt: skip
    return rel


def test_clairvoyant_on_physics_ends_within_5_percent_of_kinematic(px4_runs: Runs) -> None:
    kinematic = px4_runs["clairvoyant", "kinematic"][0].normalized_cost
    physics = px4_runs["clairvoyant", "mujoco"][0].normalized_cost
    assert report(kinematic, physics) < 0.05


def test_drones_come_to_rest_and_sense_what_the_points_sense(px4_runs: Runs) -> None:
    # The drones stop at their goals (no circling), and along the way they fly over what the
    # kinematic points cover: with the gimbal camera the observed fraction is the kinematic one
    # (before the gimbal, a level camera monkeypatched in gave 0.886 against 0.879 at 300 and
    # 600 steps). The body-fixed camera sees more (0.972): tilted ~25 deg while the drones speed
    # up and brake, its frustum reaches up to the 30 m depth limit ahead of or behind the drone.
    # That is the camera, not the flight paths.
    # Each drone ends at its Voronoi centroid, as the points do, but not at the points' own
    # positions to the centimetre: both are Lloyd descents to nearby CVTs of the same cost
    # (0.481310 against 0.481314) on a flat valley of the cost, and which one is reached depends
    # on the paths (at most 0.24 m apart before sub-limit commands that follow each other were
    # flown as velocities, 0.82 m after).
    kinematic, gimbal, body = (px4_runs["clairvoyant", k][0] for k in ("kinematic", "mujoco",
                                                                       "body"))  # fmt: skip
    fractions = [r.observed_fraction[-1] for r in (kinematic, gimbal, body)]
    swarm = px4_runs["clairvoyant", "mujoco"][1]
    assert swarm.config.camera.mount == "gimbal"
    speed = np.linalg.norm(swarm.true_velocities_mps[:, :2], axis=1)
    late = gimbal.observed_fraction[-1] - gimbal.observed_fraction[-101]
    moved = np.linalg.norm(gimbal.final_positions_m - kinematic.final_positions_m, axis=1)
    field, _ = world_of(load_scenario(ROOT / "scenarios" / "px4-demo.toml"))
    cells = voronoi_cells(field, gimbal.final_positions_m)
    off_centroid = np.linalg.norm(cells.centroid_m - gimbal.final_positions_m, axis=1)
    print(f"clairvoyant observed fraction: kinematic {fractions[0]:.4f}, mujoco (gimbal) "
          f"{fractions[1]:.4f}, body-fixed camera {fractions[2]:.4f}; fastest drone at the end "
          f"{speed.max():.4f} m/s; observed in the last 100 steps {late:.5f}; final positions at "
          f"most {moved.max():.3f} m from the points' and {off_centroid.max():.4f} m from their "
          f"centroids")  # fmt: skip
    assert abs(fractions[1] / fractions[0] - 1.0) < 0.02
    assert fractions[2] > 1.05 * fractions[1]
    assert speed.max() < 0.05
    assert late == 0.0  # at rest: nothing new is seen
    assert off_centroid.max() < 0.01
    assert moved.max() < 1.0


def test_centralized_cvt_against_clairvoyant_on_mujoco(px4_runs: Runs) -> None:
    # In the kinematic world C-CVT ends ~15 % above Clairvoyant because its robots have sensed
    # only 70 % of the field; the gimbal camera's flights reproduce that. With the body-fixed
    # camera C-CVT has sensed ~98 % of the field, i.e. nearly what Clairvoyant knows, and both
    # are then Lloyd descents from the same starts that end in nearby local minima: C-CVT ended
    # 1.9 % below Clairvoyant there (noise-free GPS; 1.8 % below with the default GPS, 600
    # steps). Which of the two ends lower is not robust; that they end close is.
    cost = {k: r.normalized_cost[-1] for k, (r, _) in px4_runs.items()}
    seen = {k: r.observed_fraction[-1] for k, (r, _) in px4_runs.items()}
    for label in ("kinematic", "mujoco", "body"):
        c, k = cost["centralized-cvt", label], cost["clairvoyant", label]
        print(f"{label:9s} C-CVT {c:.4f} (observed {seen['centralized-cvt', label]:.3f}), "
              f"clairvoyant {k:.4f}")  # fmt: skip
    for label in ("kinematic", "mujoco"):
        assert cost["centralized-cvt", label] > 1.10 * cost["clairvoyant", label]
    assert seen["centralized-cvt", "body"] > 0.95
    assert abs(cost["centralized-cvt", "body"] / cost["clairvoyant", "body"] - 1.0) < 0.05


@pytest.mark.slow
def test_clairvoyant_agreement_at_the_paper_setting() -> None:
    kinematic, physics = agreement(Scenario(), 900)  # 1024 m, 32 drones, 900 steps
    assert report(kinematic, physics) < 0.05


# --------------------------------------------------------------------------- command line


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from lpac_physics.policy.model import LPAC
    from lpac_physics.policy.policy_file import Policy, save_policy

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("policy") / "fresh.pt"
    save_policy(Policy(LPAC()), path)
    return path


@pytest.fixture(scope="module")
def mujoco_run(
    small: Path, policy_file: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("mujoco_run") / "out"
    names = [*BASELINE_NAMES, f"lpac:{policy_file}"]
    args = ["run", str(small), "--backend", "mujoco", "--out", str(out), "--quiet"]
    for name in names:
        args += ["--controller", name]
    assert main(args) == 0
    return out, names


def test_every_controller_runs_unchanged_on_mujoco(mujoco_run: tuple[Path, list[str]]) -> None:
    out, names = mujoco_run
    data = summary(out)
    assert data["backend"] == "mujoco"
    assert list(data["controllers"]) == names
    for name, c in data["controllers"].items():
        assert len(c["normalized_cost"]) == 9, name
        assert all(math.isfinite(v) for v in c["normalized_cost"])
        assert c["backend"] == "mujoco"
        assert isinstance(c["real_time_factor"], float) and c["real_time_factor"] > 0, name
        assert c["collisions"] == 0 and c["events"] == []
        pos = np.asarray(c["final_positions"])
        assert pos.shape == (4, 2) and np.all((pos > 0) & (pos < 128.0))
    clairvoyant = data["controllers"]["clairvoyant"]["normalized_cost"]
    assert clairvoyant[-1] < 1.0
    assert load_scenario(out / "scenario.toml").run.backend == "mujoco"


def test_the_kinematic_summary_has_the_same_fields(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "k"
    assert main(["run", str(small), "--backend", "kinematic", "--out", str(out), "--quiet",
                 "--controller", "clairvoyant"]) == 0  # fmt: skip
    data = summary(out)
    c = data["controllers"]["clairvoyant"]
    assert data["backend"] == "kinematic" and c["backend"] == "kinematic"
    assert c["real_time_factor"] > 0 and c["collisions"] == 0 and c["events"] == []
    assert set(NEW_FIELDS) <= set(c)


def test_the_printed_table_has_rtf_and_collisions(small: Path, tmp_path: Path, capsys) -> None:
    assert main(["run", str(small), "--steps", "2", "--out", str(tmp_path / "o"),
                 "--controller", "decentralized-cvt"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    head, _, row = text.splitlines()[:3]
    assert "RTF" in head and "collisions" in head and "events" in head
    assert row.startswith("decentralized-cvt") and row.split()[-3].endswith("x")


def test_same_seed_same_summary_on_mujoco(
    small: Path, mujoco_run: tuple[Path, list[str]], tmp_path: Path
) -> None:
    def strip(data: dict) -> dict:
        for c in data["controllers"].values():
            del c["wall_time_s"], c["real_time_factor"]
        return data

    first, names = mujoco_run
    again = tmp_path / "again"
    args = ["run", str(small), "--out", str(again), "--quiet"]
    for name in names[:2]:
        args += ["--controller", name]
    assert main(args) == 0
    want = strip(summary(first))
    want["controllers"] = {n: want["controllers"][n] for n in names[:2]}
    assert strip(summary(again)) == want
    other = tmp_path / "seed2"
    assert main([*args[:3], str(other), "--quiet", "--controller", "clairvoyant",
                 "--seed", "2"]) == 0  # fmt: skip
    assert summary(other)["controllers"]["clairvoyant"]["final_positions"] != (
        want["controllers"]["clairvoyant"]["final_positions"]
    )


class FlipOnce(MujocoSwarm):
    """Turns drone 0 upside down during the 3rd control step."""

    def step(self, velocities_mps: np.ndarray) -> None:
        if self.steps == 2:
            self.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
        super().step(velocities_mps)


def test_a_flipped_drone_is_in_the_summary_and_the_run_goes_on(
    small: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    import lpac_physics.physics.swarm as swarm_module

    monkeypatch.setattr(swarm_module, "MujocoSwarm", FlipOnce)
    out = tmp_path / "flip"
    assert main(["run", str(small), "--out", str(out), "--steps", "30",
                 "--controller", "clairvoyant"]) == 0  # fmt: skip
    table = capsys.readouterr().out
    c = summary(out)["controllers"]["clairvoyant"]
    assert [(e["robot"], e["kind"], e["step"]) for e in c["events"]] == [(0, "flip", 2)]
    assert set(c["events"][0]) == {"step", "robot", "kind", "time_s", "position_m"}
    cost = np.array(c["normalized_cost"])
    print(f"cost around the flip {cost[:6].round(4).tolist()}, final {cost[-1]:.4f}")
    assert len(cost) == 31 and np.isfinite(cost).all()
    assert cost[3] > cost[2]  # the wreck no longer covers anything
    assert table.splitlines()[2].split()[-1] == "1"  # events column
    # the wreck stays where it flipped, the others flew on
    final = np.array(c["final_positions"])
    np.testing.assert_allclose(final[0], c["events"][0]["position_m"][:2])


def test_noisy_gps_near_the_edges_does_not_stop_the_controllers(small: Path, tmp_path: Path):
    # the paper's largest noise (20 m) puts fixes outside the world; controllers get them
    # clipped to the world, the cost stays on the true positions
    scenario = load_scenario(small).replace(**{"physics.gps_noise_sigma_m": 20.0})
    field, starts = world_of(scenario)
    for name in BASELINE_NAMES:
        result = run_controller(make_controller(name, scenario, field), scenario, field,
                                starts, 10)  # fmt: skip
        assert np.isfinite(result.normalized_cost).all() and result.events == (), name


def test_starts_too_close_for_standing_drones_are_one_error_line(
    small: Path, tmp_path: Path, capsys
) -> None:
    starts = write(tmp_path / "starts.csv", "10,10\n10.3,10\n60,60\n")
    code = main(["run", str(small), "--positions", str(starts), "--quiet", "--steps", "1",
                 "--out", str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "robots 0 and 1 start 0.300 m apart" in err and "spread the start positions" in err


def test_eval_accepts_the_backend(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    assert main(["eval", str(small), "--backend", "mujoco", "--worlds", "1", "--steps", "3",
                 "--workers", "1", "--controller", "clairvoyant", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    report_ = json.loads((out / "eval.json").read_text())
    assert len(report_["controllers"]["clairvoyant"]["mean_curve"]) == 4
    assert load_scenario(out / "scenario.toml").run.backend == "mujoco"


def test_summary_table_of_results_without_rtf() -> None:
    scenario = Scenario().replace(**{"world.size_m": 64.0, "robots.count": 2})
    field, starts = world_of(scenario)
    result = run_controller(make_controller("clairvoyant", scenario, field), scenario, field,
                            starts, 0)  # fmt: skip
    result = dataclasses.replace(result, real_time_factor=float("nan"))
    assert summary_table([result]).splitlines()[2].split()[-3] == "-"
