"""``fly`` against ``serve`` over UDP on 127.0.0.1: the px4-demo world flown by eight bridged
drones ends near the in-process ``run`` of the same scenario; a vehicle that drops out is lost
and the others fly on and land."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from test_mavlink_server import SCENARIO, SPEED, free_offset, served

from lpac_physics.cli import main
from lpac_physics.config import load_scenario, to_toml
from lpac_physics.mavlink import px4
from lpac_physics.mavlink.codec import Codec
from lpac_physics.mavlink.driver import GCS_COMPONENT, GCS_SYSTEM, OffboardDriver
from lpac_physics.mavlink.settings import FlyConfig
from lpac_physics.physics.swarm import Mode
from lpac_physics.sim.experiment import run_scenario
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.worlds import build_field, scenario_rngs

STEPS = 150  # 30 simulated s: most of the cost decrease of px4-demo (0.48 after 150 of 600)
# |fly - run| of the final normalised cost. Not equal: the driver scores and steers on the
# reported (GPS-filtered) positions, computes each command 0.04 s before it is applied, its
# sensing is the fov square at reported positions (run: the camera footprint), and UDP timing
# is not reproducible. Measured 0.013 apart (0.471 against 0.484); a bridge that mis-converted a
# frame or lost commands ends far away (NED/ENU swapped, the drones fly off the world).
TOLERANCE = 0.05


def terminal_sigint() -> None:
    """In the child before exec: SIGINT as a terminal's foreground job gets it (default action,
    not blocked), whatever state the test process's other tests left it in. (`serve` ignoring
    a SIGINT here, four times in fresh-clone CI, was most likely a KeyboardInterrupt cleared
    inside NumPy, which lost 1 to 3.4 % of the SIGINTs sent to the same loop:
    ``lpac_physics.enums`` and ``test_interrupt``'s lost-SIGINT test.)"""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_fly_against_serve_on_px4_demo_matches_the_in_process_run(tmp_path):
    off = free_offset(np.random.default_rng(8), 8)
    stats = tmp_path / "serve.json"
    server = subprocess.Popen(
        [sys.executable, "-X", "faulthandler", "-m", "lpac_physics.cli", "serve", SCENARIO,
         "--speed", "2", "--port-offset", str(off), "--no-gcs", "--quiet", "--stats", str(stats)],
        stderr=subprocess.PIPE, text=True, preexec_fn=terminal_sigint,
    )  # fmt: skip
    try:
        rc = main(["fly", SCENARIO, "--vehicles", "8", "--port-offset", str(off), "--steps",
                   str(STEPS), "--controller", "clairvoyant", "--out", str(tmp_path / "fly"),
                   "--quiet"])  # fmt: skip
    finally:
        server.send_signal(signal.SIGINT)
        try:
            _, err = server.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            server.send_signal(signal.SIGABRT)  # faulthandler prints where each thread is
            try:
                _, err = server.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()  # never leave a server running past the test
                _, err = server.communicate()
            err = f"serve ignored SIGINT for 60 s and was stopped; its threads:\n{err}"
    assert rc == 0 and server.returncode == 0, err
    summary = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert summary["flown_by"] == "mavlink" and summary["vehicles"] == 8
    assert summary["steps"] == STEPS and not summary["interrupted"]
    fly = summary["controllers"]["clairvoyant"]
    assert len(fly["normalized_cost"]) == STEPS + 1 and fly["events"] == []
    rows = (tmp_path / "fly" / "cost.csv").read_text().splitlines()
    assert len(rows) == STEPS + 2
    served_stats = json.loads(stats.read_text())
    assert served_stats["rx"]["malformed"] == 0 and served_stats["wrong_target"] == 0
    assert served_stats["bad_values"] == 0 and served_stats["handler_errors"] == 0
    # the flight took STEPS control periods and the ones the driver skipped (woke too late for)
    skipped = summary["skipped_periods"]
    scenario = load_scenario(SCENARIO).replace(
        **{"run.steps": STEPS + skipped, "run.controllers": ("clairvoyant",)}
    )
    (ref,) = run_scenario(scenario)
    assert fly["normalized_cost"][-1] == pytest.approx(ref.normalized_cost[-1], abs=TOLERANCE)
    assert fly["normalized_cost"][-1] < 0.6  # and it did cover
    # A period is skipped when the vehicles' clock passed its boundary before the driver woke
    # 0.04 simulated s (20 ms wall at --speed 2) ahead of it, so the count measures this
    # machine's timing, not the driver: such late wake-ups were 2 of 150 here alone, 9-18 in
    # shared runs at --speed 3, and 38 (at 3x) and 109 (at 2x) in fresh-clone CI runs on a
    # slow day (2026-12-17). Only a driver that skips nearly every boundary fails here.
    assert skipped <= STEPS * 9 // 10


def three_robot_world():
    """px4-demo with 3 robots, and its world, as ``fly`` builds them."""
    scenario = load_scenario(SCENARIO).replace(**{"robots.count": 3})
    return scenario, build_field(scenario, scenario_rngs(scenario.seed)[0])


@pytest.mark.slow  # ~30 s on this loaded VM
def test_fly_keeps_going_when_a_vehicle_drops_out():
    """Vehicles 0 and 1 on one bridge, vehicle 2 (instance 2) on another that stops mid-flight."""
    off = free_offset(np.random.default_rng(3), 3)
    scenario, field = three_robot_world()
    controller = make_controller("decentralized-cvt", scenario, field)
    stop_b = threading.Event()
    config = FlyConfig(vehicles=3, port_offset=off, lost_after_s=1.0, ready_timeout_s=60.0)
    with served(2, port_offset=off) as (a, _), \
            served(1, seed=5, port_offset=off, first_instance=2, stop=stop_b):  # fmt: skip
        with OffboardDriver(scenario, field, controller, config) as driver:
            driver.connect()
            driver.take_off()
            driver.start_offboard()
            # vehicle 2's bridge stops 20 control steps into the flight, in simulated time (a
            # wall-clock timer dropped it before the cost had fallen on a loaded machine)
            t0, flying = a.stats().sim_time_s, threading.Event()

            def drop_vehicle_2() -> None:
                while flying.is_set() and a.stats().sim_time_s < t0 + 20 * scenario.control.dt_s:
                    time.sleep(0.01)
                stop_b.set()

            flying.set()
            dropper = threading.Thread(target=drop_vehicle_2, daemon=True)
            dropper.start()
            try:
                result = driver.cover(60)
            finally:
                flying.clear()
                dropper.join()
                driver.land()
        assert [e["robot"] for e in result.events] == [2]
        assert result.events[0]["kind"] == "link_lost"
        assert len(result.normalized_cost) == 61
        # All 60 steps were flown and scored. The cost need not end below its start: the lost
        # drone's share of the field is uncovered from when its link drops (in wall time, so the
        # jump differs run to run: final costs of 0.99 and 1.02 were seen); it did fall first.
        cost = result.normalized_cost
        assert np.isfinite(cost).all() and cost.min() < 0.99, cost
        assert (a.swarm.modes == Mode.LANDED).all() and not a.vehicles.state.armed.any()


class StallingOnce:
    """A controller that keeps every observation's positions and, at step ``stall_at``, stalls
    for ``stall_s`` of wall time before answering (a driver descheduled on a loaded machine)."""

    def __init__(self, inner, stall_at: int, stall_s: float) -> None:
        self.inner, self.stall_at, self.stall_s = inner, stall_at, stall_s
        self.name = inner.name
        self.message_floats = inner.message_floats
        self.seen: list[np.ndarray] = []

    def reset(self, observation) -> None:
        self.inner.reset(observation)

    def actions(self, observation) -> np.ndarray:
        self.seen.append(observation.positions_m.copy())
        if observation.step == self.stall_at:
            time.sleep(self.stall_s)
        return self.inner.actions(observation)

    @property
    def converged(self) -> bool:
        return self.inner.converged


@pytest.mark.slow  # ~20 s
def test_a_driver_that_falls_behind_skips_the_missed_periods_and_flies_on_fresh_positions():
    """A stall of the driver for 10 control periods, twice PX4's offboard loss timeout
    (COM_OF_LOSS_T, 1 s): the setpoint stream's thread keeps the vehicles in offboard; the
    boundaries the driver missed are skipped (the vehicles hold the last setpoint through
    them), and every step after it is computed on positions reported after the step before.
    Computing the missed steps back to back on the same reports (as the driver did) froze
    Clairvoyant's drones: the reference's oscillation test takes a robot whose position repeats
    three times in six steps for stopped, and it stays stopped."""
    off = free_offset(np.random.default_rng(5), 3)
    scenario, field = three_robot_world()
    stall_s = 10 * scenario.control.dt_s / SPEED  # in wall time, at the bridge's speed
    controller = StallingOnce(make_controller("clairvoyant", scenario, field), 3, stall_s)
    config = FlyConfig(vehicles=3, port_offset=off, ready_timeout_s=60.0)
    with served(3, port_offset=off) as (server, _):
        with OffboardDriver(scenario, field, controller, config) as driver:
            driver.connect()
            driver.take_off()
            driver.start_offboard()
            try:
                result = driver.cover(40)
                in_offboard = (server.vehicles.state.main_mode == px4.MainMode.OFFBOARD).all()
            finally:
                driver.land()
    assert result.events == () and in_offboard
    assert driver.skipped_periods >= 8, driver.skipped_periods
    seen = np.array(controller.seen)  # (40, 3, 2)
    repeated = np.all(seen[1:] == seen[:-1], axis=(1, 2))  # every report the same as before
    assert not repeated[:20].any(), np.flatnonzero(repeated)
    assert result.converged_step is None or result.converged_step > 20, result.converged_step
    assert result.normalized_cost[-1] < 0.9, result.normalized_cost


@pytest.mark.slow  # ~20 s
def test_a_vehicle_switched_out_of_offboard_is_left_alone_and_landed_at_the_end():
    """A ground station switches vehicle 1 to hold mid-flight: the driver stops flying it and
    scoring it (event ``left_offboard``), flies the others on, and lands all three."""
    off = free_offset(np.random.default_rng(9), 3)
    scenario, field = three_robot_world()
    config = FlyConfig(vehicles=3, port_offset=off, ready_timeout_s=60.0)
    controller = make_controller("clairvoyant", scenario, field)
    with served(3, port_offset=off, gcs=True) as (server, serve_config):
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        hold = mavlink.MAVLink_command_long_message(
            2, px4.AUTOPILOT_COMPONENT, mavlink.MAV_CMD_DO_SET_MODE, 0,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MainMode.AUTO, px4.AutoMode.LOITER,
            0, 0, 0, 0)  # fmt: skip
        flying = threading.Event()

        def switch_vehicle_1() -> None:  # 10 control periods into the flight, simulated time
            while flying.is_set() and server.stats().sim_time_s < t0 + 10 * scenario.control.dt_s:
                time.sleep(0.01)
            for _ in range(3):  # UDP: the GCS repeats, as QGroundControl does
                gcs.sendto(codec.encode(hold), ("127.0.0.1", serve_config.gcs_ports(1)[0]))
                time.sleep(0.05)

        try:
            with OffboardDriver(scenario, field, controller, config) as driver:
                driver.connect()
                driver.take_off()
                driver.start_offboard()
                t0 = server.stats().sim_time_s
                flying.set()
                switcher = threading.Thread(target=switch_vehicle_1, daemon=True)
                switcher.start()
                try:
                    result = driver.cover(40)
                    modes = server.vehicles.state.main_mode.copy()
                finally:
                    flying.clear()
                    switcher.join()
                    driver.land()
        finally:
            gcs.close()
        assert (server.swarm.modes == Mode.LANDED).all() and not server.vehicles.state.armed.any()
    assert [(e["robot"], e["kind"]) for e in result.events] == [(1, "left_offboard")]
    assert list(modes) == [px4.MainMode.OFFBOARD, px4.MainMode.AUTO, px4.MainMode.OFFBOARD]
    assert len(result.normalized_cost) == 41 and result.normalized_cost.min() < 0.95


@pytest.mark.slow  # ~20 s
def test_ctrl_c_on_fly_lands_every_vehicle_and_keeps_the_steps_flown(tmp_path):
    """A real SIGINT to a real ``fly`` process in offboard: it lands and disarms the vehicles,
    writes the summary of the steps it flew (``interrupted``) and exits with 130."""
    off = free_offset(np.random.default_rng(11), 3)
    out = tmp_path / "fly"
    three = tmp_path / "three.toml"  # the world `served` flies, with its 3 robots
    three.write_text(to_toml(load_scenario(SCENARIO).replace(**{"robots.count": 3, "seed": 0})))
    with served(3, port_offset=off) as (server, _):
        fly = subprocess.Popen(
            [sys.executable, "-m", "lpac_physics.cli", "fly", str(three), "--vehicles", "3",
             "--port-offset", str(off), "--steps", "3000", "--controller", "decentralized-cvt",
             "--out", str(out), "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            state = server.vehicles.state
            deadline = time.monotonic() + 90.0
            while not (state.main_mode == px4.MainMode.OFFBOARD).all():
                assert fly.poll() is None, fly.communicate()
                assert time.monotonic() < deadline, "the vehicles never entered offboard"
                time.sleep(0.1)
            # some steps flown: 3 control periods (simulated) after the controller's first
            # command, however slowly this machine runs the server today
            dt, first_s = load_scenario(three).control.dt_s, None
            deadline = time.monotonic() + 60.0
            while first_s is None or server.stats().sim_time_s < first_s + 3 * dt:
                if first_s is None and np.abs(state.setpoint_velocity).sum() > 0:
                    first_s = server.stats().sim_time_s
                assert fly.poll() is None, fly.communicate()
                assert time.monotonic() < deadline, "fly sent no controller command"
                time.sleep(0.05)
            fly.send_signal(signal.SIGINT)
            _, err = fly.communicate(timeout=90)
        finally:
            if fly.poll() is None:
                fly.kill()  # never leave it running past the test
                fly.communicate()
        assert fly.returncode == 130 and err.strip().endswith("lpac-physics: interrupted"), err
        assert (server.swarm.modes == Mode.LANDED).all() and not state.armed.any()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["flown_by"] == "mavlink"
    assert summary["controllers"]["decentralized-cvt"]["interrupted"]
    flown = summary["controllers"]["decentralized-cvt"]["normalized_cost"]
    assert 2 <= len(flown) < 3001 and summary["steps"] == len(flown) - 1
