"""Bad input across the commands: every mistyped scenario key gets its closest valid key, a
missing file is named by its path, and a bad controller fails before anything runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from lpac_physics.cli import main
from lpac_physics.config import schema_rows

KEYS = [row[0] for row in schema_rows()]


def typo(word: str) -> str:
    """The word with two neighbouring letters swapped near its middle (a common slip)."""
    i = max(1, len(word) // 2 - 1)
    if word[i] == word[i + 1]:
        i -= 1
    return word[:i] + word[i + 1] + word[i] + word[i + 2 :]


def toml_with(key: str, value: str = "1") -> str:
    section, _, name = key.rpartition(".")
    if section.endswith("[0]"):  # an entry of an array of tables, [[faults]]
        return f"[[{section[:-3]}]]\n{name} = {value}\n"
    return (f"[{section}]\n" if section else "") + f"{name} = {value}\n"


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("lpac-physics: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("key", KEYS)
def test_every_mistyped_key_gets_the_closest_valid_key(
    key: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = key.replace("[]", "[0]")  # the first [[faults]] entry
    section, _, name = key.rpartition(".")
    wrong = f"{section + '.' if section else ''}{typo(name)}"
    assert wrong != key
    path = tmp_path / "typo.toml"
    path.write_text(toml_with(wrong), encoding="utf-8")
    assert main(["run", str(path), "--steps", "1", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = one_error_line(capsys)
    assert f"unknown key '{wrong}'; did you mean '{key}'?" in err
    assert str(path) in err


@pytest.mark.parametrize("section", ["world", "robots", "sensor", "comm", "control", "physics"])
def test_a_mistyped_section_gets_the_closest_section(
    section: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "typo.toml"
    path.write_text(f"[{typo(section)}]\n", encoding="utf-8")
    assert main(["run", str(path), "--quiet"]) == 2
    assert f"did you mean '{section}'?" in one_error_line(capsys)


@pytest.mark.parametrize(
    ("key", "name"),
    [("world.idf_file", "nope.npy"), ("world.features_file", "nope.json"),
     ("world.points_file", "nope.csv"), ("robots.positions_file", "nope.txt")],
)  # fmt: skip
def test_a_missing_file_named_in_a_scenario_is_reported_by_its_resolved_path(
    key: str, name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "s.toml"
    path.write_text(toml_with(key, f'"{name}"'), encoding="utf-8")
    assert main(["run", str(path), "--steps", "1", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = one_error_line(capsys)
    assert str(tmp_path / name) in err and "not found" in err  # relative to the scenario file


def test_a_missing_policy_fails_before_any_controller_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, policy = tmp_path / "o", tmp_path / "missing.pt"
    args = ["--controller", "clairvoyant", "--controller", f"lpac:{policy}", "--steps", "2"]
    assert main(["run", *args, "--out", str(out), "--quiet"]) == 2
    assert str(policy) in one_error_line(capsys)
    assert not out.exists()  # Clairvoyant did not run first
    assert main(["eval", *args, "--worlds", "1", "--out", str(out), "--quiet"]) == 2
    assert str(policy) in one_error_line(capsys)
    assert not out.exists()


def test_a_scenario_policy_file_is_checked_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = tmp_path / "s.toml", tmp_path / "o"
    path.write_text('[run]\ncontrollers = ["clairvoyant", "lpac"]\npolicy_file = "nope.pt"\n',
                    encoding="utf-8")  # fmt: skip
    assert main(["run", str(path), "--steps", "1", "--out", str(out), "--quiet"]) == 2
    err = one_error_line(capsys)
    assert str(tmp_path / "nope.pt") in err and "not found" in err  # relative to the file
    assert main(["run", str(path), "--controller", "clairvoyant", "--steps", "1", "--out",
                 str(out), "--quiet"]) == 2  # fmt: skip
    assert "run.policy_file" in one_error_line(capsys)  # a key with no effect
    assert not out.exists()


@pytest.mark.parametrize("command", ["run", "eval", "generate"])
def test_a_missing_scenario_file_is_named(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.toml"
    extra = ["--worlds", "1"] if command != "run" else []
    assert main([command, str(missing), *extra, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = one_error_line(capsys)
    assert str(missing) in err and "not found" in err


def test_a_missing_dataset_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no-data"
    assert main(["train", str(missing), "--out", str(tmp_path / "t"), "--quiet"]) == 2
    err = one_error_line(capsys)
    assert str(missing) in err and "lpac-physics generate --out" in err
    assert not (tmp_path / "t").exists(), "a failed train must not leave an empty output folder"


def test_a_key_in_the_wrong_section_gets_its_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[world]\ncount = 3\n", encoding="utf-8")
    assert main(["run", str(path), "--quiet"]) == 2
    assert "unknown key 'world.count'; did you mean 'robots.count'?" in one_error_line(capsys)
