"""Imitation training (``learning.train``) and batching of samples (``learning.batching``)."""

from __future__ import annotations

import copy
import csv
import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.config import Scenario
from lpac_physics.learning.batching import collate
from lpac_physics.learning.dataset import GenerationSpec, generate, load_dataset
from lpac_physics.learning.train import (
    BATCHNORM_SAMPLES,
    BEST,
    CHECKPOINT,
    Trainer,
    TrainSpec,
    action_normalisation,
    check_same_cnn,
    cnn_map_batches,
    epoch_policy_name,
    evaluate_loss,
    recompute_cnn_batchnorm,
    split_worlds,
)
from lpac_physics.policy.graph_filter import shift_operator
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import PolicyFileError, load_policy

SCENARIO = Scenario().replace(**{"world.size_m": 128.0, "robots.count": 4,
                                 "world.num_features": 3, "run.steps": 12,
                                 "comm.range_m": 64.0})  # fmt: skip
WINDOW = 64
# Small network on the 32 px maps: every layer kind, fast on a CPU.
SMALL = LPACConfig(cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16, hops=2,
                   mlp_hidden=(8,))  # fmt: skip
# the first recipe's plain steps (constant rate, raw weights); the schedule is tested apart
SPEC = TrainSpec(epochs=2, batch_samples=4, bf16=False, seed=1, warmup_steps=0, cosine=False,
                 ema_decay=0.0)


pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train") / "data"
    spec = GenerationSpec(worlds=4, seed=5, every=4, converged_samples=1, max_extra_steps=20,
                          window_cells=WINDOW)  # fmt: skip
    generate(root, SCENARIO, spec, progress=False)
    return root


def state_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# --------------------------------------------------------------------------- small pieces
def test_split_worlds_disjoint_non_empty_and_seeded():
    worlds = np.repeat(np.arange(10), 3)
    for frac in (0.01, 0.1, 0.5, 0.99):
        train, val = split_worlds(worlds, frac, seed=0)
        assert train and val and not set(train) & set(val)
        assert sorted(train + val) == list(range(10))
    assert len(split_worlds(worlds, 0.3, 0)[1]) == 3
    assert split_worlds(worlds, 0.3, 0) == split_worlds(worlds, 0.3, 0)
    assert any(split_worlds(worlds, 0.3, 0) != split_worlds(worlds, 0.3, s) for s in range(1, 5))
    train, val = split_worlds(np.array([4, 4, 9]), 0.5, 0)
    assert sorted(train + val) == [4, 9] and len(val) == 1
    with pytest.raises(ValueError, match="at least 2 worlds"):
        split_worlds(np.array([3, 3, 3]), 0.1, 0)


def test_action_normalisation():
    rng = np.random.default_rng(0)
    a = rng.normal([2.0, -1.0], [1.0, 3.0], size=(50, 4, 2))
    mean, std = action_normalisation(a, symmetric=True)
    np.testing.assert_array_equal(mean, [0.0, 0.0])
    assert std == pytest.approx(np.sqrt((a**2).mean()))
    mean, std = action_normalisation(a, symmetric=False)
    flat = a.reshape(-1, 2)
    np.testing.assert_allclose(mean, flat.mean(axis=0))
    assert std.shape == (2,) and std[0] == std[1]
    assert std[0] == pytest.approx(np.sqrt(((flat - flat.mean(axis=0)) ** 2).mean()))
    # one shared std: normalised actions have unit mean square over both components
    assert (((flat - mean) / std) ** 2).mean() == pytest.approx(1.0)
    # all-zero actions: std falls back to 1
    assert action_normalisation(np.zeros((3, 2, 2)), True)[1].tolist() == [1.0, 1.0]


def test_symmetric_normalisation_is_the_mean_over_all_eight_symmetries():
    """Zero mean is exact for the 8-fold augmented data the network is trained on."""
    from lpac_physics.policy.symmetry import apply_symmetry

    a = torch.from_numpy(np.random.default_rng(1).normal(1.0, 1.0, size=(6, 2)))
    z = torch.zeros(6, 4, 2, 2)
    augmented = torch.cat([apply_symmetry(g, z, torch.zeros(6, 2), a)[2] for g in range(8)])
    torch.testing.assert_close(augmented.mean(dim=0), torch.zeros(2, dtype=a.dtype))


@pytest.mark.parametrize(
    "kwargs",
    [{"epochs": 0}, {"batch_samples": 0}, {"val_fraction": 0.0}, {"val_fraction": 1.0},
     {"lr": 0.0}, {"weight_decay": -1.0}],
)  # fmt: skip
def test_train_spec_rejects_bad_values(kwargs: dict):
    with pytest.raises(ValueError):
        TrainSpec(**kwargs)


def test_train_spec_defaults_are_the_papers():
    s = TrainSpec()
    assert s.lr == 1e-4 and s.weight_decay == 1e-3


def test_collate_stacks_samples_as_one_graph(data_dir: Path):
    data = load_dataset(data_dir)
    samples = np.array([3, 0, len(data) - 1])
    mean, std = np.array([0.5, -0.25]), 2.0
    b = collate(data, samples, mean, std)
    n = data.num_robots
    assert b.maps.shape == (3 * n, 4, 32, 32) and b.maps.dtype == torch.float32
    np.testing.assert_array_equal(b.maps.numpy(), data.maps(samples).reshape(3 * n, 4, 32, 32))
    np.testing.assert_allclose(
        b.positions.numpy(), (data.positions[samples] / 128.0).reshape(-1, 2), rtol=1e-6
    )
    np.testing.assert_allclose(
        b.targets.numpy(), ((data.actions[samples] - mean) / std).reshape(-1, 2), rtol=1e-6
    )
    # edges: sample b's pairs (i, j) offset by b N, as (src j, dst i)
    expected = np.concatenate([data.sample_edges(s) + k * n for k, s in enumerate(samples)])
    np.testing.assert_array_equal(b.edge_index.numpy(), expected[:, ::-1].T)
    torch.testing.assert_close(b.edge_weight, shift_operator(b.edge_index, 3 * n))


def test_collate_applies_each_samples_symmetry(data_dir: Path):
    from lpac_physics.policy.symmetry import apply_symmetry

    data = load_dataset(data_dir)
    samples = np.array([1, 2])
    plain = collate(data, samples, np.zeros(2), 1.0)
    sym = collate(data, samples, np.zeros(2), 1.0, symmetries=np.array([0, 5]))
    n = data.num_robots
    torch.testing.assert_close(sym.maps[:n], plain.maps[:n])
    m, p, a = apply_symmetry(5, plain.maps[n:], plain.positions[n:].double(), plain.targets[n:])
    torch.testing.assert_close(sym.maps[n:], m)
    torch.testing.assert_close(sym.positions[n:], p.float())
    torch.testing.assert_close(sym.targets[n:], a)
    assert not torch.equal(sym.maps[n:], plain.maps[n:])


# --------------------------------------------------------------------------- trainer
@pytest.fixture(scope="module")
def trained(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Trainer, list, Path]:
    out = tmp_path_factory.mktemp("train") / "run"
    trainer = Trainer(data_dir, out, SPEC, SMALL)
    history = trainer.run(progress=False)
    return trainer, history, out


def test_trainer_writes_history_best_policy_and_curves(trained):
    trainer, history, out = trained
    assert [h.epoch for h in history] == [1, 2]
    for h in history:
        assert h.train_loss > 0 and h.val_loss > 0 and h.samples_per_s > 0
    assert trainer.epoch == 2
    assert trainer.best_val == min(h.val_loss for h in history)
    policy = load_policy(out / BEST)
    assert policy.model.config == SMALL
    assert policy.action_std == pytest.approx(trainer.action_std)
    assert policy.action_mean == (0.0, 0.0)  # symmetric augmentation
    assert policy.info["best_val_loss"] == trainer.best_val
    assert policy.info["train_worlds"] + policy.info["val_worlds"] == 4
    assert policy.info["comm_range_m"] == 64.0  # the data's
    # the kept weights reproduce the best validation loss
    loss = evaluate_loss(policy.model, trainer.data, trainer.val_samples, trainer.action_mean,
                         trainer.action_std, 4, False)  # fmt: skip
    assert loss == pytest.approx(trainer.best_val, rel=1e-5)
    rows = list(csv.DictReader((out / "losses.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    for r, h in zip(rows, history, strict=True):
        assert float(r["train_loss"]) == pytest.approx(h.train_loss)
        assert float(r["val_loss"]) == pytest.approx(h.val_loss)
    assert not (out / "losses.png").exists()  # drawn by the CLI (tests/test_cli_policy.py)
    assert (out / CHECKPOINT).is_file()
    assert not list(out.glob("*.tmp"))


def test_trainer_split_is_by_world(trained):
    trainer, _, _ = trained
    train_w = set(trainer.data.world[trainer.train_samples].tolist())
    val_w = set(trainer.data.world[trainer.val_samples].tolist())
    assert train_w == set(trainer.train_worlds) and val_w == set(trainer.val_worlds)
    assert train_w and val_w and not train_w & val_w
    assert len(trainer.train_samples) + len(trainer.val_samples) == len(trainer.data)


def test_evaluate_loss_is_the_mse_of_normalised_actions(trained):
    trainer, _, _ = trained
    model, data = trainer.model, trainer.data
    samples = trainer.val_samples
    mean, std = np.array([0.1, -0.2]), 1.5
    b = collate(data, samples, mean, std)
    with torch.no_grad():
        expected = float(((model.eval()(b.maps, b.positions, b.edge_index, b.edge_weight)
                           - b.targets) ** 2).mean())  # fmt: skip
    # batching does not change it (eval-mode BatchNorm); batch sizes chosen so that no batch is
    # all edgeless samples (see test_collate_of_edgeless_samples)
    for bs in (3, 100):
        got = evaluate_loss(model, data, samples, mean, std, bs, False)
        assert got == pytest.approx(expected, rel=1e-5)


def test_trainer_default_architecture_gives_a_loadable_policy(data_dir: Path, tmp_path: Path):
    spec = dataclasses.replace(SPEC, epochs=1, max_samples=4)
    trainer = Trainer(data_dir, tmp_path / "run", spec)
    history = trainer.run(progress=False)
    assert len(history) == 1
    policy = load_policy(tmp_path / "run" / BEST)
    assert policy.model.config == LPACConfig()
    assert policy.model.num_parameters() == 1_806_210
    assert state_equal(policy.model, trainer.model)


def test_best_policy_records_the_datasets_map_window(trained):
    _, _, out = trained
    assert load_policy(out / BEST).window_cells == WINDOW


def test_max_samples_caps_an_epoch(data_dir: Path, tmp_path: Path):
    spec = dataclasses.replace(SPEC, epochs=1, max_samples=5, batch_samples=3)
    trainer = Trainer(data_dir, tmp_path / "run", spec, SMALL)
    assert len(trainer.train_samples) > 5
    trainer.run(progress=False)
    state = torch.load(tmp_path / "run" / CHECKPOINT, weights_only=True)
    assert state["optimizer"]["state"][0]["step"].item() == 2  # ceil(5 / 3) optimiser steps


def test_save_epochs_keeps_each_epochs_policy_and_may_be_turned_on_when_resuming(
    data_dir: Path, tmp_path: Path, trained
):
    straight, _, _ = trained
    out = tmp_path / "run"
    Trainer(data_dir, out, dataclasses.replace(SPEC, epochs=1), SMALL).run(progress=False)
    assert not (out / epoch_policy_name(1)).exists()  # off by default
    second = Trainer(data_dir, out, dataclasses.replace(SPEC, save_epochs=True), SMALL)
    second.run(progress=False)
    assert not (out / epoch_policy_name(1)).exists() and epoch_policy_name(2) == "epoch-002.pt"
    last = load_policy(out / epoch_policy_name(2))
    assert state_equal(last.model, straight.model)
    assert last.info["epochs_done"] == 2


def test_training_reduces_the_loss_with_a_larger_learning_rate(data_dir: Path, tmp_path: Path):
    spec = dataclasses.replace(SPEC, epochs=6, lr=3e-3, weight_decay=0.0, seed=2)
    history = Trainer(data_dir, tmp_path / "run", spec, SMALL).run(progress=False)
    assert history[-1].train_loss < 0.8 * history[0].train_loss


def test_resume_continues_to_the_same_weights_as_a_straight_run(
    data_dir: Path, tmp_path: Path, trained
):
    straight, straight_history, _ = trained
    out = tmp_path / "resumed"
    first = Trainer(data_dir, out, dataclasses.replace(SPEC, epochs=1), SMALL)
    first.run(progress=False)
    assert first.epoch == 1
    second = Trainer(data_dir, out, SPEC, SMALL)  # more epochs: allowed to change
    assert second.epoch == 1 and len(second.history) == 1
    history = second.run(progress=False)
    assert [h.epoch for h in history] == [1, 2]
    assert state_equal(second.model, straight.model)
    for a, b in zip(history, straight_history, strict=True):
        assert a.train_loss == pytest.approx(b.train_loss, rel=1e-6)
        assert a.val_loss == pytest.approx(b.val_loss, rel=1e-6)
    # a finished run resumed with the same epochs does nothing more
    third = Trainer(data_dir, out, SPEC, SMALL)
    assert third.run(progress=False) == history
    assert state_equal(third.model, straight.model)


def run_until_step(trainer: Trainer, steps: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs ``trainer`` until Ctrl-C lands in its optimiser step after ``steps`` steps."""
    calls = {"n": 0}
    real = trainer.optimizer.step

    def interrupt(*args, **kwargs):
        if calls["n"] == steps:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer.optimizer, "step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        trainer.run(progress=False)


def test_resume_in_the_middle_of_an_epoch(
    data_dir: Path, tmp_path: Path, trained, monkeypatch: pytest.MonkeyPatch
):
    """With checkpoint_minutes = 0 a checkpoint follows every batch; interrupted before its third
    optimiser step, a run resumes at batch 2 and ends with the straight run's weights."""
    straight, _, _ = trained
    out = tmp_path / "mid"
    spec = dataclasses.replace(SPEC, checkpoint_minutes=0.0)
    run_until_step(Trainer(data_dir, out, spec, SMALL), 2, monkeypatch)
    resumed = Trainer(data_dir, out, spec, SMALL)
    assert resumed.epoch == 0 and resumed.batch_in_epoch == 2
    assert resumed.running[1] == 2 * SPEC.batch_samples
    resumed.run(progress=False)
    assert state_equal(resumed.model, straight.model)


def test_ctrl_c_writes_a_checkpoint_at_the_last_finished_batch(
    data_dir: Path, tmp_path: Path, trained, monkeypatch: pytest.MonkeyPatch
):
    """No periodic checkpoint is due (checkpoint_minutes is large): Ctrl-C while the fourth
    batch is collated still leaves a checkpoint after batch 3, and resuming from it ends with
    the straight run's weights."""
    import lpac_physics.learning.train as train_module

    straight, _, _ = trained
    out = tmp_path / "ctrl-c"
    spec = dataclasses.replace(SPEC, checkpoint_minutes=1000.0)
    trainer = Trainer(data_dir, out, spec, SMALL)
    calls = {"n": 0}
    real = train_module.collate

    def interrupt_fourth(*args, **kwargs):
        if calls["n"] == 3:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, "collate", interrupt_fourth)
    with pytest.raises(KeyboardInterrupt):
        trainer.run(progress=False)
    monkeypatch.setattr(train_module, "collate", real)
    resumed = Trainer(data_dir, out, spec, SMALL)
    assert (resumed.epoch, resumed.batch_in_epoch) == (0, 3)
    resumed.run(progress=False)
    assert state_equal(resumed.model, straight.model)


def test_a_real_sigint_waits_for_the_end_of_the_update():
    import os
    import signal

    from lpac_physics.interrupts import deferred_interrupt

    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("rest of the update")
    assert done == ["rest of the update"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_collate_of_edgeless_samples(data_dir: Path):
    data = load_dataset(data_dir)
    edgeless = np.flatnonzero(np.diff(data.edge_ptr) == 0)
    assert len(edgeless) >= 1  # robots out of range of each other at the start
    b = collate(data, edgeless[:2], np.zeros(2), 1.0)
    assert b.edge_index.shape == (2, 0) and b.edge_weight.shape == (0,)


def test_corrupted_checkpoint_is_a_clear_error(data_dir: Path, tmp_path: Path):
    out = tmp_path / "run"
    out.mkdir()
    (out / CHECKPOINT).write_bytes(b"PK\x03\x04 broken checkpoint")
    with pytest.raises(PolicyFileError, match="corrupted") as err:
        Trainer(data_dir, out, SPEC, SMALL)
    assert str(out / CHECKPOINT) in str(err.value)


@pytest.mark.parametrize(("field", "value"), [("epoch", 10**12), ("batch_in_epoch", -1),
                                              ("step", -5)])  # fmt: skip
def test_a_checkpoint_with_an_impossible_position_is_refused(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, field: str, value: int
):
    out = tmp_path / "run"
    spec = dataclasses.replace(SPEC, checkpoint_minutes=0.0)
    run_until_step(Trainer(data_dir, out, spec, SMALL), 1, monkeypatch)
    state = torch.load(out / CHECKPOINT, weights_only=True)
    state[field] = value
    torch.save(state, out / CHECKPOINT)
    with pytest.raises(PolicyFileError, match=r"corrupted \(epoch .* outside"):
        Trainer(data_dir, out, spec, SMALL)


@pytest.mark.parametrize(
    ("spec", "arch", "named"),
    [
        (dataclasses.replace(SPEC, lr=1e-3), SMALL, "lr"),
        (dataclasses.replace(SPEC, batch_samples=2), SMALL, "batch_samples"),
        (dataclasses.replace(SPEC, symmetries=False), SMALL, "symmetries"),
        (SPEC, dataclasses.replace(SMALL, hops=1), "architecture"),
    ],
    ids=["lr", "batch", "symmetries", "architecture"],
)
def test_changed_settings_refuse_to_resume(
    trained, data_dir: Path, tmp_path: Path, spec, arch, named
):
    _, _, out = trained
    run = tmp_path / "run"
    run.mkdir()
    (run / CHECKPOINT).write_bytes((out / CHECKPOINT).read_bytes())
    with pytest.raises(ValueError, match="other settings") as err:
        Trainer(data_dir, run, spec, arch)
    assert named in str(err.value)


def test_architecture_of_another_map_size_is_refused(tmp_path: Path):
    root = tmp_path / "d16"
    spec = GenerationSpec(worlds=2, seed=1, every=4, converged_samples=1, max_extra_steps=5,
                          window_cells=WINDOW, map_px=16)  # fmt: skip
    generate(root, SCENARIO.replace(**{"comm.range_m": 192.0}), spec, progress=False)
    with pytest.raises(ValueError, match="map"):
        Trainer(root, tmp_path / "t", dataclasses.replace(SPEC, epochs=1), SMALL).run(
            progress=False
        )


# --------------------------------------------------------------------------- the recipe
def test_learning_rate_warms_up_linearly_then_follows_a_half_cosine():
    from lpac_physics.learning.schedule import learning_rate

    lr = [learning_rate(1.0, s, 100, 10, True, 0.1) for s in range(101)]
    np.testing.assert_allclose(lr[:3], [(0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * s / 100)))
                                        * (s + 1) / 10 for s in range(3)])  # fmt: skip
    assert lr[9] == pytest.approx(0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * 0.09)))
    assert lr[50] == pytest.approx(0.1 + 0.9 * 0.5) and lr[100] == pytest.approx(0.1)
    assert all(a >= b for a, b in itertools.pairwise(lr[9:]))  # decays after warm-up
    assert learning_rate(2.0, 500, 100, 0, True, 0.0) == 0.0  # past the horizon: the end
    assert learning_rate(2.0, 3, 100, 0, False, 0.0) == 2.0  # constant


def test_weight_average_against_a_plain_recursion():
    from lpac_physics.learning.schedule import WeightAverage

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    average = WeightAverage(model, 0.9)
    plain = [p.detach().clone() for p in model.parameters()]
    for t in range(1, 30):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p))
        model.train()(torch.randn(5, 3))  # moves the BatchNorm statistics
        average.update(model)
        d = min(0.9, (1 + t) / (10 + t))
        plain = [d * a + (1 - d) * p.detach() for a, p in zip(plain, model.parameters(),
                                                             strict=True)]  # fmt: skip
    for a, p in zip(average.model.parameters(), plain, strict=True):
        torch.testing.assert_close(a, p)
    assert torch.equal(average.model[1].running_mean, model[1].running_mean)
    again = WeightAverage(model, 0.5)
    again.load_state_dict(average.state_dict())
    assert again.updates == 29 and again.decay == 0.9
    assert state_equal(again.model, average.model)
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(model, 1.0)


RECIPE = dataclasses.replace(SPEC, warmup_steps=3, cosine=True, final_lr_fraction=0.1,
                             ema_decay=0.9, lr=3e-3)  # fmt: skip


def test_the_recipe_saves_the_average_and_logs_the_rate(data_dir: Path, tmp_path: Path):
    from lpac_physics.learning.schedule import learning_rate

    spec = dataclasses.replace(RECIPE, save_epochs=True)
    trainer = Trainer(data_dir, tmp_path / "run", spec, SMALL)
    history = trainer.run(progress=False)
    steps = trainer.batches_per_epoch()
    assert trainer.step == spec.epochs * steps
    last = load_policy(tmp_path / "run" / epoch_policy_name(spec.epochs)).model
    assert state_equal(last, trainer.average.model)
    assert not state_equal(trainer.average.model, trainer.model)
    for h in history:  # the rate of each epoch's last step
        want = learning_rate(spec.lr, h.epoch * steps - 1, spec.epochs * steps,
                             spec.warmup_steps, True, spec.final_lr_fraction)  # fmt: skip
        assert h.lr == pytest.approx(want)
    with open(tmp_path / "run" / "losses.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["lr"]) for r in rows] == pytest.approx([h.lr for h in history])


def test_the_recipe_resumes_mid_epoch_to_the_straight_runs_weights_and_average(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    spec = dataclasses.replace(RECIPE, checkpoint_minutes=0.0)
    straight = Trainer(data_dir, tmp_path / "straight", spec, SMALL)
    straight.run(progress=False)
    trainer = Trainer(data_dir, tmp_path / "cut", spec, SMALL)
    calls = {"n": 0}
    real = trainer.optimizer.step

    def interrupt_at_fifth_step(*args, **kwargs):
        if calls["n"] == 4:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer.optimizer, "step", interrupt_at_fifth_step)
    with pytest.raises(KeyboardInterrupt):
        trainer.run(progress=False)
    resumed = Trainer(data_dir, tmp_path / "cut", spec, SMALL)
    assert resumed.step == 4
    resumed.run(progress=False)
    assert state_equal(resumed.model, straight.model)
    assert state_equal(resumed.average.model, straight.average.model)


@pytest.fixture(scope="module")
def trained_cnn(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cnn") / "run"
    Trainer(data_dir, out, dataclasses.replace(SPEC, epochs=1), SMALL).run(progress=False)
    return out / BEST


def test_a_frozen_cnn_stays_as_it_started(data_dir: Path, tmp_path: Path, trained_cnn: Path):
    spec = dataclasses.replace(RECIPE, mode="frozen-cnn")
    trainer = Trainer(data_dir, tmp_path / "run", spec, init_policy=trained_cnn)
    start = load_policy(trained_cnn).model
    trainer.run(progress=False)
    for model in (trainer.model, trainer.average.model):
        assert state_equal(model.cnn, start.cnn)  # weights and BatchNorm statistics
        assert not state_equal(model.gnn, start.gnn)
    trainable = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert not any(id(p) in trainable for p in trainer.model.cnn.parameters())


def test_frozen_convolutions_stay_and_the_read_out_trains(
    data_dir: Path, tmp_path: Path, trained_cnn: Path
):
    spec = dataclasses.replace(RECIPE, mode="frozen-conv")
    trainer = Trainer(data_dir, tmp_path / "run", spec, init_policy=trained_cnn)
    start = load_policy(trained_cnn).model
    trainer.run(progress=False)
    for model in (trainer.model, trainer.average.model):
        assert state_equal(model.cnn.features, start.cnn.features)  # BatchNorm statistics too
        assert not state_equal(model.cnn.head, start.cnn.head)
        assert not state_equal(model.gnn, start.gnn)
    trainable = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert not any(id(p) in trainable for p in trainer.model.cnn.features.parameters())
    assert all(id(p) in trainable for p in trainer.model.cnn.head.parameters())


def test_the_cli_offers_every_training_mode():
    from lpac_physics.cli import build_parser
    from lpac_physics.learning.train import MODES

    train = build_parser()._subparsers._group_actions[0].choices["train"]
    (mode,) = [a for a in train._actions if a.dest == "mode"]
    assert tuple(mode.choices) == MODES


def test_cached_features_train_as_the_frozen_cnn_does(
    data_dir: Path, tmp_path: Path, trained_cnn: Path
):
    """Without symmetries the two modes take the same steps on the same inputs."""
    base = dataclasses.replace(RECIPE, symmetries=False)
    frozen = Trainer(data_dir, tmp_path / "frozen", dataclasses.replace(base, mode="frozen-cnn"),
                     init_policy=trained_cnn)  # fmt: skip
    frozen.run(progress=False)
    cached = Trainer(data_dir, tmp_path / "cached",
                     dataclasses.replace(base, mode="cached-features"), init_policy=trained_cnn)
    cached.run(progress=False)
    for a, b in zip(frozen.history, cached.history, strict=True):
        assert a.train_loss == pytest.approx(b.train_loss, rel=1e-4)
        assert a.val_loss == pytest.approx(b.val_loss, rel=1e-4)
    for name, tensor in frozen.model.state_dict().items():
        torch.testing.assert_close(cached.model.state_dict()[name], tensor, atol=1e-5, rtol=1e-4)
    assert list((tmp_path / "cached" / "features").glob("*/*-identity.pt"))  # one per world


def test_cached_symmetries_and_their_file_on_resume(
    data_dir: Path, tmp_path: Path, trained_cnn: Path, monkeypatch: pytest.MonkeyPatch
):
    from lpac_physics.learning import feature_cache
    from lpac_physics.policy.symmetry import symmetry_maps

    spec = dataclasses.replace(RECIPE, mode="cached-features", cached_copies=3, epochs=1)
    trainer = Trainer(data_dir, tmp_path / "run", spec, init_policy=trained_cnn)
    trainer.run(progress=False)
    cache = trainer.features
    assert cache.copies == 3 and cache.symmetry.shape == (len(trainer.train_samples), 3)
    assert all(len(set(row)) == 3 for row in cache.symmetry.tolist())
    s = int(trainer.train_samples[1])
    maps = torch.from_numpy(trainer.data.maps(np.array([s]))[0])
    model = trainer.model.eval()
    for c in range(3):
        with torch.no_grad():
            want = model.cnn(symmetry_maps(int(cache.symmetry[1, c]), maps))
        torch.testing.assert_close(cache.features[1, c], want, atol=1e-5, rtol=1e-4)
    # resumed with more epochs, the cached features are read back, not recomputed
    monkeypatch.setattr(feature_cache, "_compute", None)
    again = Trainer(data_dir, tmp_path / "run", dataclasses.replace(spec, epochs=2),
                    init_policy=trained_cnn)  # fmt: skip
    again.run(progress=False)
    assert torch.equal(again.features.features, cache.features)
    assert np.array_equal(again.features.symmetry, cache.symmetry)


def test_a_shared_feature_folder_computes_each_world_once(
    data_dir: Path, tmp_path: Path, trained_cnn: Path, monkeypatch: pytest.MonkeyPatch
):
    """Features for more data (new worlds, then the first dataset's worlds at other sample
    indices) are computed only for the new worlds; the others keep their features and
    symmetry draws. A training writes to the folder it is given."""
    from lpac_physics.learning import feature_cache
    from lpac_physics.learning.dataset import load_datasets
    from lpac_physics.learning.feature_cache import CachedFeatures, FeatureStore

    more = tmp_path / "more"
    generate(more, SCENARIO, GenerationSpec(worlds=2, seed=6, every=4, converged_samples=1,
                                            max_extra_steps=20, window_cells=WINDOW),
             progress=False)  # fmt: skip
    model = load_policy(trained_cnn).model
    store = FeatureStore(tmp_path / "shared", model)
    first_data, both = load_dataset(data_dir), load_datasets([more, data_dir])
    new = len(both) - len(first_data)
    first = CachedFeatures(model, first_data, np.arange(len(first_data)), 2, True, 3, store)
    computed: list[int] = []
    compute = feature_cache._compute

    def counting(model, cnn, data, rows, *rest):
        computed.append(len(rows))
        return compute(model, cnn, data, rows, *rest)

    monkeypatch.setattr(feature_cache, "_compute", counting)
    second = CachedFeatures(model, both, np.arange(len(both)), 2, True, 3, store)
    assert sum(computed) == new
    torch.testing.assert_close(second.features[new:], first.features)
    assert np.array_equal(second.symmetry[new:], first.symmetry)
    spec = dataclasses.replace(RECIPE, mode="cached-features", epochs=1)
    Trainer(data_dir, tmp_path / "run", spec, init_policy=trained_cnn,
            features_dir=tmp_path / "given").run(progress=False)  # fmt: skip
    assert list((tmp_path / "given").glob("*/*.pt"))
    assert not (tmp_path / "run" / "features").exists()


def test_a_damaged_feature_file_is_computed_again(
    data_dir: Path, tmp_path: Path, trained_cnn: Path
):
    from lpac_physics.learning.feature_cache import CachedFeatures, FeatureStore

    model = load_policy(trained_cnn).model
    data = load_dataset(data_dir)
    samples = np.arange(len(data))
    store = FeatureStore(tmp_path / "f", model)
    want = CachedFeatures(model, data, samples, 1, False, 0, store)
    files = sorted(store.folder.glob("*.pt"))
    assert len(files) == len(np.unique(data.world))
    files[0].write_bytes(files[0].read_bytes()[:100])
    again = CachedFeatures(model, data, samples, 1, False, 0, store)
    torch.testing.assert_close(again.features, want.features)
    assert CachedFeatures(model, data, samples, 1, False, 0, None).features.shape == (
        want.features.shape)  # fmt: skip


def test_init_cnn_takes_only_the_cnn(data_dir: Path, tmp_path: Path, trained_cnn: Path):
    other = dataclasses.replace(SMALL, gnn_width=12, hops=1)
    trainer = Trainer(data_dir, tmp_path / "run", dataclasses.replace(SPEC, epochs=1), other,
                      init_cnn=trained_cnn)  # fmt: skip
    assert state_equal(trainer.model.cnn, load_policy(trained_cnn).model.cnn)
    assert trainer.model.config == other
    with pytest.raises(ValueError, match="cnn_features 8 vs 16"):
        Trainer(data_dir, tmp_path / "x", SPEC, dataclasses.replace(SMALL, cnn_features=16),
                init_cnn=trained_cnn)  # fmt: skip
    with pytest.raises(ValueError, match="give a trained one with --init"):
        Trainer(data_dir, tmp_path / "y", dataclasses.replace(SPEC, mode="frozen-cnn"), SMALL)


def test_init_cnn_without_neighbour_maps_keeps_the_other_channels_weights(
    data_dir: Path, tmp_path: Path, trained_cnn: Path
):
    ablated = dataclasses.replace(SMALL, neighbour_maps=False)
    trainer = Trainer(data_dir, tmp_path / "run", dataclasses.replace(SPEC, epochs=1), ablated,
                      init_cnn=trained_cnn)  # fmt: skip
    source = load_policy(trained_cnn).model.eval()
    weights = {k: v for k, v in trainer.model.cnn.state_dict().items() if "running" not in k
               and "batches" not in k}  # fmt: skip
    for name, value in weights.items():
        want = source.cnn.state_dict()[name]
        torch.testing.assert_close(value, want[:, :2] if name == "features.0.weight" else want)
    # the BatchNorm statistics are the two-channel CNN's own on the training maps, not the
    # source's: re-estimating them on the same maps again changes nothing
    first = trainer.model.cnn.features[1]
    assert not torch.equal(first.running_mean, source.cnn.features[1].running_mean)
    chosen = np.sort(np.random.default_rng(SPEC.seed).choice(
        trainer.train_samples, min(BATCHNORM_SAMPLES, len(trainer.train_samples)), False))
    again = copy.deepcopy(trainer.model)
    recompute_cnn_batchnorm(again, cnn_map_batches(trainer.data, chosen, SPEC.batch_samples))
    assert state_equal(again.cnn, trainer.model.cnn)
    assert trainer.info()["cnn_batchnorm"] == (
        f"re-estimated on the maps of {len(chosen)} training samples")
    assert Trainer(data_dir, tmp_path / "same", dataclasses.replace(SPEC, epochs=1), SMALL,
                   init_cnn=trained_cnn).info()["cnn_batchnorm"] is None  # fmt: skip
    # asked for (a CNN fed maps of another range): the same CNN, its statistics re-estimated
    asked = Trainer(data_dir, tmp_path / "asked", dataclasses.replace(SPEC, epochs=1), SMALL,
                    init_cnn=trained_cnn, recompute_batchnorm=True)  # fmt: skip
    assert asked.info()["cnn_batchnorm"] == trainer.info()["cnn_batchnorm"]
    four = copy.deepcopy(source)
    recompute_cnn_batchnorm(four, cnn_map_batches(trainer.data, chosen, SPEC.batch_samples))
    assert state_equal(asked.model.cnn, four.cnn)
    assert not torch.equal(asked.model.cnn.features[1].running_var,
                           source.cnn.features[1].running_var)  # fmt: skip
    with pytest.raises(ValueError, match="neighbour_maps False vs True"):
        check_same_cnn(ablated, SMALL, "two-channel.pt")


def test_recompute_cnn_batchnorm_gives_the_maps_mean_and_unbiased_variance():
    model = LPAC(dataclasses.replace(SMALL, neighbour_maps=False))
    maps = torch.rand(40, 4, SMALL.map_size_px, SMALL.map_size_px) * 3.0 + 1.0
    recompute_cnn_batchnorm(model, [maps[:20], maps[20:]])
    conv, norm = model.cnn.features[0], model.cnn.features[1]
    with torch.no_grad():
        halves = [conv(m[:, :2]) for m in (maps[:20], maps[20:])]
    mean = torch.stack([h.mean((0, 2, 3)) for h in halves]).mean(0)
    var = torch.stack([h.transpose(0, 1).flatten(1).var(1) for h in halves]).mean(0)
    torch.testing.assert_close(norm.running_mean, mean)
    torch.testing.assert_close(norm.running_var, var)
    assert norm.momentum == 0.1 and not model.cnn.training
    with torch.no_grad():  # in eval mode the first layer's output over the maps is centred
        centred = norm(conv(maps[:, :2])).mean((0, 2, 3))
    torch.testing.assert_close(centred, torch.zeros_like(centred), atol=1e-4, rtol=0)


@pytest.mark.parametrize("kwargs", [
    {"warmup_steps": -1}, {"final_lr_fraction": 1.5}, {"ema_decay": 1.0}, {"mode": "half"},
    {"cached_copies": 9}, {"cached_copies": 2, "symmetries": False}, {"device": "gpu0"},
    *([{"device": "cuda"}] if not torch.cuda.is_available() else []),
])  # fmt: skip
def test_recipe_settings_reject_bad_values(kwargs: dict):
    with pytest.raises(ValueError):
        TrainSpec(**kwargs)
