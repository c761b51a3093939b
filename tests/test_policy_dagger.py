"""DAgger-style data (a learner drives, Clairvoyant labels) and training on several datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.cli import main
from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.cvt import ClairvoyantCVT
from lpac_physics.control.observation import Observation
from lpac_physics.learning.dataset import (
    WORLD_ID_STRIDE,
    DatasetError,
    GenerationSpec,
    agreement_by_step,
    chunk_path,
    concat_datasets,
    expert_episode,
    generate,
    load_chunk,
    load_dataset,
    load_datasets,
)
from lpac_physics.learning.train import Trainer, TrainSpec
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import Policy, load_policy, save_policy
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.worlds import build_field, scenario_rngs

SCENARIO = Scenario().replace(**{"world.size_m": 128.0, "robots.count": 4,
                                 "world.num_features": 3, "run.steps": 12,
                                 "comm.range_m": 64.0, "seed": 11})  # fmt: skip
SMALL = LPACConfig(cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16, hops=2,
                   mlp_hidden=(8,))  # fmt: skip


pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def learner(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("learner") / "policy.pt"
    with torch.no_grad():  # a learner that moves: outputs of a few m/s
        model = LPAC(SMALL)
        model.mlp[-1].bias.copy_(torch.tensor([1.5, -0.7]))
    save_policy(Policy(model, window_cells=64, action_std=2.0), path)
    return path


def spec(**changes) -> GenerationSpec:
    base = {"worlds": 1, "seed": 2, "every": 3, "window_cells": 64}
    return GenerationSpec(**{**base, **changes})


def test_labels_are_clairvoyant_at_the_states_the_learner_visits(learner: Path):
    arrays = expert_episode(SCENARIO, spec(driver=f"lpac:{learner}"))
    field = build_field(SCENARIO, scenario_rngs(SCENARIO.seed)[0])
    c = SCENARIO.control
    for s in range(len(arrays["steps"])):
        p = arrays["positions"][s].astype(np.float64)
        expert = ClairvoyantCVT(field, GoalSeekingLaw(c.max_speed_mps, c.dt_s, False))
        obs = Observation(0, p, SensedMaps(field, len(p)), disk_graph(p, SCENARIO.comm.range_m))
        expert.reset(obs)
        np.testing.assert_allclose(arrays["actions"][s], expert.actions(obs), atol=1e-5)
    expert_driven = expert_episode(SCENARIO, spec())
    n = len(arrays["positions"])
    assert not np.allclose(arrays["positions"][1:], expert_driven["positions"][1:n])
    # no converged copies and no extra steps when the learner drives
    assert arrays["steps"].tolist() == list(range(0, SCENARIO.run.steps + 1, 3))


def test_the_drivers_commands_are_stored_and_are_what_moved_the_robots(learner: Path):
    arrays = expert_episode(SCENARIO, spec(driver=f"lpac:{learner}", every=1))
    assert arrays["driver_actions"].shape == arrays["actions"].shape
    c = SCENARIO.control
    for s in range(len(arrays["steps"]) - 1):  # no expert mix: p' = clip(p + u dt)
        p = arrays["positions"][s].astype(np.float64)
        moved = np.clip(p + arrays["driver_actions"][s] * c.dt_s, 0.0, SCENARIO.world.size_m)
        np.testing.assert_allclose(arrays["positions"][s + 1], moved, atol=1e-3)
    assert "driver_actions" not in expert_episode(SCENARIO, spec())


def test_agreement_by_step_against_a_plain_computation(tmp_path: Path, learner: Path, capsys):
    root = tmp_path / "round"
    generate(root, SCENARIO, spec(worlds=2, driver=f"lpac:{learner}"), progress=False)
    bands = agreement_by_step(root)
    chunks = [load_chunk(chunk_path(root, w)) for w in (0, 1)]
    steps = np.concatenate([np.repeat(a["steps"], SCENARIO.robots.count) for a in chunks])
    e = np.concatenate([a["actions"].reshape(-1, 2) for a in chunks]).astype(np.float64)
    d = np.concatenate([a["driver_actions"].reshape(-1, 2) for a in chunks]).astype(np.float64)
    assert [(b.first, b.last) for b in bands] == [(0, 50)]  # a 12-step scenario
    ok = (np.linalg.norm(e, axis=1) > 0) & (np.linalg.norm(d, axis=1) > 0) & (steps < 50)
    cos = [np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b) for a, b in zip(e[ok], d[ok],
                                                                              strict=True)]
    assert bands[0].cosine == pytest.approx(np.mean(cos)) and bands[0].robots == len(steps)
    expert_only = tmp_path / "expert"
    generate(expert_only, SCENARIO, spec(worlds=1), progress=False)
    assert agreement_by_step(expert_only) == []
    assert main(["data", str(root)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "the driver against the expert's labels, by control step:"
    assert lines[2].split()[:4] == ["steps", "0-49", "cosine", f"{bands[0].cosine:+.3f}"]
    assert main(["data", str(expert_only)]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1


def test_full_expert_mix_follows_the_expert_without_its_freeze(learner: Path):
    no_freeze = SCENARIO.replace(**{"control.freeze_oscillating": False})
    mixed = expert_episode(no_freeze, spec(driver=f"lpac:{learner}", expert_mix=1.0))
    plain = expert_episode(no_freeze, spec(episode="fixed", converged_samples=0,
                                          max_extra_steps=0))
    n = len(mixed["steps"])
    np.testing.assert_array_equal(mixed["positions"], plain["positions"][:n])
    np.testing.assert_array_equal(mixed["actions"], plain["actions"][:n])


@pytest.mark.parametrize("changes, match", [
    ({"driver": "lpca"}, "not a controller"),
    ({"expert_mix": 1.5}, "expert_mix"),
])  # fmt: skip
def test_bad_driver_settings_are_refused(changes: dict, match: str):
    with pytest.raises(ValueError, match=match):
        spec(**changes)


def test_a_missing_driver_policy_fails_before_any_world(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match=r"nowhere\.pt"):
        generate(tmp_path / "d", SCENARIO, spec(driver=f"lpac:{tmp_path}/nowhere.pt"),
                 progress=False)  # fmt: skip
    assert not list((tmp_path / "d").glob("world-*"))


@pytest.fixture(scope="module")
def two_datasets(tmp_path_factory: pytest.TempPathFactory, learner: Path) -> list[Path]:
    root = tmp_path_factory.mktemp("two")
    generate(root / "expert", SCENARIO, spec(worlds=3), progress=False)
    generate(root / "dagger", SCENARIO, spec(worlds=2, seed=9, driver=f"lpac:{learner}"),
             progress=False)  # fmt: skip
    return [root / "expert", root / "dagger"]


def test_concat_keeps_worlds_apart_and_edges_right(two_datasets: list[Path]):
    a, b = (load_dataset(d) for d in two_datasets)
    both = concat_datasets([a, b])
    assert len(both) == len(a) + len(b)
    assert set(np.unique(both.world)) == set(np.unique(a.world)) | {
        w + WORLD_ID_STRIDE for w in np.unique(b.world)
    }
    for s in (0, len(a) - 1):
        np.testing.assert_array_equal(both.sample_edges(s), a.sample_edges(s))
    for s in range(len(b)):
        np.testing.assert_array_equal(both.sample_edges(len(a) + s), b.sample_edges(s))
    np.testing.assert_array_equal(both.maps(np.array([len(a)])), b.maps(np.array([0])))


def test_loading_several_datasets_equals_concatenating_them(two_datasets: list[Path]):
    joined = concat_datasets([load_dataset(d) for d in two_datasets])
    loaded = load_datasets(two_datasets)
    for name in ("importance", "positions", "actions", "edge_ptr", "edges", "world_size",
                 "world"):  # fmt: skip
        a, b = getattr(loaded, name), getattr(joined, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert loaded.builder.spec == joined.builder.spec


def test_concat_refuses_other_geometry(two_datasets: list[Path], tmp_path: Path):
    generate(tmp_path / "wide", SCENARIO, spec(window_cells=128), progress=False)
    with pytest.raises(DatasetError, match="cannot be combined"):
        concat_datasets([load_dataset(two_datasets[0]), load_dataset(tmp_path / "wide")])
    with pytest.raises(DatasetError, match="cannot be combined"):
        load_datasets([two_datasets[0], tmp_path / "wide"])


def test_training_on_two_datasets_from_a_policy(two_datasets: list[Path], learner: Path,
                                                tmp_path: Path):  # fmt: skip
    init = load_policy(learner)
    trainer = Trainer(two_datasets, tmp_path / "t", TrainSpec(epochs=1, batch_samples=4,
                      bf16=False), init_policy=learner)  # fmt: skip
    assert trainer.architecture == SMALL
    for k, v in init.model.state_dict().items():  # starts from the policy's weights
        torch.testing.assert_close(trainer.model.state_dict()[k], v)
    assert tuple(trainer.action_std) == init.action_std
    worlds = set(trainer.train_worlds) | set(trainer.val_worlds)
    assert any(w >= WORLD_ID_STRIDE for w in worlds) and any(w < WORLD_ID_STRIDE for w in worlds)
    trainer.run(progress=False)
    best = load_policy(tmp_path / "t" / "best.pt")
    assert best.info["init_policy"] == str(learner)
    assert best.info["datasets"] == [str(d) for d in two_datasets]
    with pytest.raises(ValueError, match="architecture"):
        Trainer(two_datasets, tmp_path / "u", TrainSpec(epochs=1), LPACConfig(), learner)


def test_chunks_of_learner_driven_data_record_the_driver(two_datasets: list[Path]):
    import json

    manifest = json.loads((two_datasets[1] / "manifest.json").read_text())
    assert manifest["spec"]["driver"].startswith("lpac:")
    assert load_chunk(chunk_path(two_datasets[1], 0))["steps"].tolist() == [0, 3, 6, 9, 12]
