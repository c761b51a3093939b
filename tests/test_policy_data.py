"""Expert data (``learning.dataset``): contents against a replay of the expert, chunk format,
determinism, resume, bad folders; the pluggable parallel map; ``world_seed``."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_policy_file import flip_bits_inside_the_largest_member

from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario, from_toml, gps_params, same_scenario
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.cvt import ClairvoyantCVT
from lpac_physics.control.observation import Observation
from lpac_physics.learning.dataset import (
    MANIFEST,
    DatasetError,
    GenerationSpec,
    at_comm_range_dataset,
    chunk_path,
    dataset_stats,
    expert_episode,
    generate,
    load_chunk,
    load_dataset,
    until_converged_chunk,
    until_converged_dataset,
)
from lpac_physics.parallel import ProcessMap, SerialMap, make_parallel_map
from lpac_physics.physics.gps import GpsReceivers
from lpac_physics.policy.maps import MapBuilder, MapSpec
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.sim.worlds import (
    build_field,
    initial_positions,
    physics_rng,
    scenario_rngs,
    world_seed,
)

SCENARIO = Scenario().replace(**{"world.size_m": 128.0, "robots.count": 4,
                                 "world.num_features": 3, "run.steps": 12,
                                 "comm.range_m": 64.0})  # fmt: skip
SPEC = GenerationSpec(worlds=2, seed=3, every=5, episode="fixed", converged_samples=2,
                      max_extra_steps=40, window_cells=64, map_px=32)  # fmt: skip
CHUNK_ARRAYS = {
    # name: (dtype, shape as a function of S samples, N robots, P pixels, E edges)
    "importance": (np.float16, lambda s, n, p, e: (s, n, p, p)),
    "positions": (np.float32, lambda s, n, p, e: (s, n, 2)),
    "actions": (np.float32, lambda s, n, p, e: (s, n, 2)),
    "edge_ptr": (np.int64, lambda s, n, p, e: (s + 1,)),
    "edges": (np.int32, lambda s, n, p, e: (e, 2)),
    "steps": (np.int32, lambda s, n, p, e: (s,)),
    "world_size": (np.float64, lambda s, n, p, e: ()),
    "resolution_m": (np.float64, lambda s, n, p, e: ()),
    "comm_range_m": (np.float64, lambda s, n, p, e: ()),
    "grid_cells": (np.int64, lambda s, n, p, e: (2,)),
}


pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data") / "expert"
    report = generate(root, SCENARIO, SPEC, SerialMap(), progress=False)
    assert report.worlds == 2 and report.generated == 2
    assert report.samples == sum(len(load_chunk(chunk_path(root, w))["steps"]) for w in (0, 1))
    assert report.samples_per_s > 0
    return root


@pytest.fixture
def copy(dataset: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "expert"
    shutil.copytree(dataset, dst)
    return dst


def chunks_equal(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)


def replay(world: int, spec: GenerationSpec = SPEC, scenario: Scenario = SCENARIO) -> list[dict]:
    """The expert's episode rerun here: per control step, positions, maps, graph and actions.

    On kinematic-gps points the positions, the sensed squares and the maps are the GPS fixes'
    (two per 0.2 s step at 10 Hz) and the expert is given the true positions."""
    s = scenario.replace(seed=world_seed(spec.seed, world))
    world_rng, robots_rng = scenario_rngs(s.seed)
    field = build_field(s, world_rng)
    swarm = KinematicSwarm(initial_positions(s, field, robots_rng), field.size_m, s.control.dt_s,
                           s.control.max_speed_mps)  # fmt: skip
    gps = None
    if s.run.backend == "kinematic-gps":
        gps = GpsReceivers(gps_params(s), swarm.num_robots, physics_rng(s.seed))
    measured = swarm.true_positions_m if gps is None else gps.fix(swarm.true_positions_m)
    sensed = SensedMaps(field, swarm.num_robots)
    law = GoalSeekingLaw(s.control.max_speed_mps, s.control.dt_s, s.control.freeze_oscillating)
    expert = ClairvoyantCVT(field, law)
    builder = MapBuilder(MapSpec(spec.window_cells, spec.map_px, comm_range_m=s.comm.range_m),
                         field.shape, field.resolution_m)  # fmt: skip
    out = []
    sensed.sense_square(measured, s.sensor.fov_m)
    for t in range(s.run.steps + spec.max_extra_steps + 1):
        p = np.clip(measured, 0.0, field.size_m)
        graph = disk_graph(p, s.comm.range_m)
        truth = Observation(t, swarm.true_positions_m, sensed, graph)
        if t == 0:
            expert.reset(truth)
        u = expert.actions(truth)
        maps = builder.build(sensed, p, graph)
        out.append(
            {"positions": p, "actions": u, "graph": graph, "maps": maps,
             "converged": expert.converged}
        )  # fmt: skip
        swarm.step(u)
        if gps is None:
            measured = swarm.true_positions_m
        else:
            for _ in range(2):
                measured = gps.fix(swarm.true_positions_m)
        sensed.sense_square(measured, s.sensor.fov_m)
    return out


# --------------------------------------------------------------------------- format
def test_chunk_arrays_have_the_documented_shapes_and_dtypes(dataset: Path):
    for w in (0, 1):
        a = load_chunk(chunk_path(dataset, w))
        assert set(a) == set(CHUNK_ARRAYS)
        s, n, p, e = len(a["steps"]), SCENARIO.robots.count, SPEC.map_px, len(a["edges"])
        for name, (dtype, shape) in CHUNK_ARRAYS.items():
            assert a[name].dtype == dtype, name
            assert a[name].shape == shape(s, n, p, e), name
        assert a["edge_ptr"][0] == 0 and a["edge_ptr"][-1] == e
        assert np.all(np.diff(a["edge_ptr"]) >= 0)
        assert float(a["world_size"]) == 128.0 and float(a["comm_range_m"]) == 64.0
        assert float(a["resolution_m"]) == 1.0


def test_manifest_records_spec_and_scenario(dataset: Path):
    m = json.loads((dataset / MANIFEST).read_text())
    assert m["format"] == "lpac-physics/expert-data"
    assert m["spec"]["worlds"] == 2 and m["spec"]["every"] == 5 and m["spec"]["window_cells"] == 64
    assert from_toml(m["scenario"]) == SCENARIO
    assert sorted(p.name for p in dataset.iterdir()) == [MANIFEST, "world-000000.npz",
                                                          "world-000001.npz"]  # fmt: skip


def test_samples_every_few_steps_plus_converged_copies(dataset: Path):
    for w in (0, 1):
        a = load_chunk(chunk_path(dataset, w))
        steps = a["steps"].tolist()
        regular = [t for t in range(SCENARIO.run.steps + 1) if t % SPEC.every == 0]  # 0, 5, 10
        assert steps[: len(regular)] == regular
        extra = steps[len(regular) :]
        assert len(extra) == SPEC.converged_samples
        assert len(set(extra)) == 1 and extra[0] >= SCENARIO.run.steps
        assert extra[0] <= SCENARIO.run.steps + SPEC.max_extra_steps
        # converged copies are identical samples
        for k in ("importance", "positions", "actions"):
            assert np.array_equal(a[k][-1], a[k][-2])


def check_against_replay(dataset: Path, spec: GenerationSpec, scenario: Scenario) -> None:
    data = load_dataset(dataset)
    for w in range(spec.worlds):
        a = load_chunk(chunk_path(dataset, w))
        episode = replay(w, spec, scenario)
        final = int(a["steps"][-1])
        # the converged sample is the first step at or after run.steps where the expert converged
        # (or the last extra step)
        stops = [t for t in range(scenario.run.steps, len(episode)) if episode[t]["converged"]]
        assert final == (stops[0] if stops else len(episode) - 1)
        in_data = np.flatnonzero(data.world == w)
        maps = data.maps(in_data)
        for k, t in enumerate(a["steps"]):
            e = episode[int(t)]
            np.testing.assert_allclose(a["positions"][k], e["positions"], rtol=1e-6)
            np.testing.assert_allclose(a["actions"][k], e["actions"], rtol=1e-5, atol=1e-5)
            edges = a["edges"][a["edge_ptr"][k] : a["edge_ptr"][k + 1]]
            np.testing.assert_array_equal(edges, e["graph"].edges())
            # importance (float16 on disk) and the rebuilt context channels
            np.testing.assert_allclose(a["importance"][k], e["maps"][:, 0], rtol=2e-3, atol=1e-3)
            np.testing.assert_allclose(maps[k][:, 0], e["maps"][:, 0], rtol=2e-3, atol=1e-3)
            np.testing.assert_allclose(maps[k][:, 1:], e["maps"][:, 1:], atol=1e-5)
        assert np.abs(a["actions"][:3]).max() > 0.1  # the expert moves early on
        assert a["importance"].max() > 0


def test_stored_samples_equal_a_replay_of_the_expert(dataset: Path):
    check_against_replay(dataset, SPEC, SCENARIO)


def test_gps_points_store_the_fixes_and_label_from_the_truth(tmp_path: Path):
    """kinematic-gps data: the learner's inputs are the GPS fixes (maps sensed at them), the
    labels the expert's at the true positions."""
    scenario = SCENARIO.replace(**{"run.backend": "kinematic-gps",
                                   "physics.gps_noise_sigma_m": 1.0})  # fmt: skip
    spec = dataclasses.replace(SPEC, worlds=1)
    generate(tmp_path, scenario, spec, SerialMap(), progress=False)
    check_against_replay(tmp_path, spec, scenario)
    exact = replay(0, spec, SCENARIO)
    a = load_chunk(chunk_path(tmp_path, 0))
    error = a["positions"][0] - exact[0]["positions"]  # same starts, measured by the GPS
    assert 0.3 < np.abs(error).mean() < 5.0


def test_a_file_given_as_the_dataset_folder_is_named(tmp_path: Path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(DatasetError, match="is a file; name a folder"):
        generate(a_file, SCENARIO, SPEC, SerialMap(), progress=False)
    assert a_file.read_text() == "x"


def test_gps_points_map_at_the_fix_for_expert_data(tmp_path: Path):
    """The stored positions are the fixes, and the boundary maps are rebuilt from them: images
    mapped at the truth would not sit where the crops are."""
    at_truth = SCENARIO.replace(**{"run.backend": "kinematic-gps",
                                   "physics.camera_mapped_at": "true"})  # fmt: skip
    with pytest.raises(DatasetError, match=r'camera_mapped_at = "gps"'):
        generate(tmp_path / "d", at_truth, SPEC, SerialMap(), progress=False)
    assert not (tmp_path / "d").exists()


def test_expert_data_is_made_on_points_only(tmp_path: Path):
    mujoco = SCENARIO.replace(**{"run.backend": "mujoco"})
    with pytest.raises(DatasetError, match=r"generated on points.*kinematic or kinematic-gps"):
        generate(tmp_path / "d", mujoco, SPEC, SerialMap(), progress=False)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("change", [{"comm.packet_loss": 0.1}, {"comm.latency_steps": 1},
                                    {"faults": [{"robot": 0, "step": 1, "kind": "stop"}]}])
def test_expert_data_is_made_on_the_perfect_channel_with_every_robot(tmp_path: Path, change):
    with pytest.raises(DatasetError, match=r"records the perfect channel and every robot"):
        generate(tmp_path / "d", SCENARIO.replace(**change), SPEC, SerialMap(), progress=False)
    assert not (tmp_path / "d").exists()


def test_expert_data_maps_have_cnn_shape(dataset: Path):
    data = load_dataset(dataset)
    m = data.maps(np.array([0, 2, 1]))
    assert m.shape == (3, 4, 4, 32, 32) and m.dtype == np.float32
    # the boundary channel of a 128 m world seen through a 64-cell window is mostly 0 or partly 1
    assert 0.0 <= m[:, :, 1].min() and m[:, :, 1].max() <= 1.0


# --------------------------------------------------------------------------- loading
def test_load_dataset_offsets_edges_across_chunks(dataset: Path):
    data = load_dataset(dataset)
    a0, a1 = (load_chunk(chunk_path(dataset, w)) for w in (0, 1))
    s0, s1 = len(a0["steps"]), len(a1["steps"])
    assert len(data) == s0 + s1
    assert data.num_robots == 4
    assert data.world.tolist() == [0] * s0 + [1] * s1
    assert len(data.edge_ptr) == s0 + s1 + 1
    assert data.edge_ptr[s0] == a0["edge_ptr"][-1]
    assert data.edge_ptr[-1] == len(data.edges) == len(a0["edges"]) + len(a1["edges"])
    for k in range(s1):
        expected = a1["edges"][a1["edge_ptr"][k] : a1["edge_ptr"][k + 1]]
        np.testing.assert_array_equal(data.sample_edges(s0 + k), expected)
    np.testing.assert_array_equal(data.positions[s0:], a1["positions"])
    np.testing.assert_allclose(data.world_size, 128.0)
    # batch_edges offsets sample b's robots by b * N
    batch = data.batch_edges(np.array([s0 + 1, 0]))
    n1 = a1["edge_ptr"][2] - a1["edge_ptr"][1]
    np.testing.assert_array_equal(batch[:n1], a1["edges"][a1["edge_ptr"][1] : a1["edge_ptr"][2]])
    np.testing.assert_array_equal(batch[n1:], a0["edges"][: a0["edge_ptr"][1]] + 4)


def test_load_dataset_subset_of_worlds(dataset: Path):
    data = load_dataset(dataset, worlds=[1])
    a1 = load_chunk(chunk_path(dataset, 1))
    assert set(data.world.tolist()) == {1}
    np.testing.assert_array_equal(data.edge_ptr, a1["edge_ptr"])
    np.testing.assert_array_equal(data.actions, a1["actions"])


def test_load_dataset_skips_missing_chunks_and_refuses_empty(copy: Path):
    chunk_path(copy, 0).unlink()
    data = load_dataset(copy)
    assert set(data.world.tolist()) == {1}
    chunk_path(copy, 1).unlink()
    with pytest.raises(DatasetError, match="no generated worlds"):
        load_dataset(copy)


def test_load_dataset_without_manifest(tmp_path: Path):
    with pytest.raises(DatasetError, match=r"manifest\.json is missing"):
        load_dataset(tmp_path)
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_dataset(tmp_path)
    (tmp_path / MANIFEST).write_text('{"format": "other"}')
    with pytest.raises(DatasetError, match="not an lpac-physics expert-data manifest"):
        load_dataset(tmp_path)


@pytest.mark.parametrize("damage", ["garbage", "truncate", "deflate", "missing-array", "nan"])
def test_corrupted_chunk_is_named_on_load(copy: Path, damage: str):
    path = chunk_path(copy, 1)
    if damage == "garbage":
        path.write_bytes(b"\x00garbage" * 100)
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "deflate":  # bytes flipped inside the biggest array's compressed stream
        flip_bits_inside_the_largest_member(path, skip=10, count=16)  # a zlib.error, not a CRC
    else:
        a = load_chunk(path)
        if damage == "nan":  # a well-formed file with NaN labels: named, not trained on
            a["actions"][0, 0, 0] = np.nan
        else:
            del a["actions"]
        with open(path, "wb") as f:
            np.savez(f, **a)
    with pytest.raises(DatasetError) as err:
        load_dataset(copy)
    assert str(path) in str(err.value)
    expected = {"missing-array": "lacks ['actions']",
                "nan": "actions holds NaN or infinite values (1 of"}  # fmt: skip
    assert expected.get(damage, "corrupted") in str(err.value)


# --------------------------------------------------------------------------- generation
def test_generation_is_deterministic(dataset: Path, tmp_path: Path):
    again = tmp_path / "again"
    generate(again, SCENARIO, SPEC, progress=False)
    for w in (0, 1):
        assert chunks_equal(load_chunk(chunk_path(dataset, w)), load_chunk(chunk_path(again, w)))
    # another base seed gives other worlds
    other = tmp_path / "other"
    generate(other, SCENARIO, GenerationSpec(**{**SPEC.__dict__, "worlds": 1, "seed": 4}),
             progress=False)  # fmt: skip
    a, b = load_chunk(chunk_path(dataset, 0)), load_chunk(chunk_path(other, 0))
    assert not np.array_equal(a["positions"][0], b["positions"][0])


def test_resume_regenerates_only_the_missing_chunk(copy: Path, dataset: Path):
    keep = chunk_path(copy, 0)
    before = keep.stat().st_mtime_ns
    chunk_path(copy, 1).unlink()
    stale = copy / "world-000001abcd.tmp"
    stale.write_bytes(b"half a chunk")
    report = generate(copy, SCENARIO, SPEC, progress=False)
    assert report.generated == 1 and report.worlds == 2
    assert report.samples == len(load_chunk(chunk_path(copy, 1))["steps"])
    assert keep.stat().st_mtime_ns == before  # not rewritten
    assert chunks_equal(load_chunk(chunk_path(copy, 1)), load_chunk(chunk_path(dataset, 1)))
    assert not stale.exists()
    assert not list(copy.glob("*.tmp"))
    # nothing missing: nothing generated
    assert generate(copy, SCENARIO, SPEC, progress=False).generated == 0


def test_a_manifest_written_before_a_schema_addition_still_resumes(copy: Path):
    """Settings are compared resolved: a stored scenario lacking a key added later (here the
    whole [physics] section and run.backend) equals the same scenario with the defaults."""
    mpath = copy / MANIFEST
    m = json.loads(mpath.read_text())
    lines = m["scenario"].splitlines()
    cut = lines.index("[physics]")
    end = next((i for i in range(cut + 1, len(lines)) if lines[i].startswith("[")), len(lines))
    older = [ln for ln in lines[:cut] + lines[end:] if not ln.startswith("backend")]
    m["scenario"] = "\n".join(older)
    mpath.write_text(json.dumps(m))
    chunk_path(copy, 1).unlink()
    assert generate(copy, SCENARIO, SPEC, progress=False).generated == 1


def test_more_worlds_in_the_same_folder_is_other_settings(copy: Path):
    with pytest.raises(DatasetError, match="other settings"):
        generate(copy, SCENARIO, GenerationSpec(**{**SPEC.__dict__, "worlds": 3}), progress=False)


@pytest.mark.parametrize(
    ("scenario", "spec"),
    [
        (SCENARIO, GenerationSpec(**{**SPEC.__dict__, "every": 3})),
        (SCENARIO, GenerationSpec(**{**SPEC.__dict__, "seed": 9})),
        (SCENARIO, GenerationSpec(**{**SPEC.__dict__, "window_cells": 128})),
        (SCENARIO.replace(**{"robots.count": 5}), SPEC),
        (SCENARIO.replace(**{"comm.range_m": 32.0}), SPEC),
    ],
    ids=["every", "seed", "window", "robots", "range"],
)
def test_other_settings_in_the_same_folder_raise(copy: Path, scenario, spec):
    manifest = (copy / MANIFEST).read_text()
    with pytest.raises(DatasetError, match="other settings") as err:
        generate(copy, scenario, spec, progress=False)
    assert str(copy) in str(err.value)
    assert (copy / MANIFEST).read_text() == manifest  # left alone
    assert len(list(copy.glob("world-*.npz"))) == 2


@pytest.mark.parametrize(
    "kwargs",
    [{"worlds": 0}, {"worlds": 1, "every": 0}, {"worlds": 1, "seed": -1},
     {"worlds": 1, "converged_samples": -1}, {"worlds": 1, "max_extra_steps": -2},
     {"worlds": 1, "episode": "forever"}],
)  # fmt: skip
def test_generation_spec_rejects_bad_values(kwargs: dict):
    with pytest.raises(ValueError):
        GenerationSpec(**kwargs)


def test_no_converged_samples_when_not_asked(tmp_path: Path):
    spec = GenerationSpec(worlds=1, seed=3, every=4, episode="fixed", converged_samples=0,
                          max_extra_steps=5, window_cells=64)  # fmt: skip
    generate(tmp_path / "d", SCENARIO, spec, progress=False)
    a = load_chunk(chunk_path(tmp_path / "d", 0))
    assert a["steps"].tolist() == [0, 4, 8, 12]


@pytest.mark.slow
def test_process_map_gives_the_same_chunks_as_serial(dataset: Path, tmp_path: Path):
    root = tmp_path / "parallel"
    report = generate(root, SCENARIO, SPEC, ProcessMap(2), progress=False)
    assert report.generated == 2
    for w in (0, 1):
        assert chunks_equal(load_chunk(chunk_path(dataset, w)), load_chunk(chunk_path(root, w)))


# --------------------------------------------------------------------------- parallel map
def test_serial_map_yields_index_and_result_in_order():
    assert list(SerialMap()(math.factorial, [3, 0, 5])) == [(0, 6), (1, 1), (2, 120)]
    assert list(SerialMap()(math.factorial, [])) == []


def test_make_parallel_map_and_process_map_arguments():
    assert isinstance(make_parallel_map(1), SerialMap)
    assert isinstance(make_parallel_map(0), SerialMap)
    pm = make_parallel_map(3)
    assert isinstance(pm, ProcessMap) and pm.workers == 3
    assert repr(pm) == "ProcessMap(workers=3)"
    with pytest.raises(ValueError, match="workers must be >= 1"):
        ProcessMap(0)


@pytest.mark.slow
def test_process_map_returns_every_result_once_and_raises_worker_errors():
    got = dict(ProcessMap(2)(math.factorial, [5, 3, 4, 6, 2]))
    assert got == {0: 120, 1: 6, 2: 24, 3: 720, 4: 2}
    with pytest.raises(ValueError, match="math domain error"):
        list(ProcessMap(2)(math.sqrt, [4.0, -1.0, 9.0]))


# --------------------------------------------------------------------------- world seeds
def test_world_seed_is_deterministic_distinct_and_checked():
    seeds = {(b, i): world_seed(b, i) for b in range(3) for i in range(50)}
    assert len(set(seeds.values())) == len(seeds)
    assert world_seed(1, 7) == world_seed(1, 7)
    assert world_seed(0, 1) != world_seed(1, 0)
    assert all(isinstance(s, int) and 0 <= s < 2**32 for s in seeds.values())
    with pytest.raises(ValueError):
        world_seed(-1, 0)
    with pytest.raises(ValueError):
        world_seed(0, -1)


# --------------------------------------------------------------------------- field files
@pytest.fixture
def rectangular_idf(tmp_path: Path) -> Scenario:
    from lpac_physics.config import use_field_file

    grid = tmp_path / "rect.npy"
    np.save(grid, np.random.default_rng(0).random((96, 128)))
    base = Scenario().replace(**{"robots.count": 4, "run.steps": 8, "comm.range_m": 192.0})
    return use_field_file(base, "idf_file", str(grid))


def test_generate_from_a_grid_file(rectangular_idf: Scenario, tmp_path: Path):
    spec = GenerationSpec(worlds=1, window_cells=64, max_extra_steps=5)
    generate(tmp_path / "d", rectangular_idf, spec, progress=False)
    assert chunk_path(tmp_path / "d", 0).is_file()


def test_rebuilt_context_channels_on_a_non_square_world(rectangular_idf: Scenario, tmp_path):
    from lpac_physics.learning.dataset import _manifest, expert_episode

    root = tmp_path / "d"
    root.mkdir()
    spec = GenerationSpec(worlds=1, window_cells=64, max_extra_steps=5)
    (root / MANIFEST).write_text(json.dumps(_manifest(rectangular_idf, spec)))
    # the chunk written directly (generate() fails on field files, see above)
    arrays = expert_episode(rectangular_idf.replace(seed=world_seed(0, 0)), spec)
    with open(chunk_path(root, 0), "wb") as f:
        np.savez(f, **arrays)
    data = load_dataset(root)
    # what LPACController uses
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=192.0), (96, 128), 1.0)
    for s in range(len(data)):
        expected = np.zeros((4, 4, 32, 32), dtype=np.float32)
        builder.add_context(expected, data.positions[s].astype(np.float64), data.sample_edges(s))
        np.testing.assert_allclose(data.maps(np.array([s]))[0][:, 1:], expected[:, 1:], atol=1e-5)


# --------------------------------------------------------------------------- until-converged
UNTIL = GenerationSpec(worlds=2, seed=3, every=5, max_extra_steps=300, window_cells=64)
LONG = SCENARIO.replace(**{"run.steps": 60})


def test_until_converged_samples_every_few_steps_and_ends_at_the_converged_state():
    for w in (0, 1):
        episode = replay(w, UNTIL, LONG)
        stop = next(t for t, e in enumerate(episode) if e["converged"])
        a = expert_episode(LONG.replace(seed=world_seed(UNTIL.seed, w)), UNTIL)
        assert a["steps"].tolist() == [*range(0, stop, 5), stop]
        for k, t in enumerate(a["steps"]):
            assert np.array_equal(a["positions"][k], episode[t]["positions"].astype(np.float32))
            np.testing.assert_allclose(a["actions"][k], episode[t]["actions"], atol=1e-5)
        assert not a["actions"][-1].any() and a["actions"][:-1].any(axis=(1, 2)).all()
        stats_keys = {p.tobytes() for p in a["positions"]}
        assert len(stats_keys) == len(a["steps"])  # no state twice


def test_an_expert_that_never_converges_ends_at_the_extra_steps_cap():
    spec = GenerationSpec(worlds=1, seed=3, every=5, max_extra_steps=3, window_cells=64)
    no_freeze = SCENARIO.replace(**{"control.freeze_oscillating": False})
    a = expert_episode(no_freeze.replace(seed=world_seed(3, 0)), spec)
    assert a["steps"].tolist() == list(range(0, SCENARIO.run.steps + 4, 5))


def test_cutting_fixed_chunks_gives_the_until_converged_shape(dataset: Path, tmp_path: Path):
    for w in (0, 1):
        fixed = load_chunk(chunk_path(dataset, w))
        cut = until_converged_chunk(fixed)
        zero = np.flatnonzero(~fixed["actions"].any(axis=(1, 2)))
        end = zero[0] + 1 if len(zero) else len(fixed["steps"])
        firsts = {fixed["positions"][s].tobytes(): s for s in reversed(range(end))}
        keep = sorted(firsts.values())
        assert cut["steps"].tolist() == fixed["steps"][keep].tolist()
        for k, s in enumerate(keep):
            np.testing.assert_array_equal(cut["importance"][k], fixed["importance"][s])
            ptr = fixed["edge_ptr"]
            np.testing.assert_array_equal(cut["edges"][cut["edge_ptr"][k] : cut["edge_ptr"][k + 1]],
                                          fixed["edges"][ptr[s] : ptr[s + 1]])  # fmt: skip
    stats = until_converged_dataset(dataset, tmp_path / "cut")
    assert stats.duplicate_samples == 0
    assert dataset_stats(load_dataset(dataset)).duplicate_samples > 0  # the copies
    with pytest.raises(DatasetError, match="made from"):
        generate(tmp_path / "cut", SCENARIO, UNTIL, progress=False)
    with pytest.raises(DatasetError, match="not empty"):
        until_converged_dataset(dataset, tmp_path / "cut")


def test_a_repeated_state_is_cut_even_before_convergence():
    a = {"importance": np.zeros((3, 2, 4, 4), np.float16),
         "positions": np.array([[[0, 0], [1, 1]], [[0, 0], [1, 1]], [[2, 0], [1, 1]]], np.float32),
         "actions": np.ones((3, 2, 2), np.float32), "steps": np.array([0, 5, 10], np.int32),
         "edges": np.array([[0, 1], [1, 0], [0, 1], [1, 0]], np.int32),
         "edge_ptr": np.array([0, 2, 2, 4])}  # fmt: skip
    cut = until_converged_chunk(a)
    assert cut["steps"].tolist() == [0, 10]
    assert cut["edge_ptr"].tolist() == [0, 2, 4]


def test_dataset_stats_count_what_they_say(dataset: Path):
    data = load_dataset(dataset)
    stats = dataset_stats(data)
    assert stats.samples == len(data) and stats.worlds == 2
    zero = ~np.any(data.actions != 0, axis=2)
    assert stats.zero_label_share == pytest.approx(zero.mean())
    assert stats.converged_share == pytest.approx(zero.all(axis=1).mean())
    speed2 = (data.actions.astype(np.float64) ** 2).sum(axis=2)
    assert stats.label_rms_mps == pytest.approx(np.sqrt(speed2.mean()))
    # fixed episodes: SPEC.converged_samples copies of the final state per world
    assert stats.duplicate_samples >= 2 * (SPEC.converged_samples - 1)


def test_an_old_manifest_without_episode_resumes_as_fixed(copy: Path):
    m = json.loads((copy / MANIFEST).read_text())
    del m["spec"]["episode"]
    (copy / MANIFEST).write_text(json.dumps(m))
    chunk_path(copy, 1).unlink()
    assert generate(copy, SCENARIO, SPEC, progress=False).generated == 1
    with pytest.raises(DatasetError, match="other settings"):
        generate(copy, SCENARIO, GenerationSpec(**{**SPEC.__dict__, "episode": "until-converged"}),
                 progress=False)  # fmt: skip


# --------------------------------------------------------------------------- another comm range
def test_data_at_another_comm_range_equals_data_generated_at_it(dataset: Path, tmp_path: Path):
    wider = SCENARIO.replace(**{"comm.range_m": 100.0})
    generated = tmp_path / "generated"
    generate(generated, wider, SPEC, SerialMap(), progress=False)
    stats = at_comm_range_dataset(dataset, tmp_path / "copied", 100.0)
    assert stats == dataset_stats(load_dataset(generated))
    for w in (0, 1):
        copied = load_chunk(chunk_path(tmp_path / "copied", w))
        assert chunks_equal(copied, load_chunk(chunk_path(generated, w)))
        original = load_chunk(chunk_path(dataset, w))
        assert not np.array_equal(copied["edge_ptr"], original["edge_ptr"])
    manifest = json.loads((tmp_path / "copied" / MANIFEST).read_text())
    assert same_scenario(manifest["scenario"], wider) and manifest["filtered_from"] == str(dataset)
    a, b = load_dataset(tmp_path / "copied"), load_dataset(generated)
    rows = np.arange(len(a))
    np.testing.assert_array_equal(a.maps(rows), b.maps(rows))  # neighbour maps at 100 m
    with pytest.raises(DatasetError, match="made from"):
        generate(tmp_path / "copied", wider, SPEC, progress=False)


def test_data_at_another_comm_range_refuses_learner_driven_data_and_bad_ranges(
    copy: Path, tmp_path: Path
):
    with pytest.raises(DatasetError, match="positive number"):
        at_comm_range_dataset(copy, tmp_path / "a", 0.0)
    with pytest.raises(DatasetError, match="not empty"):
        at_comm_range_dataset(copy, copy, 100.0)
    m = json.loads((copy / MANIFEST).read_text())
    m["spec"]["driver"] = "lpac:policy.pt"
    (copy / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="depend on the communication range"):
        at_comm_range_dataset(copy, tmp_path / "b", 100.0)
    assert not (tmp_path / "b").exists()
