"""The policy commands end to end: ``generate`` -> ``train`` -> ``eval`` / ``run`` with
``--controller lpac:PATH``, and their errors (exit 2, one line)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from test_policy_file import flip_bits_inside_the_largest_member

from lpac_physics.cli import main
from lpac_physics.config import from_toml
from lpac_physics.learning.dataset import chunk_path, load_chunk, load_dataset
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import load_policy

# comm.range_m covers the whole world, so the graph always has edges (an edgeless graph crashes
# the LPAC controller: see test_lpac_runs_a_single_robot)
TINY_TOML = """\
name = "tiny"
seed = 2

[world]
size_m = 128.0
num_features = 3

[robots]
count = 4

[comm]
range_m = 192.0

[run]
steps = 12
"""
PNG = b"\x89PNG\r\n\x1a\n"


pytestmark = pytest.mark.usefixtures("single_threaded")


def one_error_line(capsys: pytest.CaptureFixture[str], *fragments: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("lpac-physics: error: "), err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    return err


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """generate (3 worlds) and train (1 epoch, 4 samples, fp32) once for the module."""
    d = tmp_path_factory.mktemp("cli")
    toml = d / "tiny.toml"
    toml.write_text(TINY_TOML, encoding="utf-8")
    data, train = d / "data", d / "train"
    gen = ["generate", str(toml), "--out", str(data), "--worlds", "3", "--every", "4"]
    assert main([*gen, "--seed", "4", "--workers", "1", "--quiet"]) == 0
    args = ["train", str(data), "--out", str(train), "--epochs", "1", "--max-samples", "4"]
    assert main([*args, "--precision", "fp32", "--batch", "2", "--quiet"]) == 0
    return {"dir": d, "toml": toml, "data": data, "train": train, "best": train / "best.pt"}


def test_generate_writes_the_dataset(pipeline):
    data = pipeline["data"]
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["spec"]["worlds"] == 3 and manifest["spec"]["seed"] == 4
    assert manifest["spec"]["every"] == 4
    stored = from_toml(manifest["scenario"])
    assert stored.robots.count == 4
    assert stored.world.size_m == 128.0
    chunk = load_chunk(data / "world-000002.npz")
    assert chunk["steps"][:4].tolist() == [0, 4, 8, 12]
    assert chunk["positions"].shape[1:] == (4, 2)
    assert len(load_dataset(data)) == sum(
        len(load_chunk(data / f"world-{w:06d}.npz")["steps"]) for w in range(3)
    )


def test_generate_again_resumes_and_reports(pipeline, capsys: pytest.CaptureFixture[str]):
    toml, data = pipeline["toml"], pipeline["data"]
    code = main(["generate", str(toml), "--out", str(data), "--worlds", "3", "--every", "4",
                 "--seed", "4", "--workers", "1"])  # fmt: skip
    assert code == 0
    assert capsys.readouterr().out.startswith("0 worlds generated (3 in ")


def test_generate_episode_options_and_the_data_command(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    fixed = tmp_path / "fixed"
    assert main(["generate", str(pipeline["toml"]), "--out", str(fixed), "--worlds", "2",
                 "--episode", "fixed", "--converged-samples", "3", "--workers", "1",
                 "--quiet"]) == 0  # fmt: skip
    spec = json.loads((fixed / "manifest.json").read_text())["spec"]
    assert spec["episode"] == "fixed" and spec["converged_samples"] == 3
    assert main(["data", str(fixed), "--json"]) == 0
    before = json.loads(capsys.readouterr().out)
    assert before["samples"] == len(load_dataset(fixed)) and before["duplicate_samples"] >= 4
    cut = tmp_path / "cut"
    assert main(["data", str(fixed), "--until-converged", "--out", str(cut)]) == 0
    line = capsys.readouterr().out
    assert line.startswith(f"{cut}: ") and line.endswith("0 duplicated states\n")
    assert main(["data", str(fixed), "--out", str(tmp_path / "x")]) == 2
    one_error_line(capsys, "--until-converged")
    wide = tmp_path / "wide"
    assert main(["data", str(cut), "--comm-range-m", "300", "--out", str(wide)]) == 0
    assert capsys.readouterr().out.startswith(f"{wide}: ")
    assert float(load_chunk(chunk_path(wide, 0))["comm_range_m"]) == 300.0
    assert main(["data", str(fixed), "--until-converged", "--comm-range-m", "300", "--out",
                 str(tmp_path / "y")]) == 2  # fmt: skip
    one_error_line(capsys, "one of --until-converged and --comm-range-m")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    assert main(["data", str(tmp_path / "none")]) == 2
    one_error_line(capsys, "manifest.json is missing")


def test_train_on_an_unfinished_dataset_says_so(pipeline, tmp_path: Path, capsys):
    partial = tmp_path / "partial"
    shutil.copytree(pipeline["data"], partial)
    (partial / "world-000001.npz").unlink()
    args = ["train", str(partial), "--out", str(tmp_path / "t"), "--epochs", "1",
            "--max-samples", "2", "--precision", "fp32", "--batch", "2", "--quiet"]  # fmt: skip
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"warning: {partial} lacks 1 of its worlds (e.g. world 1)" in err


def test_train_writes_a_loadable_policy_and_curves(pipeline):
    train = pipeline["train"]
    policy = load_policy(pipeline["best"])
    assert policy.model.config == LPACConfig()
    assert policy.info["epochs_done"] == 1
    assert policy.info["spec"]["max_samples"] == 4 and policy.info["spec"]["bf16"] is False
    lines = (train / "losses.csv").read_text().splitlines()
    assert lines[0].startswith("epoch,train_loss,val_loss") and len(lines) == 2
    assert (train / "losses.png").read_bytes()[:8] == PNG
    assert (train / "checkpoint.pt").is_file()
    assert torch.load(pipeline["best"], weights_only=True)["format"] == "lpac-physics/policy"


def test_train_from_a_cnn_with_its_batchnorm_re_estimated(pipeline, tmp_path: Path):
    args = ["train", str(pipeline["data"]), "--mode", "frozen-cnn", "--init-cnn",
            str(pipeline["best"]), "--epochs", "1", "--max-samples", "2", "--precision", "fp32",
            "--batch", "2", "--quiet"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "as-is")]) == 0
    assert main([*args, "--recompute-cnn-batchnorm", "--out", str(tmp_path / "re")]) == 0
    source = load_policy(pipeline["best"]).model.cnn.features[1]
    as_is = load_policy(tmp_path / "as-is" / "best.pt")
    re = load_policy(tmp_path / "re" / "best.pt")
    assert as_is.info["cnn_batchnorm"] is None
    assert re.info["cnn_batchnorm"].startswith("re-estimated on the maps of")
    assert torch.equal(as_is.model.cnn.features[1].running_mean, source.running_mean)
    assert not torch.equal(re.model.cnn.features[1].running_mean, source.running_mean)
    assert torch.equal(re.model.cnn.features[0].weight, as_is.model.cnn.features[0].weight)


def test_train_reports_what_it_does(pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    args = ["train", str(pipeline["data"]), "--out", str(tmp_path / "t"), "--epochs", "1"]
    args += ["--max-samples", "2", "--precision", "fp32", "--hops", "1", "--no-positions"]
    assert main(args) == 0
    out = capsys.readouterr().out
    n = LPAC(LPACConfig(hops=1, positions=False)).num_parameters()
    assert f"training {n:,} parameters" in out
    assert "epoch   1: train " in out and "best policy: " in out and "resuming" not in out
    assert load_policy(tmp_path / "t" / "best.pt").model.config == LPACConfig(
        hops=1, positions=False
    )
    args[args.index("--epochs") + 1] = "2"
    assert main(args) == 0
    assert "; resuming at epoch 2, batch 0" in capsys.readouterr().out


def test_eval_with_clairvoyant_and_the_trained_policy(pipeline, tmp_path: Path):
    out = tmp_path / "eval"
    lpac = f"lpac:{pipeline['best']}"
    args = ["eval", str(pipeline["toml"]), "--controller", "clairvoyant", "--controller", lpac]
    assert main([*args, "--worlds", "2", "--steps", "5", "--workers", "1", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    report = json.loads((out / "eval.json").read_text())
    assert list(report["controllers"]) == ["clairvoyant", lpac]
    assert report["worlds"] == 2 and report["steps"] == 5 and report["seed"] == 1000
    c = report["controllers"]
    assert c["clairvoyant"]["ratio_to_clairvoyant"] == 1.0
    assert c[lpac]["ratio_to_clairvoyant"] == pytest.approx(
        c[lpac]["final_mean"] / c["clairvoyant"]["final_mean"]
    )
    assert len(c[lpac]["mean_curve"]) == 6
    assert c[lpac]["best_count_curve"] == [2] * 6  # the only rival is always the best one
    for name in ("cost.png", "best_count.png", "observed.png"):
        assert (out / name).read_bytes()[:8] == PNG


def test_eval_prints_the_table(pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "eval"
    args = ["eval", str(pipeline["toml"]), "--controller", "clairvoyant", "--controller",
            "decentralized-cvt", "--worlds", "1", "--steps", "2", "--workers", "1", "--seed",
            "3", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "controller" in text and "clairvoyant" in text and "decentralized-cvt" in text
    assert f"wrote {out}/eval.json" in text
    assert json.loads((out / "eval.json").read_text())["seed"] == 3
    # the same folder with other settings (another seed; the number of worlds may differ): exit 2
    assert main([*args[:-4], "--seed", "4", "--out", str(out), "--quiet"]) == 2
    one_error_line(capsys, "other settings")
    assert main([*args, "--worlds", "2", "--quiet"]) == 0  # the same folder, one world more
    assert json.loads((out / "eval.json").read_text())["worlds"] == 2


def test_run_with_the_trained_policy(pipeline, tmp_path: Path):
    out = tmp_path / "run"
    lpac = f"lpac:{pipeline['best']}"
    args = ["run", str(pipeline["toml"]), "--controller", lpac, "--steps", "5"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["controllers"]) == [lpac]
    cost = summary["controllers"][lpac]["normalized_cost"]
    assert len(cost) == 6 and cost[0] == 1.0 and all(np.isfinite(cost))
    assert (out / "cost.png").read_bytes()[:8] == PNG
    # the robots moved (the network's commands were applied)
    from lpac_physics.config import load_scenario
    from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

    s = load_scenario(pipeline["toml"])
    world_rng, robots_rng = scenario_rngs(s.seed)
    starts = initial_positions(s, build_field(s, world_rng), robots_rng)
    final = np.array(summary["controllers"][lpac]["final_positions"])
    assert np.abs(final - starts).max() > 1e-3


# --------------------------------------------------------------------------- errors
def test_missing_policy_file(pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    missing = tmp_path / "nope.pt"
    for cmd in (["run"], ["eval", "--worlds", "1", "--workers", "1"]):
        args = [*cmd, str(pipeline["toml"]), "--controller", f"lpac:{missing}", "--steps", "1"]
        assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
        one_error_line(capsys, "policy file not found", str(missing))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_corrupted_policy_file(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
):
    bad = tmp_path / "bad.pt"
    data = pipeline["best"].read_bytes()
    bad.write_bytes({"truncated": data[: len(data) // 2], "garbage": b"\x00" * 999,
                     "empty": b""}[damage])  # fmt: skip
    args = ["run", str(pipeline["toml"]), "--controller", f"lpac:{bad}", "--steps", "1"]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    one_error_line(capsys, str(bad), "corrupted or truncated")
    assert not (tmp_path / "o" / "summary.json").exists()


def test_policy_of_another_architecture(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    payload = torch.load(pipeline["best"], weights_only=True)
    payload["architecture"]["hops"] = 2
    bad = tmp_path / "k2.pt"
    torch.save(payload, bad)
    args = ["run", str(pipeline["toml"]), "--controller", f"lpac:{bad}", "--steps", "1"]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    one_error_line(capsys, str(bad), "do not match the architecture", "gnn.0.lins.3.weight")


@pytest.mark.parametrize("cmd", ["run", "eval"])
def test_unknown_controller_suggests_lpac(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str], cmd: str
):
    args = [cmd, str(pipeline["toml"]), "--controller", "lpca", "--steps", "1"]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    one_error_line(capsys, "'lpca'", "did you mean 'lpac'?")


def test_train_on_a_folder_that_is_not_a_dataset(tmp_path: Path, capsys):
    assert main(["train", str(tmp_path), "--out", str(tmp_path / "t"), "--quiet"]) == 2
    one_error_line(capsys, "manifest.json is missing")


def test_train_resume_with_other_settings(pipeline, capsys: pytest.CaptureFixture[str]):
    args = ["train", str(pipeline["data"]), "--out", str(pipeline["train"]), "--epochs", "1"]
    args += ["--max-samples", "4", "--precision", "fp32", "--batch", "2", "--lr", "0.01"]
    assert main(args) == 2
    one_error_line(capsys, "other settings", "lr")


def test_train_with_a_corrupted_checkpoint(pipeline, tmp_path: Path, capsys):
    out = tmp_path / "t"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"broken")
    args = ["train", str(pipeline["data"]), "--out", str(out), "--precision", "fp32", "--quiet"]
    assert main(args) == 2
    err = one_error_line(capsys, "checkpoint.pt is corrupted")
    assert "weights_only" not in err  # torch's advice would run the file's code


def test_train_with_flipped_bits_inside_its_checkpoint_names_the_member(
    pipeline, tmp_path: Path, capsys
):
    """torch.load does not check a zip's CRC-32s: the flipped weights would resume silently."""
    out = tmp_path / "t"
    shutil.copytree(pipeline["train"], out)
    member = flip_bits_inside_the_largest_member(out / "checkpoint.pt")
    args = ["train", str(pipeline["data"]), "--out", str(out), "--epochs", "2", "--max-samples",
            "4", "--precision", "fp32", "--batch", "2", "--quiet"]  # fmt: skip
    assert main(args) == 2
    one_error_line(capsys, f"{member} does not match its checksum")


def test_generate_into_a_dataset_of_other_settings(pipeline, capsys: pytest.CaptureFixture[str]):
    args = ["generate", str(pipeline["toml"]), "--out", str(pipeline["data"]), "--worlds", "3"]
    assert main([*args, "--every", "5", "--seed", "4", "--workers", "1", "--quiet"]) == 2
    one_error_line(capsys, "other settings")


def test_pickled_module_is_refused_in_one_line(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    bad = tmp_path / "module.pt"
    torch.save(LPAC(LPACConfig(cnn_channels=4, gnn_width=8, gnn_layers=1)), bad)
    args = ["run", str(pipeline["toml"]), "--controller", f"lpac:{bad}", "--steps", "1"]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = one_error_line(capsys, str(bad))
    assert "\x1b[" not in err


def test_lpac_runs_a_single_robot(pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    toml = tmp_path / "one.toml"
    toml.write_text(TINY_TOML.replace("count = 4", "count = 1"), encoding="utf-8")
    out = tmp_path / "o"
    code = main(["run", str(toml), "--controller", f"lpac:{pipeline['best']}", "--steps", "2",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert (out / "summary.json").is_file()


def test_policy_shows_a_file_and_writes_a_copy_with_a_stop_speed(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    best = pipeline["best"]
    assert main(["policy", str(best), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["stop_speed_mps"] == 0.0 and shown["parameters"] == 1806210
    out = tmp_path / "stop.pt"
    assert main(["policy", str(best), "--stop-speed", "1.5", "--out", str(out),
                 "--why", "selection worlds"]) == 0  # fmt: skip
    assert "stop_speed_mps: 1.5" in capsys.readouterr().out
    copy, original = load_policy(out), load_policy(best)
    assert copy.stop_speed_mps == 1.5 and original.stop_speed_mps == 0.0
    assert copy.info["stop_speed_history"] == [
        {"stop_speed_mps": 1.5, "from": str(best), "why": "selection worlds"}
    ]
    for a, b in zip(copy.model.state_dict().values(), original.model.state_dict().values(),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--stop-speed", "1"], "give it a path with --out"),
        (["--out", "x.pt"], "--out needs a change"),
        (["--remove-bias", "nowhere"], "give it a path with --out"),
        (["--remove-bias", "nowhere", "--out", "x.pt"], "nowhere"),
        (["--remove-bias", "DATA", "--bias-samples", "0", "--out", "x.pt"], "at least 1 sample"),
        (["--stop-speed", "nan", "--out", "x.pt"], "must be a finite speed >= 0"),
        (["--stop-speed", "-2", "--out", "x.pt"], "must be a finite speed >= 0"),
    ],
)
def test_policy_bad_arguments_write_nothing(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra, fragment
):
    args = [a.replace("x.pt", str(tmp_path / "x.pt")).replace("DATA", str(pipeline["data"]))
            for a in extra]  # fmt: skip
    assert main(["policy", str(pipeline["best"]), *args]) == 2
    one_error_line(capsys, fragment)
    assert not (tmp_path / "x.pt").exists()


def test_policy_remove_bias_writes_a_network_with_no_constant_part(
    pipeline, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    from lpac_physics.learning.equivariance import symmetric_outputs, symmetry_bias

    best, out = pipeline["best"], tmp_path / "unbiased.pt"
    args = ["policy", str(best), "--remove-bias", str(pipeline["data"]), "--out", str(out)]
    assert main([*args, "--stop-speed", "0.5"]) == 0
    assert "removed a constant" in capsys.readouterr().out
    data = load_dataset(pipeline["data"])
    samples = np.arange(len(data))  # fewer than --bias-samples: all of them were used
    before = symmetry_bias(symmetric_outputs(load_policy(best), data, samples))
    fixed = load_policy(out)
    assert fixed.stop_speed_mps == 0.5
    record = fixed.info["symmetry_bias_removed"]
    assert record["samples"] == len(data)
    np.testing.assert_allclose(record["bias_mps"], before, atol=1e-6)
    assert np.abs(before).max() > 1e-3  # an untrained-ish network does have one
    np.testing.assert_allclose(symmetry_bias(symmetric_outputs(fixed, data, samples)), 0.0,
                               atol=1e-5)  # fmt: skip
