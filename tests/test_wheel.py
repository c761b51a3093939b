"""The package as a user installs it: a wheel built from the source, installed apart from the
repository, runs the shipped policy and flies the shipped quadrotor from a folder elsewhere."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import lpac_physics

ROOT = Path(__file__).resolve().parents[1]
SMALL = """
name = "wheel-check"
[world]
size_m = 128.0
num_features = 3
[robots]
count = 4
[comm]
range_m = 64.0
[run]
steps = 10
controllers = ["clairvoyant"]
backend = "mujoco"
"""

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder holding only the installed wheel (its dependencies come from this venv)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # a copy, so the build writes nothing into the repository
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, source / name)
    shutil.copytree(ROOT / "lpac_physics", source / "lpac_physics",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))  # fmt: skip
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"),
                    str(source)], check=True, capture_output=True)  # fmt: skip
    (wheel,) = (tmp / "dist").glob("lpac_physics-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(tmp / "site"), str(wheel)],
                   check=True, capture_output=True)  # fmt: skip
    return tmp


def cli(installed: Path, *args: str) -> subprocess.CompletedProcess:
    elsewhere = installed / "elsewhere"
    elsewhere.mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(installed / "site")}
    return subprocess.run([sys.executable, "-m", "lpac_physics.cli", *args], cwd=elsewhere,
                          env=env, capture_output=True, text=True, timeout=600)  # fmt: skip


def test_the_wheel_carries_the_policy_the_model_and_the_cards(installed: Path) -> None:
    (wheel,) = (installed / "dist").glob("lpac_physics-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("lpac_physics/assets/lpac-k3/policy.pt", "lpac_physics/assets/lpac-k3/README.md",
                 "lpac_physics/assets/quadrotor/quadrotor.xml",
                 "lpac_physics/assets/quadrotor/README.md", "lpac_physics/py.typed"):  # fmt: skip
        assert name in names


def test_the_installed_package_runs_the_shipped_policy_outside_the_repository(
    installed: Path,
) -> None:
    where = cli(installed, "--version")
    assert where.stdout.strip() == f"lpac-physics {lpac_physics.__version__}", where.stderr
    probe = subprocess.run(
        [sys.executable, "-c", "import lpac_physics; print(lpac_physics.__file__)"],
        cwd=installed, env={**os.environ, "PYTHONPATH": str(installed / "site")},
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert Path(probe.stdout.strip()).is_relative_to(installed / "site")
    done = cli(installed, "run", "--controller", "lpac", "--steps", "50", "--out", "out")
    assert done.returncode == 0, done.stderr
    assert (installed / "elsewhere" / "out" / "summary.json").is_file()


def test_the_installed_package_flies_the_shipped_quadrotor(installed: Path) -> None:
    scenario = installed / "elsewhere" / "small.toml"
    scenario.parent.mkdir(exist_ok=True)
    scenario.write_text(SMALL)
    done = cli(installed, "run", str(scenario), "--out", "mujoco")
    assert done.returncode == 0, done.stderr
    assert "clairvoyant" in done.stdout
