"""``serve`` and ``fly`` reject bad input with one line that says what to do."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lpac_physics.cli import main
from lpac_physics.mavlink import px4

SCENARIO = "scenarios/px4-demo.toml"


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["serve", SCENARIO, "--speed", "-1"], "--speed"),
        (["serve", SCENARIO, "--bind", "localhost:5"], "IPv4"),
        (["serve", SCENARIO, "--home", "47,8"], "LAT,LON,ALT"),
        (["serve", SCENARIO, "--signing-key", "/no/such/key"], "token_hex"),
        (["serve", SCENARIO, "--port-offset", "99999"], "port offset"),
        (["serve", SCENARIO, "--instance", "300"], "--instance"),
        (["serve", SCENARIO, "--duration", "0"], "--duration 0"),
        (["fly", SCENARIO, "--vehicles", "3"], "robots.count = 8"),
        (["fly", SCENARIO, "--vehicles", "0"], "--vehicles"),
        (["fly", SCENARIO, "--vehicles", "8", "--controller", "nope"], "unknown controller"),
    ],
)
def test_bad_input_is_one_line_with_the_fix(args, says, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lpac-physics: error:") and says in err and "\n" not in err


def test_a_port_in_use_names_the_port_and_the_fix(capsys):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    offset = port - px4.API_LOCAL_PORT
    try:
        if not 0 <= offset <= 65535 - px4.GCS_LOCAL_PORT - 256:
            pytest.fail(f"ephemeral port {port} is below the API base port; cannot place it")
        assert main(["serve", SCENARIO, "--port-offset", str(offset), "--duration", "1"]) == 2
    finally:
        holder.close()
    err = capsys.readouterr().err
    assert f"127.0.0.1:{port}" in err and "--port-offset" in err


def test_sigterm_ends_serve_with_its_stats_written(tmp_path: Path):
    """A service manager's stop (SIGTERM) ends ``serve`` as Ctrl-C does: stats written, rc 0."""
    import numpy as np

    stats = tmp_path / "stats.json"
    offset = px4.free_port_offset(np.random.default_rng(int(time.time()) % 1000), 8)
    script = Path(sys.executable).parent / "lpac-physics"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [str(script), "serve", SCENARIO, "--port-offset", str(offset), "--stats", str(stats)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # "serving 8 PX4 vehicles ..." once the sockets are open
        assert line.startswith("serving 8 PX4 vehicles"), line + proc.stderr.read()
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    written = json.loads(stats.read_text())
    assert written["tx_messages"] > 0 and written["sim_time_s"] > 0
