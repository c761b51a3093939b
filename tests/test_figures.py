"""`lpac-physics figures EVAL_DIR`: the paper's evaluation figures from `eval` outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib import colors as mcolors
from matplotlib import image as mimage
from test_cli import SMALL_TOML

from lpac_physics.cli import main
from lpac_physics.config import BASELINE_NAMES
from lpac_physics.sim.eval_report import EvalReport, load_eval
from lpac_physics.viz.figures import (
    CurveStyle,
    curve_styles,
    lpac_policy_of,
    tick_label,
    write_eval_figures,
)

WORLDS, STEPS = 3, 12
FIGURES = ("cost", "best_count", "observed")


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("eval")
    (d / "small.toml").write_text(SMALL_TOML, encoding="utf-8")
    out = d / "out"
    args = ["eval", str(d / "small.toml"), "--worlds", str(WORLDS), "--steps", str(STEPS)]
    assert main([*args, "--workers", "1", "--out", str(out), "--quiet"]) == 0
    return out


def report(eval_dir: Path) -> dict[str, Any]:
    return json.loads((eval_dir / "eval.json").read_text(encoding="utf-8"))


def pixels_of(png: Path, hex_colour: str, tol: float = 0.02) -> int:
    """How many pixels of the image have this colour (lines and legend keys, not bands)."""
    rgb = mimage.imread(png)[..., :3]
    target = np.array(mcolors.to_rgb(hex_colour))
    return int((np.abs(rgb - target).max(axis=-1) < tol).sum())


# --------------------------------------------------------------------------- files


def test_figures_writes_the_three_figures_as_png_and_pdf(
    eval_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    assert main(["figures", str(eval_dir), "--out", str(out), "--format", "png",
                 "--format", "pdf"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    for stem in FIGURES:
        png, pdf = out / f"{stem}.png", out / f"{stem}.pdf"
        assert str(png) in printed and str(pdf) in printed
        image = mimage.imread(png)
        assert image.shape[0] >= 500 and image.shape[1] >= 800, image.shape  # readable
        assert image[..., :3].std() > 0.05  # not blank
        assert pdf.read_bytes()[:5] == b"%PDF-"
    assert not list(out.glob("*.tmp"))


def test_each_controller_is_drawn_in_the_papers_colour(eval_dir: Path, tmp_path: Path) -> None:
    assert main(["figures", str(eval_dir), "--out", str(tmp_path)]) == 0
    styles = curve_styles(BASELINE_NAMES)
    for name in BASELINE_NAMES:  # > 50: the legend key at least (C-CVT's line can hide)
        colour = styles[name].color
        assert pixels_of(tmp_path / "cost.png", colour) > 50, name
        assert pixels_of(tmp_path / "observed.png", colour) > 50, name
    assert pixels_of(tmp_path / "cost.png", styles["clairvoyant"].color) > 300
    # Clairvoyant is the reference, not ranked: it has no best-count line
    best = tmp_path / "best_count.png"
    assert pixels_of(best, styles["clairvoyant"].color) < 20
    assert pixels_of(best, styles["decentralized-cvt"].color) > 300  # drawn last, on top


def test_default_out_is_the_eval_folder_and_matches_evals_own_figures(
    eval_dir: Path, tmp_path: Path
) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(eval_dir, copy)
    originals = {stem: mimage.imread(copy / f"{stem}.png") for stem in FIGURES}
    for stem in FIGURES:
        (copy / f"{stem}.png").unlink()
    assert main(["figures", str(copy)]) == 0
    for stem in FIGURES:  # one plotting path for `eval` and `figures`
        np.testing.assert_array_equal(mimage.imread(copy / f"{stem}.png"), originals[stem])


# --------------------------------------------------------------------------- data


def test_curves_are_the_eval_json_and_the_per_world_statistics(eval_dir: Path) -> None:
    ev = load_eval(eval_dir)
    data = report(eval_dir)
    assert (ev.worlds, ev.steps, ev.seed, ev.dt_s) == (WORLDS, STEPS, 1000, 0.2)
    assert [c.name for c in ev.controllers] == list(BASELINE_NAMES)
    worlds = [json.loads(p.read_text()) for p in sorted((eval_dir / "worlds").glob("*.json"))]
    assert len(worlds) == WORLDS
    for c in ev.controllers:
        stored = data["controllers"][c.name]
        np.testing.assert_array_equal(c.mean_curve, stored["mean_curve"])
        np.testing.assert_array_equal(c.std_curve, stored["std_curve"])
        observed = np.array([w["controllers"][c.name]["observed_fraction"] for w in worlds])
        np.testing.assert_allclose(c.observed_mean_curve, observed.mean(axis=0), rtol=1e-12)
        assert c.observed_std_curve is not None
        np.testing.assert_allclose(c.observed_std_curve, observed.std(axis=0), rtol=1e-12,
                                   atol=1e-15)  # fmt: skip
        assert (c.best_count_curve is None) == (c.name == "clairvoyant")
        if c.best_count_curve is not None:
            assert np.all((c.best_count_curve >= 0) & (c.best_count_curve <= WORLDS))


def test_an_eval_from_before_observed_std_still_plots(eval_dir: Path, tmp_path: Path) -> None:
    data = report(eval_dir)
    for c in data["controllers"].values():
        del c["observed_std_curve"]
    ev = EvalReport.from_json(data)
    assert all(c.observed_std_curve is None for c in ev.controllers)
    written = write_eval_figures(ev, tmp_path)
    assert [p.name for p in written] == [f"{s}.png" for s in FIGURES]


def test_an_eval_from_before_lpac_policy_flew_the_shipped_file(eval_dir: Path) -> None:
    data = report(eval_dir)
    del data["lpac_policy"]
    assert EvalReport.from_json(data).lpac_policy == ""


def test_only_clairvoyant_gives_no_best_count_figure(eval_dir: Path, tmp_path: Path) -> None:
    data = report(eval_dir)
    data["controllers"] = {"clairvoyant": data["controllers"]["clairvoyant"]}
    written = write_eval_figures(EvalReport.from_json(data), tmp_path, ("pdf",))
    assert [p.name for p in written] == ["cost.pdf", "observed.pdf"]
    assert not (tmp_path / "best_count.pdf").exists()


def test_unknown_format_is_refused(eval_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"'svg'.*png"):
        write_eval_figures(load_eval(eval_dir), tmp_path, ("svg",))


def test_styles_follow_the_paper_and_name_policy_files() -> None:
    names = [*BASELINE_NAMES, "lpac", "lpac:runs/train/best.pt", "lpac:/tmp/other/p.pt"]
    styles = curve_styles(names)
    assert [styles[n].label for n in names] == [
        "Clairvoyant", "Centralized CVT", "Decentralized CVT", "LPAC-K3 (shipped)",
        "LPAC (train/best.pt)", "LPAC (other/p.pt)",
    ]  # fmt: skip
    assert len({s.color for s in styles.values()}) == len(names)
    # without the shipped policy, the first policy file gets LPAC's blue
    alone = curve_styles(["clairvoyant", "lpac:x/best.pt"])
    assert alone["lpac:x/best.pt"].color == curve_styles(["lpac"])["lpac"].color


def test_lpac_is_labelled_with_the_scenarios_policy_file_where_one_is_set() -> None:
    shipped = curve_styles(["lpac"])["lpac"]
    flown = curve_styles(["lpac"], "/repo/assets/lpac-r512/policy.pt")["lpac"]
    assert flown == CurveStyle("LPAC (lpac-r512/policy.pt)", shipped.color)
    assert curve_styles(["lpac"], lpac_policy_of(["", ""]))["lpac"] == shipped
    assert lpac_policy_of(["a/p.pt", "a/p.pt"]) == "a/p.pt"
    varied = curve_styles(["lpac"], lpac_policy_of(["a/p.pt", "b/p.pt"]))["lpac"]
    assert varied.label == "LPAC (run.policy_file)"


# --------------------------------------------------------------------------- bad input


def _break(d: Path, case: str) -> tuple[Path, list[str]]:
    """A broken copy of an eval folder, and fragments its one error line must contain."""
    eval_json = d / "eval.json"
    data = report(d)
    if case == "missing folder":
        shutil.rmtree(d)
        return d, [str(d), "not found", "lpac-physics eval --out"]
    if case == "no eval.json":
        eval_json.unlink()
        return d, [str(d), "no eval.json", "lpac-physics eval --out"]
    if case == "truncated json":
        eval_json.write_text(eval_json.read_text()[:200])
        return d, [str(eval_json), "not valid JSON", "rerun `lpac-physics eval`"]
    if case == "not an object":
        eval_json.write_text("[1, 2]")
        return d, [str(eval_json), "not a JSON object"]
    if case == "missing field":
        del data["controllers"]["centralized-cvt"]["std_curve"]
    elif case == "wrong length":
        data["controllers"]["clairvoyant"]["observed_mean_curve"].pop()
        return _dump(eval_json, data), [
            str(eval_json), "controllers.clairvoyant.observed_mean_curve", f"{STEPS} values",
        ]  # fmt: skip
    elif case == "no controllers":
        data["controllers"] = {}
        return _dump(eval_json, data), [str(eval_json), "'controllers' is empty"]
    elif case == "no dt":
        del data["dt_s"]
        return _dump(eval_json, data), [str(eval_json), "'dt_s'"]
    return _dump(eval_json, data), [str(eval_json), "controllers.centralized-cvt", "std_curve"]


def _dump(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(json.dumps(data))
    return path.parent


BAD = ["missing folder", "no eval.json", "truncated json", "not an object", "missing field",
       "wrong length", "no controllers", "no dt"]  # fmt: skip


@pytest.mark.parametrize("case", BAD)
def test_a_bad_eval_folder_is_one_clear_error_line(
    case: str, eval_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "broken"
    shutil.copytree(eval_dir, copy)
    for stem in FIGURES:
        (copy / f"{stem}.png").unlink()
    target, fragments = _break(copy, case)
    assert main(["figures", str(target), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lpac-physics: error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert not (tmp_path / "figs").exists()  # nothing half made


def test_a_grid_value_is_a_short_tick_label():
    assert tick_label(512.0) == "512" and tick_label(32) == "32"
    assert tick_label("../lpac_physics/assets/lpac-k3-study/policy.pt") == "lpac-k3-study/policy.pt"
    assert tick_label("comm-range/r256.pt") == "comm-range/r256.pt"
    assert tick_label([{"robot": 1, "kind": "stop"}, {"robot": 2, "kind": "stop"},
                       {"robot": 3, "kind": "vanish"}]) == "2 stop + 1 vanish"  # fmt: skip
    assert tick_label([]) == "none"


def test_an_axis_of_files_of_one_folder_is_labelled_by_their_names():
    from lpac_physics.sim.sweep import Axis
    from lpac_physics.viz.figures import _axis_ticks

    cities = Axis(("world.points_file",), (("traffic-lights/city-00.csv",),
                                           ("traffic-lights/city-01.csv",)))  # fmt: skip
    assert _axis_ticks(cities) == ["city-00", "city-01"]
    ranges = Axis(("comm.range_m", "run.policy_file"),
                  ((128.0, "../lpac_physics/assets/lpac-k3-study/policy.pt"),
                   (256.0, "comm-range/r256.pt")))  # fmt: skip
    assert _axis_ticks(ranges) == ["128 / lpac-k3-study/policy.pt", "256 / comm-range/r256.pt"]
    noise = Axis(("physics.gps_noise_sigma_m",), ((0.5,), (1.5,), (2.5,)))
    assert _axis_ticks(noise) == ["0.5", "1.5", "2.5"]
