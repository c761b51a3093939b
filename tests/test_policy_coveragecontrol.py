"""Weights from and to CoverageControl (``policy.coveragecontrol``): a network exported by the
reference implementation reproduces its own outputs here; bad state_dicts are named.

The exported network lives in ``tests/data/lpac_coveragecontrol_seed7``; set
``LPAC_CC_FIXTURE`` to another folder of the same files to check another export.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.cli import main
from lpac_physics.comm.graph import Graph
from lpac_physics.policy.coveragecontrol import (
    architecture_of,
    from_coveragecontrol,
    inputs_from_coveragecontrol,
    load_state_dict,
    to_coveragecontrol,
)
from lpac_physics.policy.distributed import distributed_forward
from lpac_physics.policy.graph_filter import shift_operator
from lpac_physics.policy.inference import InferenceModel
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import Policy, PolicyFileError, load_policy, save_policy

FIXTURE = Path(
    os.environ.get("LPAC_CC_FIXTURE")
    or Path(__file__).parent / "data" / "lpac_coveragecontrol_seed7"
)

pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def state() -> dict[str, torch.Tensor]:
    return load_state_dict(FIXTURE / "lpac_state_dict.pt")


@pytest.fixture(scope="module")
def cases() -> dict[str, np.ndarray]:
    with np.load(FIXTURE / "cases.npz") as z:
        return {k: z[k] for k in z.files}


def case_numbers(cases: dict[str, np.ndarray]) -> list[int]:
    return sorted(int(k[1:]) for k in cases if k.startswith("y"))


def our_inputs(cases: dict, c: int) -> tuple[torch.Tensor, ...]:
    maps, pos = inputs_from_coveragecontrol(torch.from_numpy(cases[f"x{c}"]),
                                            torch.from_numpy(cases[f"pos{c}"]))  # fmt: skip
    edge_index = torch.from_numpy(cases[f"edge_index{c}"]).long()
    return maps, pos, edge_index, shift_operator(edge_index, len(maps))


def graph_of(edge_index: torch.Tensor, n: int) -> Graph:
    a = np.zeros((n, n), dtype=bool)
    a[edge_index[1].numpy(), edge_index[0].numpy()] = True
    ptr = np.concatenate([[0], np.cumsum(a.sum(axis=1))]).astype(np.int64)
    idx = np.concatenate([np.flatnonzero(row) for row in a] or [[]]).astype(np.int64)
    return Graph(ptr, idx)


def test_the_architecture_is_read_from_the_weights(state):
    config = architecture_of(state)
    declared = json.loads((FIXTURE / "config.json").read_text())
    cnn, gnn = declared["model_config"]["CNNBackBone"], declared["model_config"]["GNNBackBone"]
    assert (config.cnn_layers, config.cnn_channels, config.cnn_kernel) == (
        cnn["NumLayers"], cnn["LatentSize"], cnn["KernelSize"])  # fmt: skip
    assert config.map_size_px == cnn["ImageSize"] and config.cnn_features == cnn["OutputDim"]
    assert (config.gnn_layers, config.hops, config.gnn_width) == (
        gnn["NumLayers"], gnn["NumHops"], gnn["LatentSize"])  # fmt: skip
    assert config.gnn_input == gnn["InputDim"]
    assert LPAC(config).num_parameters() == declared["num_parameters"]


def test_imported_network_reproduces_the_references_outputs(state, cases):
    policy = from_coveragecontrol(state)
    assert policy.action_mean == tuple(state["actions_mean"].double().tolist())
    assert policy.action_std == tuple(state["actions_std"].double().tolist())
    numbers = case_numbers(cases)
    assert len(numbers) >= 3
    for c in numbers:
        with torch.no_grad():
            got = policy.model(*our_inputs(cases, c))
        np.testing.assert_allclose(got.numpy(), cases[f"y{c}"], atol=1e-5, rtol=0,
                                   err_msg=f"case {c}")  # fmt: skip


def test_the_fast_and_the_distributed_forms_of_the_import_agree(state, cases):
    policy = from_coveragecontrol(state)
    fast = InferenceModel(policy.model, bf16=False)
    for c in case_numbers(cases):
        inputs = our_inputs(cases, c)
        np.testing.assert_allclose(fast(*inputs).numpy(), cases[f"y{c}"], atol=1e-5, rtol=0)
        graph = graph_of(inputs[2], len(inputs[0]))
        got, _ = distributed_forward(policy.model, inputs[0], inputs[1], graph)
        np.testing.assert_allclose(got.numpy(), cases[f"y{c}"], atol=1e-5, rtol=0)


def test_export_gives_back_the_same_state_dict(state):
    back = to_coveragecontrol(from_coveragecontrol(state))
    assert set(back) == set(state)
    for key, tensor in state.items():
        assert back[key].dtype == tensor.dtype, key
        assert torch.equal(back[key], tensor), key


def test_cli_import_flies_and_export_round_trips(state, cases, tmp_path: Path):
    out = tmp_path / "imported.pt"
    assert main(["policy", "import", "--from", "coveragecontrol",
                 str(FIXTURE / "lpac_state_dict.pt"), "--out", str(out)]) == 0  # fmt: skip
    policy = load_policy(out)
    with torch.no_grad():
        got = policy.model(*our_inputs(cases, 0))
    np.testing.assert_allclose(got.numpy(), cases["y0"], atol=1e-5, rtol=0)
    back = tmp_path / "back.pt"
    assert main(["policy", "export", str(out), "--to", "coveragecontrol", "--out",
                 str(back)]) == 0  # fmt: skip
    exported = torch.load(back, weights_only=True)
    assert all(torch.equal(exported[k], state[k]) for k in state)
    run = tmp_path / "run"
    assert main(["run", "--controller", f"lpac:{out}", "--steps", "3", "--out", str(run),
                 "--quiet"]) == 0  # fmt: skip
    summary = json.loads((run / "summary.json").read_text())
    assert len(summary["controllers"]) == 1
    (result,) = summary["controllers"].values()
    assert len(result["normalized_cost"]) == 4 and np.isfinite(result["normalized_cost"]).all()
    assert result["normalized_cost"][-1] != 1.0  # the imported network moves the robots


@pytest.mark.parametrize("damage, fragment", [
    (lambda s: s.pop("cnn_backbone.conv0.weight"), "no 'cnn_backbone.conv0.weight'"),
    (lambda s: s.pop("gnn_backbone.graph_conv_3.lins.2.weight"),
     "no 'gnn_backbone.graph_conv_3.lins.2.weight'"),
    (lambda s: s.update({"gnn_backbone.graph_conv_2.lins.1.weight": torch.zeros(128, 256)}),
     "gnn_backbone.graph_conv_2.lins.1.weight has shape (128, 256), but the architecture read "
     "from its first layers needs (256, 256)"),
    (lambda s: s.update({"gnn_backbone.graph_conv_1.lins.4.weight": torch.zeros(256, 256)}),
     "gnn_backbone.graph_conv_1.lins.4.weight"),
    (lambda s: s.update({"actions_std": torch.ones(3)}), "actions_std has shape (3,)"),
    (lambda s: s.update({"cnn_backbone.conv0.weight": torch.zeros(32, 3, 3, 3)}),
     "3 input channels"),
])  # fmt: skip
def test_a_state_dict_of_another_architecture_names_the_first_mismatch(state, damage, fragment):
    broken = dict(state)
    damage(broken)
    with pytest.raises(PolicyFileError) as err:
        from_coveragecontrol(broken, source="x.pt")
    assert fragment in str(err.value) and "x.pt" in str(err.value)


def test_hops_and_widths_come_from_the_weights():
    torch.manual_seed(0)
    config = LPACConfig(hops=2, gnn_layers=3, gnn_width=64, mlp_hidden=(16, 8))
    policy = Policy(LPAC(config).eval(), action_std=(1.5, 1.75))  # exact in float32
    again = from_coveragecontrol(to_coveragecontrol(policy))
    assert again.model.config == config and again.action_std == (1.5, 1.75)


def test_our_first_kind_of_network_has_no_coveragecontrol_form():
    relu = Policy(LPAC(LPACConfig(head="relu", position_offset=0.0)))
    with pytest.raises(PolicyFileError, match=re.escape("head = 'relu'")):
        to_coveragecontrol(relu)
    offset = Policy(LPAC(LPACConfig(position_offset=0.0)))
    with pytest.raises(PolicyFileError, match=re.escape("position_offset = 0.0")):
        to_coveragecontrol(offset)


def test_cli_bad_inputs_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    ours = tmp_path / "ours.pt"
    save_policy(Policy(LPAC(LPACConfig(head="relu"))), ours)
    cases = [
        (["policy", "import", "--from", "coveragecontrol", str(ours), "--out", "o.pt"],
         "holds no state_dict"),
        (["policy", "import", "--from", "coveragecontrol", str(tmp_path / "none.pt"), "--out",
          "o.pt"], "not found"),
        (["policy", "export", str(ours), "--to", "coveragecontrol", "--out", "o.pt"],
         "head = 'relu'"),
    ]  # fmt: skip
    for argv, fragment in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("lpac-physics: error: ") and err.count("\n") == 1, err
        assert fragment in err, (fragment, err)
    for argv in (["policy", "import", str(FIXTURE / "lpac_state_dict.pt"), "--out", "o.pt"],
                 ["policy", "export", str(ours), "--out", "o.pt"]):  # fmt: skip
        with pytest.raises(SystemExit) as code:
            main(argv)
        assert code.value.code == 2
        assert "required: --" in capsys.readouterr().err
    assert not Path("o.pt").exists()


def test_the_shipped_policy_has_a_coveragecontrol_form():
    from lpac_physics.sim.registry import SHIPPED_POLICY

    shipped = load_policy(SHIPPED_POLICY)
    back = from_coveragecontrol(to_coveragecontrol(shipped))
    assert back.model.config == shipped.model.config
    for (key, ours), theirs in zip(shipped.model.state_dict().items(),
                                   back.model.state_dict().values(), strict=True):  # fmt: skip
        assert torch.equal(ours, theirs), key
