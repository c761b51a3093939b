"""``scripts/gpu_recipe.py``, the prepared GPU command, end to end at a tiny size on the CPU."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from test_cli_policy import TINY_TOML

from lpac_physics.policy.policy_file import load_policy

SCRIPT = Path(__file__).parents[1] / "scripts" / "gpu_recipe.py"

pytestmark = pytest.mark.usefixtures("single_threaded")


def load_script():
    spec = importlib.util.spec_from_file_location("gpu_recipe", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_recipe_generates_trains_and_resumes(tmp_path: Path, capsys):
    toml = tmp_path / "tiny.toml"
    toml.write_text(TINY_TOML)
    out = tmp_path / "out"
    argv = ["--out", str(out), "--scenario", str(toml), "--worlds", "3", "--workers", "1",
            "--epochs", "2", "--batch", "4", "--device", "cpu", "--precision", "fp32"]  # fmt: skip
    recipe = load_script()
    assert recipe.main(argv) == 0
    printed = capsys.readouterr().out
    assert "data: 3 worlds generated" in printed and "epoch   2:" in printed
    spec = json.loads((out / "data" / "manifest.json").read_text())["spec"]
    assert spec["episode"] == "until-converged" and spec["worlds"] == 3
    for epoch in (1, 2):
        policy = load_policy(out / "train" / f"epoch-{epoch:03d}.pt")
        assert policy.model.num_parameters() == 1_806_210
    info = load_policy(out / "train" / "best.pt").info
    assert info["spec"]["batch_samples"] == 4 and info["spec"]["ema_decay"] == 0.999
    assert recipe.main(argv) == 0  # resumed: nothing left to do
    again = capsys.readouterr().out
    assert "data: 0 worlds generated" in again and "epoch   2:" in again
