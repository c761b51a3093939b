"""``serve`` and ``fly`` reject bad input with one line that says what to do."""

from __future__ import annotations

import socket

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
