"""Evaluation (``sim.evaluation``): statistics against the per-world runs, resume, settings,
outputs; the ``lpac`` / ``lpac:PATH`` controllers of the registry."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.config import Scenario
from lpac_physics.policy.lpac_controller import LPACController
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import Policy, PolicyFileError, save_policy
from lpac_physics.sim.eval_report import EvalReport, load_eval
from lpac_physics.sim.evaluation import (
    EvalTask,
    eval_table,
    evaluate,
    evaluate_world,
    paired_difference,
)
from lpac_physics.sim.experiment import run_scenario
from lpac_physics.sim.registry import SHIPPED_POLICY, make_controller
from lpac_physics.sim.worlds import world_seed

STEPS = 10
WORLDS = 2
SEED = 7
PNG = b"\x89PNG\r\n\x1a\n"
SMALL = LPACConfig(cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16, hops=2,
                   mlp_hidden=(8,))  # fmt: skip


def tiny(**changes) -> Scenario:
    # comm.range_m covers the whole 128 m world: the graph always has edges (an edgeless graph
    # crashes the LPAC controller, see test_cli_policy.py::test_lpac_runs_a_single_robot)
    base = {"world.size_m": 128.0, "robots.count": 4, "world.num_features": 3,
            "run.steps": STEPS, "comm.range_m": 192.0}  # fmt: skip
    base.update(changes)
    return Scenario().replace(**base)


pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("policy") / "p.pt"
    save_policy(Policy(LPAC(SMALL), window_cells=64, action_std=2.0), path)
    return path


@pytest.fixture(scope="module")
def scenario(policy_path: Path) -> Scenario:
    return tiny(**{"run.controllers": ("clairvoyant", "decentralized-cvt", f"lpac:{policy_path}")})


@pytest.fixture(scope="module")
def evaluated(
    scenario: Scenario, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, EvalReport]:
    root = tmp_path_factory.mktemp("eval") / "out"
    report = evaluate(root, scenario, WORLDS, SEED, progress=False)
    return root, report


def world_files(root: Path) -> list[dict]:
    return [
        json.loads((root / "worlds" / f"world-{w:06d}.json").read_text()) for w in range(WORLDS)
    ]


# --------------------------------------------------------------------------- eval.json
def test_eval_json_is_the_returned_report_with_every_controller(evaluated, scenario):
    root, report = evaluated
    on_disk = json.loads((root / "eval.json").read_text())
    assert on_disk == json.loads(json.dumps(report.to_json()))
    back = EvalReport.from_json(on_disk)
    assert back.to_json() == on_disk and back.title == report.title
    assert [c.name for c in report.controllers] == list(scenario.run.controllers)
    assert report.controller("clairvoyant").best_count_curve is None
    with pytest.raises(KeyError, match="no controller 'c-cvt'"):
        report.controller("c-cvt")
    assert list(on_disk["controllers"]) == list(scenario.run.controllers)
    assert on_disk["worlds"] == WORLDS and on_disk["steps"] == STEPS and on_disk["seed"] == SEED
    assert on_disk["world_seeds"] == [world_seed(SEED, w) for w in range(WORLDS)]
    for c in on_disk["controllers"].values():
        assert {"ratio_to_clairvoyant", "final_mean", "final_std", "mean_curve",
                "best_count_curve"} <= set(c)  # fmt: skip
        assert len(c["mean_curve"]) == STEPS + 1 and len(c["std_curve"]) == STEPS + 1
        assert c["mean_curve"][0] == 1.0
        assert len(c["final_per_world"]) == WORLDS


def test_statistics_follow_from_the_per_world_curves(evaluated, scenario):
    root, report = evaluated
    worlds = world_files(root)
    c = report.to_json()["controllers"]
    names = list(scenario.run.controllers)
    costs = {n: np.array([w["controllers"][n]["normalized_cost"] for w in worlds]) for n in names}
    expert_final = costs["clairvoyant"][:, -1].mean()
    for n in names:
        final = costs[n][:, -1]
        assert c[n]["final_per_world"] == pytest.approx(final.tolist())
        assert c[n]["final_mean"] == pytest.approx(np.mean(c[n]["final_per_world"]))
        assert c[n]["final_std"] == pytest.approx(np.std(c[n]["final_per_world"]))
        assert c[n]["ratio_to_clairvoyant"] == pytest.approx(final.mean() / expert_final)
        np.testing.assert_allclose(c[n]["mean_curve"], costs[n].mean(axis=0))
        np.testing.assert_allclose(c[n]["std_curve"], costs[n].std(axis=0))
    assert c["clairvoyant"]["ratio_to_clairvoyant"] == 1.0
    assert c["clairvoyant"]["best_count_curve"] is None
    rivals = [n for n in names if n != "clairvoyant"]
    counts = np.array([c[n]["best_count_curve"] for n in rivals])
    assert counts.shape == (len(rivals), STEPS + 1)
    assert (counts.sum(axis=0) >= WORLDS).all() and (counts <= WORLDS).all()
    # an independent count: worlds where the rival's cost is the lowest of the rivals at step t
    stack = np.stack([costs[n] for n in rivals])
    for k in range(len(rivals)):
        expected = (stack[k] <= stack.min(axis=0) + 1e-12).sum(axis=0)
        assert counts[k].tolist() == expected.tolist()
    # at step 0 everyone is at 1.0: every rival is best in every world
    assert counts[:, 0].tolist() == [WORLDS] * len(rivals)


def test_each_world_equals_a_run_of_the_scenario_with_its_seed(evaluated, scenario):
    root, _ = evaluated
    for w, data in enumerate(world_files(root)):
        assert data["world"] == w and data["seed"] == world_seed(SEED, w)
        results = run_scenario(scenario.replace(seed=world_seed(SEED, w)))
        for r in results:
            np.testing.assert_allclose(
                data["controllers"][r.name]["normalized_cost"], r.normalized_cost, rtol=1e-12
            )
            np.testing.assert_allclose(
                data["controllers"][r.name]["observed_fraction"], r.observed_fraction, rtol=1e-12
            )
    # the worlds differ
    a, b = world_files(root)
    assert (
        a["controllers"]["clairvoyant"]["normalized_cost"]
        != b["controllers"]["clairvoyant"]["normalized_cost"]
    )


def test_outputs_are_written(evaluated, scenario):
    """``evaluate`` writes the data; the figures are the caller's (the CLI's)."""
    from lpac_physics.viz.figures import write_eval_figures

    root, _ = evaluated
    assert not list(root.glob("*.png"))
    write_eval_figures(load_eval(root), root)
    for name in ("cost.png", "best_count.png", "observed.png"):
        assert (root / name).read_bytes()[:8] == PNG, name
    lines = (root / "eval.csv").read_text().splitlines()
    assert len(lines) == STEPS + 2
    assert lines[0].split(",")[:3] == ["step", "clairvoyant_mean", "clairvoyant_std"]
    assert (root / "settings.json").is_file() and (root / "scenario.toml").is_file()
    assert not list(root.rglob("*.tmp"))


def test_eval_table_lists_every_controller(evaluated):
    _, report = evaluated
    table = eval_table(report)
    lines = table.splitlines()
    assert len(lines) == 2 + len(report.controllers)
    row = next(line for line in lines if line.startswith("clairvoyant"))
    assert "1.000" in row and row.rstrip().endswith("-")  # no best count for the expert
    d = report.controller("decentralized-cvt")
    row = next(line for line in lines if line.startswith("decentralized-cvt"))
    assert f"{d.ratio_to_clairvoyant:.3f}" in row
    assert row.split()[-1] == str(int(d.best_count_curve[-1]))


# --------------------------------------------------------------------------- paired
def test_paired_statistics_against_a_plain_computation():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0.6, 0.1, 40), rng.normal(0.65, 0.1, 40)
    p = paired_difference(a, b, "b")
    d = a - b
    assert p.against == "b" and p.worlds == 40 and p.per_world == pytest.approx(d.tolist())
    assert p.mean == pytest.approx(d.mean())
    se = np.sqrt(((d - d.mean()) ** 2).sum() / 39 / 40)
    assert p.standard_error == pytest.approx(se)
    assert p.upper_95 == pytest.approx(d.mean() + 1.6848751 * se, rel=1e-6)  # t(0.95, 39)
    assert p.wins == int((a < b).sum())
    one = paired_difference(a[:1], b[:1], "b")
    assert one.standard_error is None and one.upper_95 is None and one.worlds == 1


def test_the_95_bound_covers_the_true_mean_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    below = [paired_difference(rng.normal(0.3, 1.0, 12), np.zeros(12), "z").upper_95 >= 0.3
             for _ in range(2000)]  # fmt: skip
    assert 0.935 <= np.mean(below) <= 0.965


def test_eval_paired_against_adds_the_differences(scenario: Scenario, evaluated, tmp_path: Path):
    root, plain = evaluated
    shutil.copytree(root, tmp_path / "again")
    report = evaluate(tmp_path / "again", scenario, WORLDS, SEED, progress=False,
                      paired_against="decentralized-cvt")  # fmt: skip
    assert report.controller("decentralized-cvt").paired is None
    assert "paired" not in report.to_json()["controllers"]["decentralized-cvt"]
    stored = json.loads((tmp_path / "again" / "eval.json").read_text())
    for name in ("clairvoyant", scenario.run.controllers[2]):
        p = report.controller(name).paired
        assert p is not None and stored["controllers"][name]["paired"] == dataclasses.asdict(p)
        own = plain.controller(name).final_per_world
        ref = plain.controller("decentralized-cvt").final_per_world
        assert p.per_world == pytest.approx((own - ref).tolist())
        assert p.against == "decentralized-cvt" and p.wins == int((own < ref).sum())
    table = eval_table(report).splitlines()
    i = table.index("final cost minus decentralized-cvt's, world by world:")
    row = next(line for line in table[i:] if line.startswith("clairvoyant"))
    c = report.controller("clairvoyant").paired
    assert f"{c.mean:+.4f}" in row and row.endswith(f"{c.wins}/{WORLDS}")
    with pytest.raises(ValueError, match="--paired-against c-cvt is not one of the controllers"):
        evaluate(tmp_path / "x", scenario, WORLDS, SEED, progress=False, paired_against="c-cvt")


# --------------------------------------------------------------------------- resume / settings
def test_resume_recomputes_only_a_deleted_world_identically(
    evaluated, scenario, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    root, report = evaluated
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    kept = json.loads((copy / "worlds" / "world-000000.json").read_text())
    (copy / "worlds" / "world-000001.json").unlink()
    import lpac_physics.sim.evaluation as evaluation

    done = []
    real = evaluation.evaluate_world
    monkeypatch.setattr(
        evaluation, "evaluate_world", lambda task: done.append(task.index) or real(task)
    )
    again = evaluate(copy, scenario, WORLDS, SEED, progress=False)
    assert done == [1]
    assert again.to_json()["controllers"] == report.to_json()["controllers"]
    assert json.loads((copy / "worlds" / "world-000000.json").read_text()) == kept
    new = json.loads((copy / "worlds" / "world-000001.json").read_text())
    old = json.loads((root / "worlds" / "world-000001.json").read_text())
    for n in scenario.run.controllers:
        assert new["controllers"][n]["normalized_cost"] == old["controllers"][n]["normalized_cost"]


def test_a_nan_is_written_as_null_and_read_back_as_nan(evaluated, scenario, tmp_path: Path):
    """Strict JSON has no NaN: a world whose curve holds one is written with null there, and
    the eval resumed from that file reports NaN for it and valid JSON again."""
    root, _ = evaluated
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    path = copy / "worlds" / "world-000000.json"
    world = json.loads(path.read_text())
    name = scenario.run.controllers[0]
    world["controllers"][name]["normalized_cost"][-1] = None
    path.write_text(json.dumps(world))
    (copy / "eval.json").unlink()
    again = evaluate(copy, scenario, WORLDS, SEED, progress=False, paired_against=name)
    stats = next(c for c in again.controllers if c.name == name)
    assert np.isnan(stats.final_mean) and np.isnan(stats.mean_curve[-1])
    text = (copy / "eval.json").read_text()
    assert "NaN" not in text and "null" in text
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in eval.json"))
    assert np.isnan(load_eval(copy).controllers[0].final_mean)


@pytest.mark.parametrize(
    "change", [{"seed": SEED + 1}, {"steps": STEPS - 1}], ids=["seed", "steps"]
)
def test_other_settings_in_the_same_folder_raise(evaluated, scenario, tmp_path: Path, change):
    root, _ = evaluated
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    s = scenario.replace(**{"run.steps": change["steps"]}) if "steps" in change else scenario
    with pytest.raises(ValueError, match="other settings"):
        evaluate(copy, s, WORLDS, change.get("seed", SEED), progress=False)


def test_a_folder_grows_and_shrinks_with_the_number_of_worlds(
    evaluated, scenario, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """World w is the same world for any --worlds: a quick look grows into the full run."""
    _, report = evaluated
    import lpac_physics.sim.evaluation as evaluation

    done = []
    real = evaluation.evaluate_world
    monkeypatch.setattr(
        evaluation, "evaluate_world", lambda task: done.append(task.index) or real(task)
    )
    small = evaluate(tmp_path / "grown", scenario, WORLDS - 1, SEED, progress=False)
    assert done == list(range(WORLDS - 1)) and small.worlds == WORLDS - 1
    grown = evaluate(tmp_path / "grown", scenario, WORLDS, SEED, progress=False)
    assert done == list(range(WORLDS))  # only the new world ran
    assert grown.to_json()["controllers"] == report.to_json()["controllers"]
    assert json.loads((tmp_path / "grown" / "settings.json").read_text())["worlds"] == WORLDS
    shrunk = evaluate(tmp_path / "grown", scenario, 1, SEED, progress=False)
    assert done == list(range(WORLDS)) and shrunk.worlds == 1  # nothing ran, nothing removed
    assert len(list((tmp_path / "grown" / "worlds").glob("world-*.json"))) == WORLDS


def test_zero_worlds_is_refused(tmp_path: Path):
    with pytest.raises(ValueError, match="--worlds must be >= 1"):
        evaluate(tmp_path / "e", tiny(), 0, 0, progress=False)


def test_without_clairvoyant_ratios_are_null(tmp_path: Path):
    s = tiny(**{"run.controllers": ("centralized-cvt", "decentralized-cvt"), "run.steps": 4})
    report = evaluate(tmp_path / "e", s, 1, 0, progress=False)
    for c in report.controllers:
        assert c.ratio_to_clairvoyant is None
        assert c.best_count_curve is not None and c.best_count_curve.sum() >= 1


def test_only_clairvoyant_has_no_best_count_plot(tmp_path: Path):
    from lpac_physics.viz.figures import write_eval_figures

    report = evaluate(tmp_path / "e", tiny(**{"run.controllers": ("clairvoyant",), "run.steps": 3}),
                      1, 0, progress=False)  # fmt: skip
    assert report.controller("clairvoyant").best_count_curve is None
    write_eval_figures(report, tmp_path / "e")
    assert (tmp_path / "e" / "cost.png").is_file()
    assert not (tmp_path / "e" / "best_count.png").exists()


# --------------------------------------------------------------------------- lpac controllers
def test_make_controller_lpac_path(policy_path: Path, scenario: Scenario):
    from lpac_physics.world.field import ImportanceField

    field = ImportanceField(np.ones((128, 128)))
    c = make_controller(f"lpac:{policy_path}", scenario, field)
    assert isinstance(c, LPACController)
    assert c.name == f"lpac:{policy_path}"
    assert c.comm_range_m == 192.0 and c.max_speed_mps == scenario.control.max_speed_mps
    assert c.policy.window_cells == 64 and c.policy.action_std == (2.0, 2.0)


def test_make_controller_lpac_errors(tmp_path: Path, scenario: Scenario):
    from lpac_physics.world.field import ImportanceField

    field = ImportanceField(np.ones((128, 128)))
    with pytest.raises(FileNotFoundError, match=r"missing\.pt"):
        make_controller(f"lpac:{tmp_path / 'missing.pt'}", scenario, field)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    with pytest.raises(PolicyFileError, match=r"bad\.pt"):
        make_controller(f"lpac:{bad}", scenario, field)
    with pytest.raises(ValueError, match="unknown controller 'lpca'"):
        make_controller("lpca", scenario, field)
    if not SHIPPED_POLICY.is_file():
        with pytest.raises(FileNotFoundError, match="shipped policy is missing"):
            make_controller("lpac", scenario, field)


def test_lpac_flies_the_scenario_policy_file_as_lpac_path_does(policy_path: Path, tmp_path: Path):
    by_key = tiny(**{"run.controllers": ("lpac",), "run.policy_file": str(policy_path)})
    by_name = tiny(**{"run.controllers": (f"lpac:{policy_path}",)})
    runs = [evaluate_world(EvalTask(0, s.replace(seed=5), str(tmp_path / f"{k}.json")))
            for k, s in enumerate((by_key, by_name))]  # fmt: skip
    key, name = (next(iter(r["controllers"].values())) for r in runs)
    assert key["normalized_cost"] == name["normalized_cost"]  # not the shipped policy's


def test_the_report_names_the_policy_file_lpac_flew(policy_path: Path, tmp_path: Path):
    scenario = tiny(**{"run.controllers": ("lpac",), "run.policy_file": str(policy_path),
                       "run.steps": 2})  # fmt: skip
    report = evaluate(tmp_path / "eval", scenario, 1, 0, progress=False)
    assert report.lpac_policy == str(policy_path)
    assert load_eval(tmp_path / "eval").lpac_policy == str(policy_path)
    shipped = evaluate(tmp_path / "shipped", tiny(**{"run.steps": 2}), 1, 0, progress=False)
    assert shipped.lpac_policy == "" and load_eval(tmp_path / "shipped").lpac_policy == ""


def test_lpac_controller_saturates_to_the_speed_limit(policy_path: Path):
    """A policy whose raw output is huge is capped at the speed limit, its direction kept."""
    from lpac_physics.comm.graph import disk_graph
    from lpac_physics.control.observation import Observation
    from lpac_physics.policy.policy_file import load_policy
    from lpac_physics.sensing.sensed import SensedMaps
    from lpac_physics.world.field import ImportanceField

    field = ImportanceField(np.random.default_rng(0).random((128, 128)))
    p = np.array([[10.3, 20.2], [30.1, 40.4], [100.2, 90.3]])
    sensed = SensedMaps(field, 3)
    sensed.sense_square(p, 16.0)
    obs = Observation(0, p, sensed, disk_graph(p, 192.0))

    def controller(max_speed: float) -> LPACController:
        policy = load_policy(policy_path)
        policy.action_std = (1e4, 1e4)
        c = LPACController(policy, 192.0, max_speed)
        c.reset(obs)
        return c

    capped = controller(5.0)
    u = capped.actions(obs)
    raw = controller(1e12).actions(obs)
    assert (np.linalg.norm(raw, axis=1) > 5.0).all()
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 5.0, rtol=1e-9)
    np.testing.assert_allclose(u, raw / np.linalg.norm(raw, axis=1)[:, None] * 5.0, rtol=1e-6)
    assert not capped.converged


def test_lpac_controller_stops_the_robots_slower_than_the_stop_speed(policy_path: Path):
    """The policy's stop rule zeroes exactly the commands slower than its stop speed, leaves the
    others as they were, and a team with every command zeroed is converged."""
    from lpac_physics.comm.graph import disk_graph
    from lpac_physics.control.observation import Observation
    from lpac_physics.policy.policy_file import load_policy, with_stop_speed
    from lpac_physics.sensing.sensed import SensedMaps
    from lpac_physics.world.field import ImportanceField

    rng = np.random.default_rng(3)
    field = ImportanceField(rng.random((128, 128)))
    p = rng.uniform(10, 118, (6, 2))
    sensed = SensedMaps(field, 6)
    sensed.sense_square(p, 16.0)
    obs = Observation(0, p, sensed, disk_graph(p, 192.0))
    free = LPACController(load_policy(policy_path), 192.0, 5.0).actions(obs)
    speeds = np.sort(np.linalg.norm(free, axis=1))
    assert speeds[0] > 0 and len(np.unique(speeds)) == 6
    threshold = float((speeds[2] + speeds[3]) / 2)  # stops the three slowest
    stopping = LPACController(with_stop_speed(load_policy(policy_path), threshold), 192.0, 5.0)
    u = stopping.actions(obs)
    slow = np.linalg.norm(free, axis=1) < threshold
    assert slow.sum() == 3
    np.testing.assert_array_equal(u[slow], 0.0)
    np.testing.assert_array_equal(u[~slow], free[~slow])
    assert not stopping.converged
    everyone = LPACController(with_stop_speed(load_policy(policy_path), 1e3), 192.0, 5.0)
    assert not everyone.actions(obs).any() and everyone.converged


def test_evaluate_a_scenario_with_a_grid_file(tmp_path: Path):
    from lpac_physics.config import use_field_file

    grid = tmp_path / "grid.npy"
    np.save(grid, np.random.default_rng(0).random((64, 64)))
    base = Scenario().replace(**{"robots.count": 3, "run.steps": 2, "comm.range_m": 192.0,
                                 "run.controllers": ("clairvoyant",)})  # fmt: skip
    report = evaluate(tmp_path / "e", use_field_file(base, "idf_file", str(grid)), 1, 0,
                      progress=False)  # fmt: skip
    assert report.controller("clairvoyant").ratio_to_clairvoyant == 1.0


def test_lpac_centres_its_map_windows_where_the_images_were_mapped(policy_path: Path):
    """With a noisy fix, the importance and boundary windows sit where each robot's images went
    (``Observation.mapped_positions_m``: the true position in the reference's noise model), the
    neighbour offsets and the position input are the fixes'."""
    from lpac_physics.comm.graph import disk_graph
    from lpac_physics.control.observation import Observation
    from lpac_physics.policy.maps import MapBuilder, MapSpec
    from lpac_physics.policy.policy_file import load_policy
    from lpac_physics.sensing.sensed import SensedMaps
    from lpac_physics.world.field import ImportanceField

    rng = np.random.default_rng(5)
    field = ImportanceField(rng.random((128, 128)))
    true = rng.uniform(10, 118, (6, 2))
    fix = np.clip(true + rng.normal(0.0, 10.0, true.shape), 0.0, 128.0)
    sensed = SensedMaps(field, 6)
    sensed.sense_square(true, 16.0)
    graph = disk_graph(fix, 192.0)
    noisy = Observation(0, fix, sensed, graph, mapped_positions_m=true)
    np.testing.assert_array_equal(noisy.map_centres_m, true)
    np.testing.assert_array_equal(Observation(0, fix, sensed, graph).map_centres_m, fix)

    policy = load_policy(policy_path)
    spec = MapSpec(policy.window_cells, policy.model.config.map_size_px, comm_range_m=192.0)
    builder = MapBuilder(spec, field.shape, field.resolution_m)
    maps = builder.build(sensed, fix, graph, centres_m=true)
    at_true, at_fix = builder.build(sensed, true, graph), builder.build(sensed, fix, graph)
    np.testing.assert_array_equal(maps[:, :2], at_true[:, :2])
    np.testing.assert_array_equal(maps[:, 2:], at_fix[:, 2:])
    assert not np.array_equal(at_true[:, 0], at_fix[:, 0])  # the noise moves the windows

    c = LPACController(policy, 192.0, 5.0)
    expected = c.velocities(maps, fix, graph, float(max(field.size_m)))
    np.testing.assert_array_equal(LPACController(policy, 192.0, 5.0).actions(noisy), expected)
