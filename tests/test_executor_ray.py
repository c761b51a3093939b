"""``--executor ray``: the same worlds on a real Ray cluster started on 127.0.0.1, bit for bit
the local backend's, surviving a killed worker; a cluster that does not answer fails first."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lpac_physics.cli import main
from lpac_physics.parallel import SerialMap, make_parallel_map
from lpac_physics.sim.sweep import load_sweep, run_sweep

ray = pytest.importorskip("ray")

SWEEP = """\
[sweep]
controllers = ["clairvoyant", "decentralized-cvt"]
worlds = {worlds}
steps = {steps}
seed = 5
[grid]
"robots.count" = [3, 4]
"world.size_m" = [96.0]
"world.num_features" = [3]
"sensor.fov_m" = [16.0]
"comm.range_m" = [40.0]
"control.local_window_m" = [48.0]
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_cli() -> str:
    return str(Path(sys.executable).with_name("ray"))


@pytest.fixture(scope="module")
def cluster():
    """A head node on 127.0.0.1 with 2 CPUs, stopped after the module's tests."""
    port = free_port()
    # no token authentication, even where an earlier local `--executor ray` left a token in
    # ~/.ray (Ray 2.60 then turns it on for `ray start`, and a client given an address does not)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}
    subprocess.run(
        [ray_cli(), "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
         "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"],
        check=True, capture_output=True, env=env, timeout=120,
    )  # fmt: skip
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_cli(), "stop", "--force"], capture_output=True, env=env, timeout=120)


def write(tmp: Path, worlds: int = 2, steps: int = 8) -> Path:
    path = tmp / "sweep.toml"
    path.write_text(SWEEP.format(worlds=worlds, steps=steps), encoding="utf-8")
    return path


def finals(report) -> list[np.ndarray]:
    return [c.final_per_world for r in report.reports for c in r.controllers]


@pytest.mark.slow
def test_sweep_on_a_cluster_equals_the_local_one(cluster, tmp_path):
    spec = load_sweep(write(tmp_path))
    ray_map = make_parallel_map(2, "ray", cluster)
    try:
        on_ray = run_sweep(tmp_path / "ray", spec, ray_map, progress=False)
    finally:
        ray_map.close()
    local = run_sweep(tmp_path / "local", spec, SerialMap(), progress=False)
    for a, b in zip(finals(on_ray), finals(local), strict=True):
        np.testing.assert_array_equal(a, b)
    for cell in spec.cells:  # the per-world files, byte for byte but the wall times
        for w in range(spec.worlds):
            name = f"{cell.folder}/worlds/world-{w:06d}.json"
            a, b = (json.loads((tmp_path / d / name).read_text()) for d in ("ray", "local"))
            for c in (a, b):
                for v in c["controllers"].values():
                    v.pop("wall_time_s")
            assert a == b


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_nothing_is_lost(cluster, tmp_path):
    spec = load_sweep(write(tmp_path, worlds=4, steps=300))
    killed: list[int] = []

    def kill_one_worker() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            ps = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True)
            for line in ps.stdout.splitlines():
                pid, _, args = line.strip().partition(" ")
                if args.startswith("ray::_single_threaded_call"):  # busy with a world
                    os.kill(int(pid), signal.SIGKILL)
                    killed.append(int(pid))
                    return
            time.sleep(0.2)

    killer = threading.Thread(target=kill_one_worker)
    ray_map = make_parallel_map(2, "ray", cluster)
    killer.start()
    try:
        report = run_sweep(tmp_path / "ray", spec, ray_map, progress=False)
    finally:
        killer.join()
        ray_map.close()
    assert killed, "no busy Ray worker was seen to kill"
    local = run_sweep(tmp_path / "local", spec, SerialMap(), progress=False)
    for a, b in zip(finals(report), finals(local), strict=True):
        np.testing.assert_array_equal(a, b)
    files = sorted((tmp_path / "ray").glob("cells/*/worlds/*"))
    assert len(files) == len(spec.cells) * spec.worlds
    assert not any(f.suffix == ".tmp" for f in files)


@pytest.mark.slow
def test_eval_and_generate_take_the_executor(cluster, tmp_path):
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('[world]\nsize_m = 96.0\nnum_features = 3\n[robots]\ncount = 3\n[sensor]\n'
                    'fov_m = 16.0\n[comm]\nrange_m = 40.0\n[control]\nlocal_window_m = 48.0\n')
    for executor in ("ray", "local"):
        extra = ["--executor", "ray", "--ray-address", cluster] if executor == "ray" else []
        assert main(["eval", str(tiny), "--controller", "clairvoyant", "--worlds", "2",
                     "--steps", "5", "--quiet", "--out", str(tmp_path / f"eval-{executor}"),
                     "--workers", "1", *extra]) == 0  # fmt: skip
        assert main(["generate", str(tiny), "--worlds", "2", "--quiet", "--workers", "1",
                     "--out", str(tmp_path / f"data-{executor}"), *extra]) == 0  # fmt: skip
        ray.shutdown()
    a, b = (json.loads((tmp_path / f"eval-{e}" / "eval.json").read_text())["controllers"]
            for e in ("ray", "local"))  # fmt: skip
    assert a["clairvoyant"]["final_per_world"] == b["clairvoyant"]["final_per_world"]
    for chunk in sorted((tmp_path / "data-local").glob("world-*.npz")):
        with np.load(chunk) as x, np.load(tmp_path / "data-ray" / chunk.name) as y:
            assert sorted(x.files) == sorted(y.files)
            for key in x.files:
                np.testing.assert_array_equal(x[key], y[key])


def test_an_address_that_does_not_answer_fails_in_one_line_before_anything_runs(tmp_path, capsys):
    port = free_port()  # nothing listens there now
    out = tmp_path / "out"
    code = main(["sweep", str(write(tmp_path)), "--out", str(out), "--executor", "ray",
                 "--ray-address", f"127.0.0.1:{port}"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not answer" in err and "ray start" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--ray-address", "127.0.0.1:1"], "--ray-address needs --executor ray"),
        (["--executor", "ray", "--ray-address", "nohost"], "is not HOST:PORT"),
    ],
)
def test_bad_executor_options(tmp_path, capsys, args, message):
    assert main(["sweep", str(write(tmp_path)), "--out", str(tmp_path / "o"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_ray_cli_is_installed_beside_python():
    assert shutil.which(ray_cli()) is not None


def test_a_cluster_asking_for_a_token_is_named_with_the_fix(monkeypatch):
    from lpac_physics.parallel import ray_map as module

    def refuse(**kwargs):
        raise ray.exceptions.AuthenticationError("Authentication token is missing or incorrect")

    monkeypatch.setattr(module, "check_address", lambda address: None)  # as if it answered
    monkeypatch.setattr(ray, "init", refuse)
    ray_map = make_parallel_map(2, "ray", "127.0.0.1:6379")
    with pytest.raises(ConnectionError, match=r"asks for its token: export RAY_AUTH_MODE=token"):
        list(ray_map(abs, [1]))
