"""Policy files (``policy.policy_file``): roundtrip, plain ``torch.load`` and every bad file."""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import (
    FORMAT,
    Policy,
    PolicyFileError,
    load_policy,
    save_policy,
    with_stop_speed,
)

CONFIG = LPACConfig(map_size_px=12, cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16,
                    hops=3, mlp_hidden=(8,))  # fmt: skip


pytestmark = pytest.mark.usefixtures("single_threaded")


def make_policy(config: LPACConfig = CONFIG, seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    model = LPAC(config)
    for m in model.modules():  # non-default buffers must survive the roundtrip too
        if isinstance(m, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 1.5)
            m.num_batches_tracked.fill_(7)
    return Policy(
        model=model.eval(),
        window_cells=128,
        action_mean=(0.25, -0.5),
        action_std=(1.75, 2.0),
        info={"epochs": 3, "history": [{"epoch": 1, "val_loss": 0.5}], "note": "test"},
    )


def forward(policy: Policy, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    s = policy.model.config.map_size_px
    maps, pos = torch.rand(3, 4, s, s, generator=g), torch.rand(3, 2, generator=g)
    edge_index = torch.tensor([[1, 0, 2, 1], [0, 1, 1, 2]])
    weight = torch.full((4,), 0.5**0.5)
    with torch.no_grad():
        return policy.to_velocity(policy.model.eval()(maps, pos, edge_index, weight))


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Policy, Path]:
    policy = make_policy()
    path = tmp_path / "sub" / "policy.pt"  # parent folders are created
    save_policy(policy, path)
    return policy, path


def test_roundtrip_gives_identical_outputs_and_metadata(saved):
    policy, path = saved
    loaded = load_policy(path)
    assert loaded.model.config == policy.model.config
    assert not loaded.model.training
    assert loaded.window_cells == 128
    assert loaded.action_mean == (0.25, -0.5)
    assert loaded.action_std == (1.75, 2.0)
    assert loaded.info == policy.info
    for (k, a), (k2, b) in zip(
        policy.model.state_dict().items(), loaded.model.state_dict().items(), strict=True
    ):
        assert k == k2 and torch.equal(a, b)
    assert torch.equal(forward(loaded), forward(policy))
    # and a different network does give different outputs (the comparison is meaningful)
    assert not torch.allclose(forward(make_policy(seed=5)), forward(policy))


def test_to_velocity_undoes_the_normalisation():
    p = make_policy()
    out = p.to_velocity(torch.tensor([[0.0, 0.0], [1.0, -2.0]]))
    np.testing.assert_allclose(out.numpy(), [[0.25, -0.5], [0.25 + 1.75, -0.5 - 2 * 2.0]])


def test_file_loads_with_plain_weights_only_torch_load(saved):
    _, path = saved
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == FORMAT
    assert payload["version"] == 2
    assert payload["architecture"] == CONFIG.to_dict()
    assert payload["action_std"] == [1.75, 2.0]
    assert payload["maps"] == {"window_cells": 128}
    assert set(payload) == {"format", "version", "architecture", "maps", "action_mean",
                            "action_std", "stop_speed_mps", "state_dict", "info"}  # fmt: skip
    assert all(isinstance(v, torch.Tensor) for v in payload["state_dict"].values())


def test_save_is_atomic_and_leaves_no_temporary_files(saved):
    policy, path = saved
    save_policy(make_policy(seed=3), path)  # overwrite
    assert sorted(p.name for p in path.parent.iterdir()) == ["policy.pt"]
    assert not torch.equal(forward(load_policy(path)), forward(policy))


def test_default_policy_roundtrip(tmp_path: Path):
    torch.manual_seed(0)
    policy = Policy(LPAC())
    save_policy(policy, tmp_path / "p.pt")
    loaded = load_policy(tmp_path / "p.pt")
    assert loaded.model.config == LPACConfig()
    assert loaded.window_cells == 256 and loaded.action_std == (1.0, 1.0) and loaded.info == {}


# --------------------------------------------------------------------------- bad files
def test_missing_file_is_file_not_found(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match=r"nope\.pt"):
        load_policy(tmp_path / "nope.pt")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path)  # a folder is not a policy file


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.0])
def test_truncated_file_names_the_path(saved, keep: float):
    _, path = saved
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(PolicyFileError, match="corrupted or truncated") as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_corrupted_bytes_name_the_path(saved):
    _, path = saved
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    for i in rng.integers(0, len(data), 64):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(PolicyFileError) as err:
        load_policy(path)
    assert str(path) in str(err.value)


def flip_bits_inside_the_largest_member(path: Path, skip: int = 256, count: int = 64) -> str:
    """Inverts ``count`` bytes, ``skip`` bytes into the stored data of the zip archive's largest
    member (a weight tensor, an array), leaving every header intact; the member's name."""
    with zipfile.ZipFile(path) as archive:
        member = max(archive.infolist(), key=lambda i: i.compress_size)
    data = bytearray(path.read_bytes())
    local = member.header_offset  # the local header's name and extra lengths, at 26 and 28
    name, extra = (int.from_bytes(data[local + k : local + k + 2], "little") for k in (26, 28))
    start = local + 30 + name + extra + skip
    data[start : start + count] = bytes(b ^ 0xFF for b in data[start : start + count])
    path.write_bytes(bytes(data))
    return member.filename


def test_flipped_bits_inside_a_weight_are_refused_naming_the_member(saved):
    """torch.load does not check the archive's CRC-32s: 64 bytes flipped inside a tensor's data
    would load as 16 changed weights."""
    _, path = saved
    member = flip_bits_inside_the_largest_member(path)
    with pytest.raises(PolicyFileError, match=rf"is damaged: {member} does not match"):
        load_policy(path)


def test_garbage_text_file(tmp_path: Path):
    path = tmp_path / "p.pt"
    path.write_text("not a torch file at all\n")
    with pytest.raises(PolicyFileError, match=str(path)) as err:
        load_policy(path)
    assert "not a PyTorch zip archive" in str(err.value)
    assert "weights_only" not in str(err.value)  # torch's advice would run the file's code


def edit_payload(path: Path, change) -> None:
    payload = torch.load(path, weights_only=True)
    change(payload)
    torch.save(payload, path)


def test_an_architecture_too_big_to_run_is_named_before_it_is_built(saved):
    _, path = saved
    edit_payload(path, lambda p: p["architecture"].update(gnn_width=200_000))
    with pytest.raises(PolicyFileError, match=rf"{path}: its architecture: .*more than"):
        load_policy(path)


def test_declared_architecture_mismatching_weights_names_the_tensors(saved):
    _, path = saved

    def two_hops(p):
        p["architecture"]["hops"] = 2

    edit_payload(path, two_hops)
    with pytest.raises(PolicyFileError, match="do not match the architecture") as err:
        load_policy(path)
    msg = str(err.value)
    assert str(path) in msg
    # K = 3 weights have a 4th linear per graph filter that K = 2 lacks
    assert "unexpected" in msg and "gnn.0.lins.3.weight" in msg


def test_wrongly_shaped_tensor_is_reported_with_both_shapes(saved):
    _, path = saved

    def wider(p):
        p["architecture"]["gnn_width"] = 24

    edit_payload(path, wider)
    with pytest.raises(PolicyFileError, match="shape mismatch") as err:
        load_policy(path)
    assert "gnn.0.lins.0.weight: file (16, 10) vs model (24, 10)" in str(err.value)


def test_missing_tensor_is_reported(saved):
    _, path = saved
    edit_payload(path, lambda p: p["state_dict"].pop("mlp.output.bias"))
    with pytest.raises(PolicyFileError, match=r"missing \['mlp.output.bias'\]"):
        load_policy(path)


def test_unknown_architecture_key_is_a_policy_error(saved):
    _, path = saved
    edit_payload(path, lambda p: p["architecture"].update(hopz=3))
    with pytest.raises((PolicyFileError, ValueError), match="hopz"):
        load_policy(path)


def test_missing_entry_is_named(saved):
    _, path = saved
    edit_payload(path, lambda p: p.pop("action_std"))
    with pytest.raises(PolicyFileError, match="action_std") as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_other_version_is_refused(saved):
    _, path = saved
    edit_payload(path, lambda p: p.update(version=3))
    with pytest.raises(PolicyFileError, match="version 3, this code reads 1 to 2"):
        load_policy(path)


def test_a_version_1_file_loads_as_the_relu_head_with_plain_positions(tmp_path: Path):
    """Version 1: one shared std, and architectures without ``head`` and ``position_offset``."""
    old = make_policy(dataclasses.replace(CONFIG, head="relu", position_offset=0.0))
    path = tmp_path / "v1.pt"
    save_policy(old, path)

    def as_version_1(payload: dict) -> None:
        for key in ("head", "position_offset"):
            payload["architecture"].pop(key)
        payload.update(version=1, action_std=1.75)

    edit_payload(path, as_version_1)
    loaded = load_policy(path)
    assert loaded.model.config.head == "relu" and loaded.model.config.position_offset == 0.0
    assert loaded.action_std == (1.75, 1.75)
    old.action_std = (1.75, 1.75)
    torch.testing.assert_close(forward(loaded), forward(old), rtol=0, atol=0)


def test_the_shipped_policy_loads_in_the_reference_architecture():
    from lpac_physics.sim.registry import SHIPPED_POLICY

    policy = load_policy(SHIPPED_POLICY)
    assert policy.model.config == LPACConfig() and policy.model.num_parameters() == 1_806_210
    assert policy.stop_speed_mps == 1.0


STUDY_ARCHITECTURES = {
    "lpac-k1": {"hops": 1},
    "lpac-k2": {"hops": 2},
    "lpac-k3-study": {},
    "lpac-no-positions": {"positions": False},
    "lpac-no-neighbour-maps": {"neighbour_maps": False},
}


def test_every_shipped_study_policy_is_checked():
    from lpac_physics.config import POLICY_NAMES

    assert tuple(STUDY_ARCHITECTURES) == POLICY_NAMES[1:]


@pytest.mark.parametrize("name", STUDY_ARCHITECTURES)
def test_each_study_policy_is_the_reference_architecture_but_for_its_ablation(name: str):
    from lpac_physics.sim.registry import SHIPPED_POLICY, shipped_policy

    policy = load_policy(shipped_policy(name))
    assert policy.model.config == LPACConfig(**STUDY_ARCHITECTURES[name])
    main_cnn = load_policy(SHIPPED_POLICY).model.cnn.state_dict()
    ablated = not policy.model.config.neighbour_maps
    for key, tensor in policy.model.cnn.state_dict().items():  # the shipped policy's CNN
        if ablated and ("running" in key or "batches" in key):
            continue  # statistics of its own two-channel input (train.recompute_cnn_batchnorm)
        want = main_cnn[key][:, :2] if ablated and key == "features.0.weight" else main_cnn[key]
        torch.testing.assert_close(tensor, want, rtol=0, atol=0)
    assert (shipped_policy(name).parent / "README.md").read_text().startswith(f"# {name}")


@pytest.mark.parametrize("bad", [(1.0, 0.0), (1.0, float("nan")), (1.0, 2.0, 3.0), "x"])
def test_a_bad_action_std_is_refused(bad):
    with pytest.raises(PolicyFileError, match="action_std"):
        Policy(LPAC(CONFIG), action_std=bad)


@pytest.mark.parametrize(
    "obj",
    [
        {"weight": torch.zeros(3)},  # a plain state dict
        [torch.zeros(2), torch.ones(2)],
        {"format": "something-else", "version": 1},
    ],
    ids=["state-dict", "list", "other-format"],
)
def test_non_policy_torch_file(tmp_path: Path, obj):
    path = tmp_path / "other.pt"
    torch.save(obj, path)
    with pytest.raises(PolicyFileError, match="not an lpac-physics policy") as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_pickled_code_is_refused(tmp_path: Path):
    """A file that needs unpickling arbitrary objects is not loaded (weights_only)."""
    path = tmp_path / "model.pt"
    torch.save(LPAC(CONFIG), path)  # a whole pickled module
    with pytest.raises(PolicyFileError, match="not a weights-only policy file"):
        load_policy(path)


# --------------------------------------------------------------------------- stop speed
def test_stop_speed_roundtrips_and_old_files_load_without_it(saved, tmp_path: Path):
    policy, path = saved
    assert load_policy(path).stop_speed_mps == 0.0
    save_policy(with_stop_speed(policy, 0.5), tmp_path / "stop.pt")
    assert load_policy(tmp_path / "stop.pt").stop_speed_mps == 0.5
    edit_payload(path, lambda p: p.pop("stop_speed_mps"))  # a file from before the rule
    assert load_policy(path).stop_speed_mps == 0.0


def test_stop_slow_zeroes_only_the_slow_rows():
    u = np.array([[0.3, 0.0], [0.0, -0.49], [0.3, 0.4], [3.0, -4.0]])  # speeds .3 .49 .5 5
    np.testing.assert_array_equal(make_policy().stop_slow(u), u)  # off by default
    out = with_stop_speed(make_policy(), 0.5).stop_slow(u)
    np.testing.assert_array_equal(out, [[0, 0], [0, 0], [0.3, 0.4], [3.0, -4.0]])


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "0.5"])
def test_bad_stop_speed_in_a_file_is_named(saved, bad):
    _, path = saved
    edit_payload(path, lambda p: p.update(stop_speed_mps=bad))
    with pytest.raises(PolicyFileError, match="stop_speed_mps must be a finite speed") as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_bad_stop_speed_in_code_is_refused():
    with pytest.raises(PolicyFileError, match="finite speed >= 0"):
        with_stop_speed(make_policy(), -1.0)


def test_each_comm_range_policy_is_the_shipped_architecture_on_the_shipped_cnn():
    from lpac_physics.sim.registry import SHIPPED_POLICY, shipped_policy
    from lpac_physics.sim.sweep import load_sweep

    spec = load_sweep(Path(__file__).resolve().parents[1] / "experiments" / "comm-range.toml")
    files = {c.scenario.comm.range_m: Path(c.scenario.run.policy_file) for c in spec.cells}
    assert sorted(files) == [128.0, 256.0, 512.0, 768.0]  # of the paper's 128-1024 m so far
    assert files[128.0] == shipped_policy("lpac-k3-study").resolve()
    main_cnn = load_policy(SHIPPED_POLICY).model.cnn.state_dict()
    for range_m, path in files.items():
        policy = load_policy(path)
        assert policy.model.config == LPACConfig() and policy.stop_speed_mps == 1.0
        for key, tensor in policy.model.cnn.state_dict().items():
            if range_m != 128.0 and ("running" in key or "batches" in key):
                continue  # statistics of its range's maps (train --recompute-cnn-batchnorm)
            torch.testing.assert_close(tensor, main_cnn[key], rtol=0, atol=0)
        if range_m != 128.0:  # trained on the expert data copied to its own range
            assert policy.info["cnn_batchnorm"].startswith("re-estimated")
            assert path.name == f"r{range_m:g}.pt"
            assert [Path(d).name for d in policy.info["datasets"]] == [
                f"data-uc-r{range_m:g}", f"data-uc-s1-r{range_m:g}"]  # fmt: skip
