"""``serve`` over real UDP on 127.0.0.1 with pymavlink as the client: MAVSDK's offboard velocity
example step by step, the offboard-loss failsafe, offboard refused before a setpoint stream,
fuzzed and malformed input, link services (parameters, missions, message intervals, PING),
altitudes (takeoff to param7, vertical velocity and position setpoints, ignored and non-finite
vertical fields) and message signing. One server with seven drones (one or two per test, so
tests do not interfere) runs at --speed 4 in a thread; every wait is in the vehicles' simulated
time (time_boot_ms).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from lpac_physics.config import load_scenario
from lpac_physics.mavlink import px4
from lpac_physics.mavlink.px4_params import float_as_int, int_as_float
from lpac_physics.mavlink.server import MavlinkServer, build_server
from lpac_physics.mavlink.settings import ServeConfig
from lpac_physics.physics.swarm import Mode

# MAVLink 2 from the first frame: mavutil otherwise switches on the first v2 frame it receives,
# rebuilding its parser without the signing set up on it
os.environ["MAVLINK20"] = "1"
mavutil.set_dialect(mavutil.current_dialect)

SCENARIO = "scenarios/px4-demo.toml"
SPEED = 4.0
OFFBOARD = px4.custom_mode(px4.MainMode.OFFBOARD)
HOLD = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER)
LAND = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LAND)
VEL_YAW = 0x9C7  # MAVSDK's velocity-in-NED mask (yaw used)
VEL_BODY = 0x5C7  # MAVSDK's body velocity mask (yaw rate used)
POSITION = 0xDF8  # position only


free_offset = px4.free_port_offset  # also imported by test_mavlink_fly


@contextmanager
def served(robots: int, speed: float = SPEED, seed: int = 0, stop: threading.Event | None = None,
           **config: object) -> Iterator[tuple[MavlinkServer, ServeConfig]]:  # fmt: skip
    """A MavlinkServer on the px4-demo world with ``robots`` drones, running in a thread until
    the context ends (or ``stop`` is set)."""
    scenario = load_scenario(SCENARIO).replace(**{"robots.count": robots, "seed": seed})
    if "port_offset" not in config:
        rng = np.random.default_rng(seed + 17 * robots + int(time.time() * 1e3) % 1000)
        config["port_offset"] = free_offset(rng, robots)
    config.setdefault("gcs", False)
    cfg = ServeConfig(speed=speed, **config)
    server = build_server(scenario, cfg)
    stop = stop if stop is not None else threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            server.run(stop)
        except BaseException as err:  # surfaced by the test, not lost in the thread
            errors.append(err)

    with server:
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        try:
            yield server, cfg
        finally:
            stop.set()
            thread.join(10)
    assert not errors, errors
    assert not thread.is_alive()


class Client:
    """What a MAVSDK client does, in pymavlink: listens where the vehicle sends (14540 + i),
    keeps the latest message of each type, streams a setpoint at 20 Hz while one is set."""

    def __init__(self, cfg: ServeConfig, instance: int, key: bytes | None = None) -> None:
        port = cfg.api_ports(instance)[1]
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=245, source_component=190
        )
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.sysid = instance + 1
        self.last: dict[str, mavlink.MAVLink_message] = {}
        self.counts: dict[str, int] = {}
        self.received_sim_s: dict[str, float] = {}
        self.texts: list[str] = []
        self.acks: dict[int, int] = {}
        self.setpoint: tuple[int, int, tuple[float, ...]] | None = None
        self._sent = 0.0
        self._heartbeat = 0.0
        self._confirmation = 0

    def close(self) -> None:
        self.conn.close()

    @property
    def mav(self) -> mavlink.MAVLink:
        return self.conn.mav

    def pump(self) -> None:
        while True:
            m = self.conn.recv_msg()
            if m is None:
                break
            if m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
                continue
            kind = m.get_type()
            self.last[kind] = m
            self.received_sim_s[kind] = self.sim_s  # the vehicle's clock when it was sent
            self.counts[kind] = self.counts.get(kind, 0) + 1
            if kind == "STATUSTEXT":
                self.texts.append(m.text)
            elif kind == "COMMAND_ACK":
                self.acks[m.command] = m.result
        if time.perf_counter() - self._heartbeat > 1.0:  # MAVSDK's 1 Hz GCS heartbeat
            self._heartbeat = time.perf_counter()
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.setpoint is not None and time.perf_counter() - self._sent > 0.05:
            self._sent = time.perf_counter()
            frame, mask, v = self.setpoint
            self.mav.set_position_target_local_ned_send(0, self.sysid, 1, frame, mask, *v)

    @property
    def sim_s(self) -> float:
        times = [self.last[k].time_boot_ms for k in ("ATTITUDE", "LOCAL_POSITION_NED")
                 if k in self.last]  # fmt: skip
        return max(times, default=-1000) / 1000.0

    @property
    def armed(self) -> bool:
        return bool(self.last["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> int:
        return self.last["HEARTBEAT"].custom_mode

    def velocity(self, vn: float, ve: float, vd: float, yaw_deg: float) -> None:
        nan = float("nan")
        self.setpoint = (mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW,
                         (nan, nan, nan, vn, ve, vd, nan, nan, nan, math.radians(yaw_deg), nan))

    def command(self, cmd: int, *p: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG, retried every 0.5 s as MAVSDK does, until its ACK."""
        args = [*p, *[0.0] * (7 - len(p))]
        self.acks.pop(cmd, None)
        end = time.perf_counter() + timeout_s
        while time.perf_counter() < end:
            self.mav.command_long_send(self.sysid, 1, cmd, self._confirmation, *args)
            self._confirmation = (self._confirmation + 1) % 256
            until = time.perf_counter() + 0.5
            while time.perf_counter() < until:
                self.pump()
                if cmd in self.acks:
                    return self.acks[cmd]
                time.sleep(0.002)
        raise AssertionError(f"no COMMAND_ACK for command {cmd} within {timeout_s} s")

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)


def wait(clients: list[Client], cond: Callable[[], bool], what: str,
         timeout_s: float = 30.0) -> None:  # fmt: skip
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end:
        for c in clients:
            c.pump()
        try:
            if cond():
                return
        except KeyError:  # a message not received yet
            pass
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for: {what}")


def sleep_sim(clients: list[Client], seconds: float) -> None:
    wait(clients, lambda: clients[0].sim_s >= 0, "telemetry")
    end = clients[0].sim_s + seconds
    wait(clients, lambda: clients[0].sim_s >= end, f"{seconds} simulated s",
         timeout_s=10 + 3 * seconds)  # fmt: skip


@pytest.fixture(scope="module")
def fleet():
    with served(7) as s:
        yield s


@pytest.fixture
def client_factory(fleet):
    made: list[Client] = []

    def make(instance: int, key: bytes | None = None) -> Client:
        c = Client(fleet[1], instance, key)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def _yaw_deg(c: Client) -> float:
    return math.degrees(c.last["ATTITUDE"].yaw)


@pytest.mark.slow  # ~15 s at --speed 4 on a free core, 50-95 s on this loaded VM
def test_mavsdk_offboard_velocity_example(fleet, client_factory):
    server, cfg = fleet
    c = client_factory(0)
    wait([c], lambda: c.last["HEARTBEAT"] is not None, "heartbeat", 10)
    hb = c.last["HEARTBEAT"]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not c.armed
    # what MAVSDK asks for on connect
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                     mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: "AUTOPILOT_VERSION" in c.last, "AUTOPILOT_VERSION")
    caps = c.last["AUTOPILOT_VERSION"].capabilities
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                     mavlink.MAVLINK_MSG_ID_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
    # "wait for global position ok and home position ok"
    wait([c], lambda: "HOME_POSITION" in c.last and "GLOBAL_POSITION_INT" in c.last
         and c.last["SYS_STATUS"].onboard_control_sensors_health & px4.SENSORS == px4.SENSORS,
         "position and home ok")  # fmt: skip
    home = c.last["HOME_POSITION"]
    lat, lon, _ = cfg.home.to_geodetic(np.array([[*server.vehicles.state.home[0, 0:2], 0.0]]))
    assert (home.latitude, home.longitude) == (round(lat[0] * 1e7), round(lon[0] * 1e7))
    # -- Arming
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: c.armed, "armed heartbeat")
    # -- Setting initial setpoint, -- Starting offboard
    c.velocity(0, 0, 0, 0)
    sleep_sim([c], 0.3)
    assert c.set_mode(px4.MainMode.OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    ack_sim_s = c.received_sim_s["COMMAND_ACK"]
    wait([c], lambda: c.mode == OFFBOARD, "OFFBOARD in the heartbeat", 3)
    # sent right after the ACK, not at the next 1 Hz heartbeat: in the vehicle's clock, as the
    # telemetry before each message dates it (a loaded client reads late, the dates stay)
    assert c.received_sim_s["HEARTBEAT"] - ack_sim_s < 0.5
    # -- Go up 2 m/s: in the air (from lift-off) and climbing at 2 m/s, until vz returns to 0
    c.velocity(0, 0, -2, 0)
    # wall-time caps for 2 and 8 simulated seconds: generous, as the server's real-time
    # factor falls far below its speed of 4 on this VM in its slow hours
    wait([c], lambda: c.last["EXTENDED_SYS_STATE"].landed_state
         == mavlink.MAV_LANDED_STATE_IN_AIR, "in air", 90)  # fmt: skip
    wait([c], lambda: c.last["GLOBAL_POSITION_INT"].relative_alt > 16000, "16 m up", 90)
    assert c.last["LOCAL_POSITION_NED"].vz == pytest.approx(-2.0, abs=0.2)
    # four legs of 4 s at 2 m/s, turning to the yaw given (deg, NED)
    legs = [((2, 0), 90), ((-2, 0), 270), ((0, -2), 90), ((0, 2), 0)]
    for (vn, ve), yaw in legs:
        c.velocity(vn, ve, 0, yaw)
        start = c.last["LOCAL_POSITION_NED"]
        sleep_sim([c], 4.0)
        lp = c.last["LOCAL_POSITION_NED"]
        assert (lp.vx, lp.vy) == pytest.approx((vn, ve), abs=0.4), (vn, ve)
        assert (lp.x - start.x) * vn + (lp.y - start.y) * ve > 4.0  # moved that way
        assert math.remainder(_yaw_deg(c) - yaw, 360) == pytest.approx(0, abs=8)
        assert -25 < lp.z < -16  # vz = 0: the altitude is held (after the first stop)
    # -- Turn to face South, then fly "forward" in the body frame: that is south
    c.velocity(0, 0, 0, 180)
    sleep_sim([c], 4.0)  # the yaw slews at 90 deg/s: 2 s to turn from 0, the rest to settle
    assert abs(math.remainder(_yaw_deg(c) - 180, 360)) < 8
    nan = float("nan")
    c.setpoint = (mavlink.MAV_FRAME_BODY_NED, VEL_BODY, (nan,) * 3 + (2.0, 0.0, 0.0) + (nan,) * 4
                  + (0.0,))  # fmt: skip
    sleep_sim([c], 4.0)
    lp = c.last["LOCAL_POSITION_NED"]
    assert (lp.vx, lp.vy) == pytest.approx((-2.0, 0.0), abs=0.4)
    # a position setpoint in LOCAL_NED (about home): the drone goes there and stops
    c.setpoint = (mavlink.MAV_FRAME_LOCAL_NED, POSITION, (10.0, 10.0, -20.0) + (nan,) * 8)
    sleep_sim([c], 10.0)
    lp = c.last["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z) == pytest.approx((10.0, 10.0, -20.0), abs=1.0)
    assert math.hypot(lp.vx, lp.vy) < 1.0  # it chases the estimate's residual GPS noise
    # -- Stopping offboard: MAVSDK switches to Hold
    assert c.set_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER) == mavlink.MAV_RESULT_ACCEPTED
    c.setpoint = None
    wait([c], lambda: c.mode == HOLD, "Hold")
    sleep_sim([c], 3.0)
    lp = c.last["LOCAL_POSITION_NED"]
    assert math.hypot(lp.vx, lp.vy) < 0.6 and c.last["HEARTBEAT"].system_status == 4
    # -- Landing, then PX4 disarms on its own
    assert c.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: c.mode == LAND, "Land mode")
    wait([c], lambda: c.last["EXTENDED_SYS_STATE"].landed_state
         == mavlink.MAV_LANDED_STATE_ON_GROUND, "on the ground", 40)  # fmt: skip
    wait([c], lambda: not c.armed, "auto disarm", 10)
    assert any("Disarmed" in t for t in c.texts)
    assert server.swarm.modes[0] == Mode.LANDED and not server.swarm.events


def _take_off(clients: list[Client]) -> None:
    for c in clients:
        wait([c], lambda c=c: "HEARTBEAT" in c.last, "heartbeat", 10)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        nan = float("nan")
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, nan, nan, nan, nan) == 0
    wait(clients, lambda: all(c.mode == HOLD and c.last["EXTENDED_SYS_STATE"].landed_state
                              == mavlink.MAV_LANDED_STATE_IN_AIR for c in clients),
         "takeoff done: Hold in the air", 40)  # fmt: skip


def test_offboard_loss_failsafe_holds_or_lands(fleet, client_factory):
    hold, land = client_factory(1), client_factory(2)
    _take_off([hold, land])
    # vehicle 2 lands on offboard loss (COM_OBL_RC_ACT = 4), as PARAM_SET echoes
    land.mav.param_set_send(land.sysid, 1, b"COM_OBL_RC_ACT", int_as_float(4),
                            mavlink.MAV_PARAM_TYPE_INT32)  # fmt: skip
    wait([land], lambda: land.last["PARAM_VALUE"].param_id == "COM_OBL_RC_ACT"
         and float_as_int(land.last["PARAM_VALUE"].param_value) == 4, "param echo")  # fmt: skip
    for c in (hold, land):
        c.velocity(0, 1.5, 0, 90)
    sleep_sim([hold, land], 0.5)
    for c in (hold, land):
        assert c.set_mode(px4.MainMode.OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    sleep_sim([hold, land], 3.0)
    assert hold.last["LOCAL_POSITION_NED"].vy == pytest.approx(1.5, abs=0.4)
    for c in (hold, land):
        c.setpoint = None  # the stream stops
    lost_at = hold.sim_s
    wait([hold, land], lambda: hold.mode == HOLD and land.mode == LAND, "failsafe modes", 10)
    # COM_OF_LOSS_T (1 s) after the last setpoint, checked at the next 0.2 s boundary
    assert hold.sim_s - lost_at < 1.0 + 0.2 + 0.3
    assert all(c.last["HEARTBEAT"].system_status == mavlink.MAV_STATE_CRITICAL
               for c in (hold, land))  # fmt: skip
    assert any("offboard signal lost" in t for t in hold.texts)
    at_loss = hold.last["LOCAL_POSITION_NED"]
    sleep_sim([hold, land], 6.0)
    lp = hold.last["LOCAL_POSITION_NED"]
    assert math.hypot(lp.vx, lp.vy) < 0.75 and lp.z < -15  # braked from 1.5 m/s
    assert math.hypot(lp.x - at_loss.x, lp.y - at_loss.y) < 4.0  # and held near there
    assert land.last["EXTENDED_SYS_STATE"].landed_state in (
        mavlink.MAV_LANDED_STATE_LANDING, mavlink.MAV_LANDED_STATE_ON_GROUND)
    # a new mode clears the failsafe
    assert hold.set_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER) == mavlink.MAV_RESULT_ACCEPTED
    wait([hold], lambda: hold.last["HEARTBEAT"].system_status == mavlink.MAV_STATE_ACTIVE,
         "failsafe cleared")  # fmt: skip


def test_offboard_is_refused_before_setpoints_stream(fleet, client_factory):
    server, _ = fleet
    c = client_factory(3)
    wait([c], lambda: "HEARTBEAT" in c.last, "heartbeat", 10)
    assert c.set_mode(px4.MainMode.OFFBOARD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    wait([c], lambda: any("Offboard" in t for t in c.texts), "why, in a STATUSTEXT")
    c.mav.set_mode_send(c.sysid, 1, OFFBOARD)  # MAVROS's way: refused the same
    sleep_sim([c], 0.5)
    assert c.mode != OFFBOARD
    c.velocity(0, 0, 0, 0)
    sleep_sim([c], 0.5)
    assert c.set_mode(px4.MainMode.OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: c.mode == OFFBOARD, "offboard")
    assert server.swarm.modes[3] == Mode.LANDED  # disarmed: nothing flies


def _frame(msg_id: int, payload: bytes, crc_extra: int, sysid: int = 245, seq: int = 0) -> bytes:
    """A MAVLink 2 frame with any payload and a correct CRC."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, 190,
                         msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
    crc = x25crc(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + struct.pack("<H", crc)


def test_fuzzed_and_malformed_input_neither_crashes_nor_moves(fleet, client_factory):
    server, cfg = fleet
    rng = np.random.default_rng(1234)
    c = client_factory(4)
    wait([c], lambda: "HEARTBEAT" in c.last, "heartbeat", 10)
    before = server.swarm.positions_3d_m[4:6].copy()
    stats0 = server.stats()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", cfg.api_ports(4)[0])
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    classes = sorted(mavlink.mavlink_map.items())
    sent = 0
    try:
        for _ in range(1500):  # random bytes, and MAVLink-looking garbage
            data = rng.bytes(int(rng.integers(0, 300)))
            if rng.random() < 0.5:
                data = b"\xfd" + data
            sock.sendto(data, target)
            sent += 1
        for i in range(1500):  # any message id, random payload, correct CRC
            msg_id, cls = classes[int(rng.integers(len(classes)))]
            payload = rng.bytes(int(rng.integers(1, cls.unpacker.size + 1)))
            sock.sendto(_frame(msg_id, payload, cls.crc_extra, seq=i % 256), target)
        arm = mavlink.MAVLink_command_long_message(5, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        bad_crc = bytearray(arm)
        bad_crc[-1] ^= 0x55
        long = bytearray(arm + b"\x00" * 3)
        long[1] += 3  # claims a longer payload than the CRC was computed over
        bad = [bytes(bad_crc), arm[:-4], bytes(long)]  # bad CRC, cut, wrong length
        nan, inf = float("nan"), float("inf")
        msgs = [
            # wrong target system / component
            mavlink.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 77, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 6, 1, 1, VEL_YAW, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_mode_message(99, 1, OFFBOARD),
            # non-finite fields
            mavlink.MAVLink_command_long_message(5, 1, 400, 0, nan, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 1, 400, 0, inf, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 1, 176, 0, 1, nan, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 5, 1, 1, VEL_YAW, 0, 0, 0, nan, 1, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 5, 1, 1, POSITION, inf, 0, 0, 0, 0, 0, 0, 0, 0, nan, 0),
            mavlink.MAVLink_command_long_message(5, 1, 511, 0, nan, inf, 0, 0, 0, 0, 0),
            # out-of-range enums and values
            mavlink.MAVLink_command_long_message(5, 1, 176, 0, 1, 99, 200, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 1, 400, 0, 7, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 1, 65000, 0, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_command_long_message(5, 1, 512, 0, 1e9, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 5, 1, 77, VEL_YAW, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 5, 1, 1, 0xFFF, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_set_mode_message(5, 0, 0xFFFFFFFF),
            mavlink.MAVLink_mission_request_list_message(5, 1, 99),
            mavlink.MAVLink_param_set_message(5, 1, b"COM_OBL_RC_ACT", int_as_float(99),
                                              mavlink.MAV_PARAM_TYPE_INT32),
            mavlink.MAVLink_param_request_read_message(5, 1, b"\xff\xfe", 30000),
        ]
        frames = bad + [m.pack(mav) for m in msgs]
        for f in frames:
            sock.sendto(f, target)
        sock.sendto(b"".join(frames), target)  # all in one datagram too
    finally:
        sock.close()
    sleep_sim([c], 2.0)
    # alive and answering
    c.mav.ping_send(123, 7, 0, 0)
    wait([c], lambda: "PING" in c.last and c.last["PING"].seq == 7, "PING reply")
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242) == mavlink.MAV_RESULT_ACCEPTED
    # nothing moved, nothing armed, no mode changed
    assert server.swarm.modes[4:6].tolist() == [Mode.LANDED, Mode.LANDED]
    assert np.abs(server.swarm.positions_3d_m[4:6] - before).max() < 1e-3
    assert not c.armed and c.mode == HOLD
    assert server.params.column("COM_OBL_RC_ACT")[4] == 0
    s = server.stats()
    assert s.rx.malformed - stats0.rx.malformed > 500
    assert s.wrong_target - stats0.wrong_target >= 2 * 4  # two copies of the four
    assert s.bad_values - stats0.bad_values >= 2 * 8
    assert 176 not in c.acks or c.acks[176] == mavlink.MAV_RESULT_DENIED


def test_link_services_params_missions_intervals(fleet, client_factory):
    server, cfg = fleet
    c = client_factory(5)
    wait([c], lambda: "HEARTBEAT" in c.last and "GLOBAL_POSITION_INT" in c.last, "telemetry")
    # geodetic and local positions about home (the drone's start on the ground)
    gp, lp = c.last["GLOBAL_POSITION_INT"], c.last["LOCAL_POSITION_NED"]
    start = server.vehicles.state.home[5:6]
    est = cfg.home.to_enu(np.array([gp.lat * 1e-7]), np.array([gp.lon * 1e-7]),
                          np.array([gp.alt * 1e-3]))  # fmt: skip
    assert np.linalg.norm(est[0, 0:2] - start[0, 0:2]) < 10.0  # the GPS error, no more
    assert math.hypot(lp.x, lp.y) < 10.0 and abs(lp.z) < 0.5
    # parameters
    c.mav.param_request_list_send(c.sysid, 1)
    n = len(server.params)
    wait([c], lambda: c.counts.get("PARAM_VALUE", 0) >= n, "all PARAM_VALUEs")
    assert c.last["PARAM_VALUE"].param_count == n
    c.mav.param_request_read_send(c.sysid, 1, b"MIS_TAKEOFF_ALT", -1)
    wait([c], lambda: c.last["PARAM_VALUE"].param_id == "MIS_TAKEOFF_ALT", "param read")
    assert c.last["PARAM_VALUE"].param_value == pytest.approx(20.0)
    c.mav.param_set_send(c.sysid, 1, b"MPC_XY_CRUISE", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    wait([c], lambda: c.last["PARAM_VALUE"].param_id == "MPC_XY_CRUISE"
         and c.last["PARAM_VALUE"].param_value == 3.0, "param set echo")  # fmt: skip
    # empty mission, fence and rally lists
    for mission_type in (0, 1, 2):
        c.mav.mission_request_list_send(c.sysid, 1, mission_type)
        wait([c], lambda t=mission_type: "MISSION_COUNT" in c.last
             and c.last["MISSION_COUNT"].mission_type == t, f"mission count {mission_type}")
        assert c.last["MISSION_COUNT"].count == 0
    # message intervals: ATTITUDE at 10 Hz, off, back to PX4's 100 Hz
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE

    def attitude_rate(interval_us: float) -> float:
        assert c.command(511, att, interval_us) == mavlink.MAV_RESULT_ACCEPTED
        sleep_sim([c], 0.3)
        c.counts["ATTITUDE"], t0 = 0, c.last["LOCAL_POSITION_NED"].time_boot_ms
        sleep_sim([c], 2.0)
        return c.counts["ATTITUDE"] / ((c.last["LOCAL_POSITION_NED"].time_boot_ms - t0) / 1e3)

    assert attitude_rate(100000) == pytest.approx(10.0, rel=0.2)
    assert attitude_rate(-1) == 0.0
    assert attitude_rate(0) == pytest.approx(100.0, rel=0.2)
    assert c.command(510, att) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: "MESSAGE_INTERVAL" in c.last, "MESSAGE_INTERVAL")
    assert c.last["MESSAGE_INTERVAL"].interval_us == 10000
    # 500 Hz asked: one per slice of the server's loop is sent, and reported
    slice_us = round(fleet[0].slice_s * 1e6)
    assert slice_us > 2000
    assert attitude_rate(2000) == pytest.approx(1e6 / slice_us, rel=0.2)
    c.last.pop("MESSAGE_INTERVAL")
    assert c.command(510, att) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: "MESSAGE_INTERVAL" in c.last, "MESSAGE_INTERVAL")
    assert c.last["MESSAGE_INTERVAL"].interval_us == slice_us
    attitude_rate(0)
    # anything else: UNSUPPORTED, promptly
    assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, px4.MainMode.POSCTL) == (
        mavlink.MAV_RESULT_DENIED)  # no RC here


def test_signing_ignores_and_counts_unsigned_and_foreign_commands():
    rng = np.random.default_rng(99)
    key = rng.bytes(32)
    with served(2, speed=4.0, signing_key=key, gcs=True) as (server, cfg):
        good, other = Client(cfg, 0, key), Client(cfg, 1, key)
        gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{px4.GCS_REMOTE_PORT + cfg.port_offset}", source_system=255)
        gcs.setup_signing(key, sign_outgoing=True)
        try:
            wait([good], lambda: "HEARTBEAT" in good.last, "signed heartbeat", 10)
            assert good.conn.mav.signing.goodsig_count > 0  # the vehicle signs what it sends
            # the GCS link is up too; both vehicles' GCS links send to the one GCS port, as
            # PX4's do, so vehicle 2's heartbeat may come first
            deadline, sources = time.monotonic() + 5, set()
            while 1 not in sources and time.monotonic() < deadline:
                hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
                if hb is not None:
                    sources.add(hb.get_srcSystem())
            assert 1 in sources and sources <= {1, 2}, sources
            target = ("127.0.0.1", cfg.api_ports(0)[0])
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            unsigned = mavlink.MAVLink(None, 245, 190)
            foreign = mavlink.MAVLink(None, 245, 190)
            foreign.signing.secret_key = rng.bytes(32)
            foreign.signing.sign_outgoing = True
            foreign.signing.timestamp = good.conn.mav.signing.timestamp
            for _ in range(5):
                sock.sendto(arm.pack(unsigned), target)
                sock.sendto(arm.pack(foreign), target)
            replay = arm.pack(good.conn.mav)
            sock.sendto(replay, target)  # the first copy is accepted and arms
            sleep_sim([good], 1.0)
            assert good.armed
            assert good.command(400, 0) == mavlink.MAV_RESULT_ACCEPTED  # signed: obeyed
            wait([good], lambda: not good.armed, "disarmed")
            sock.sendto(replay, target)  # a replayed signed message is refused
            sleep_sim([good], 1.0)
            assert not good.armed
            broadcast = mavlink.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0,
                                                             0).pack(good.conn.mav)  # fmt: skip
            sock.sendto(broadcast, target)  # vehicle 1 arms
            sock.sendto(broadcast, ("127.0.0.1", cfg.api_ports(1)[0]))  # replayed to vehicle 2
            sock.close()
            sleep_sim([good, other], 1.0)
            assert good.armed and not other.armed
            s = server.stats()
            assert s.rx.unsigned == 5 and s.rx.bad_signature == 5 + 1 + 1
        finally:
            good.close()
            other.close()
            gcs.close()


def _z(c: Client) -> float:
    return c.last["LOCAL_POSITION_NED"].z


def _rate_up(c: Client, seconds: float) -> float:
    """Climb rate (m/s) measured from LOCAL_POSITION_NED over ``seconds`` of simulated time."""
    z0, t0 = _z(c), c.sim_s
    sleep_sim([c], seconds)
    return -(_z(c) - z0) / (c.sim_s - t0)


def test_altitudes_are_flown(fleet, client_factory):
    server, _ = fleet
    c = client_factory(6)
    nan = float("nan")
    wait([c], lambda: "HEARTBEAT" in c.last and "LOCAL_POSITION_NED" in c.last, "telemetry", 10)
    # PX4's own MIS_TAKEOFF_ALT, 2.5 m: PX4 raises a lower param7 to it (the bridge's default
    # is the 20 m coverage altitude)
    c.mav.param_set_send(c.sysid, 1, b"MIS_TAKEOFF_ALT", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
    wait([c], lambda: c.last["PARAM_VALUE"].param_id == "MIS_TAKEOFF_ALT"
         and c.last["PARAM_VALUE"].param_value == 2.5, "param echo")  # fmt: skip
    home_id = mavlink.MAVLINK_MSG_ID_HOME_POSITION
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, home_id) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: "HOME_POSITION" in c.last, "home")
    home_amsl = c.last["HOME_POSITION"].altitude / 1000.0
    # -- takeoff to param7, an AMSL altitude: 6 m above home
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    p = (-1, 0, 0, nan, nan, nan, home_amsl + 6.0)
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *p) == mavlink.MAV_RESULT_ACCEPTED
    wait([c], lambda: c.mode == HOLD and c.last["EXTENDED_SYS_STATE"].landed_state
         == mavlink.MAV_LANDED_STATE_IN_AIR, "takeoff done: Hold in the air", 40)  # fmt: skip
    sleep_sim([c], 2.0)
    assert c.last["GLOBAL_POSITION_INT"].relative_alt / 1000.0 == pytest.approx(6.0, abs=0.15)
    assert c.last["ALTITUDE"].altitude_relative == pytest.approx(6.0, abs=0.15)
    assert _z(c) == pytest.approx(-6.0, abs=0.15)
    # -- LOCAL_NED velocity setpoint, vz = -1 m/s: climbs at 1 m/s, then holds at vz = 0
    c.velocity(0, 0, -1.0, 90)
    sleep_sim([c], 0.5)
    assert c.set_mode(px4.MainMode.OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    sleep_sim([c], 1.5)  # the climb spins up
    assert _rate_up(c, 3.0) == pytest.approx(1.0, abs=0.1)
    c.velocity(0, 0, 0, 90)
    sleep_sim([c], 3.0)
    assert abs(_rate_up(c, 1.0)) < 0.05
    held = _z(c)
    assert held < -9.5  # 1.5 + 3 s at 1 m/s above 6 m, and the stop
    # -- vz ignored by the type_mask: the altitude is kept though vz says 3 m/s up
    c.setpoint = (mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW | 0x20,
                  (nan,) * 3 + (0.0, 0.0, -3.0) + (nan,) * 3 + (math.radians(90), nan))
    sleep_sim([c], 2.0)
    assert _z(c) == pytest.approx(held, abs=0.1)
    # -- non-finite vz or z: counted as bad values, never flown
    bad0 = server.stats().bad_values
    bad = [(mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW, (nan,) * 3 + (0.0, 0.0, nan) + (nan,) * 5),
           (mavlink.MAV_FRAME_LOCAL_NED, POSITION, (0.0, 0.0, math.inf) + (nan,) * 8),
           (mavlink.MAV_FRAME_BODY_NED, VEL_BODY, (nan,) * 3 + (0.0, 0.0, -math.inf)
            + (nan,) * 4 + (0.0,))]  # fmt: skip
    for _ in range(5):
        for frame, mask, v in bad:
            c.mav.set_position_target_local_ned_send(0, c.sysid, 1, frame, mask, *v)
        sleep_sim([c], 0.1)
    sleep_sim([c], 1.0)
    assert server.stats().bad_values - bad0 == 15
    assert _z(c) == pytest.approx(held, abs=0.1)
    # -- LOCAL_NED position setpoint with z: flies to that altitude (4 m higher) over its point
    lp = c.last["LOCAL_POSITION_NED"]
    c.setpoint = (mavlink.MAV_FRAME_LOCAL_NED, POSITION, (lp.x, lp.y, held - 4.0) + (nan,) * 8)
    sleep_sim([c], 8.0)
    lp = c.last["LOCAL_POSITION_NED"]
    assert lp.z == pytest.approx(held - 4.0, abs=0.2) and abs(lp.vz) < 0.1
    # -- BODY_NED velocity setpoint, vz = +1 m/s: descends at 1 m/s
    c.setpoint = (mavlink.MAV_FRAME_BODY_NED, VEL_BODY,
                  (nan,) * 3 + (0.0, 0.0, 1.0) + (nan,) * 4 + (0.0,))  # fmt: skip
    sleep_sim([c], 1.5)
    assert _rate_up(c, 2.0) == pytest.approx(-1.0, abs=0.1)
    assert not server.swarm.events


def _interrupt_in_a_kernel() -> SystemError:
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as err:
        error = SystemError("CPUDispatcher returned a result with an exception set")
        error.__cause__ = err
        return error


def test_a_handler_error_is_counted_but_ctrl_c_in_a_handler_stops_the_server(monkeypatch):
    """A message no handler expected is dropped and counted; Ctrl-C landing in a Numba kernel
    under a handler (a SystemError caused by the KeyboardInterrupt, see ``interrupts``) is not
    swallowed with it, or ``serve`` would go on serving after Ctrl-C."""
    scenario = load_scenario(SCENARIO).replace(**{"robots.count": 1})
    cfg = ServeConfig(speed=SPEED, gcs=False,
                      port_offset=free_offset(np.random.default_rng(99), 1))  # fmt: skip
    heartbeat = mavlink.MAVLink(None, srcSystem=245, srcComponent=190).heartbeat_encode(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    sender = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    with build_server(scenario, cfg) as server, socket.socket(socket.AF_INET,
                                                              socket.SOCK_DGRAM) as sock:
        def deliver(error: BaseException) -> None:
            def fail(*args: object) -> None:
                raise error

            monkeypatch.setattr(server, "_dispatch", fail)
            sock.sendto(heartbeat.pack(sender), ("127.0.0.1", cfg.api_ports(0)[0]))
            time.sleep(0.2)
            server._receive(0, 0)

        deliver(ValueError("a field no handler expected"))
        assert server.handler_errors == 1 and "ValueError" in server.last_handler_error
        with pytest.raises(SystemError):
            deliver(_interrupt_in_a_kernel())
        assert server.handler_errors == 1


def _heartbeat(sock: socket.socket, target: tuple[str, int], autopilot: bool = False) -> None:
    if autopilot:  # what a vehicle (ours or PX4) sends
        kind, ap = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4
    else:  # what MAVSDK, QGroundControl and MAVROS send
        kind, ap = mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID
    sender = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    sock.sendto(sender.heartbeat_encode(kind, ap, 0, 0, 0).pack(sender), target)


def test_a_link_latches_its_client_and_never_its_own_sockets_or_an_autopilot(monkeypatch):
    """The first client that announces itself keeps the link while it speaks; a second local
    process, a vehicle's heartbeat or the server's own sockets never take it over."""
    from lpac_physics.mavlink import server as server_module

    scenario = load_scenario(SCENARIO).replace(**{"robots.count": 2})
    cfg = ServeConfig(speed=SPEED, gcs=False,
                      port_offset=free_offset(np.random.default_rng(98), 2))  # fmt: skip
    sockets = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for sock in sockets:
        sock.bind(("127.0.0.1", 0))
    client, hostile, autopilot = sockets
    with build_server(scenario, cfg) as server:
        e, other = server.groups[0].endpoints
        target = ("127.0.0.1", cfg.api_ports(0)[0])
        default = e.remote

        def deliver(sock: socket.socket, autopilot: bool = False) -> None:
            _heartbeat(sock, target, autopilot)
            time.sleep(0.05)
            server._receive(0, 0)

        deliver(autopilot, autopilot=True)
        _heartbeat(other.sock, target)  # vehicle 2's own socket, as when ports overlapped
        time.sleep(0.05)
        server._receive(0, 0)
        assert e.remote == default and not e.latched
        deliver(client)
        assert e.remote == client.getsockname() and e.latched
        deliver(hostile)
        assert e.remote == client.getsockname()  # the client spoke within PARTNER_SILENT_S
        monkeypatch.setattr(server_module, "PARTNER_SILENT_S", 0.3)
        deliver(client)  # speaking keeps the link
        time.sleep(0.2)
        deliver(hostile)
        assert e.remote == client.getsockname()
        time.sleep(0.4)  # the client is silent: gone
        deliver(autopilot, autopilot=True)
        assert e.remote == client.getsockname()
        deliver(hostile)
        assert e.remote == hostile.getsockname()
    for sock in sockets:
        sock.close()


def senders_heard(socks: list[socket.socket], seconds: float) -> list[Counter[int]]:
    """For each bound socket, the messages it receives in ``seconds`` per sender system id."""
    for sock in socks:
        sock.setblocking(False)
    seen = [Counter[int]() for _ in socks]
    parsers = [mavlink.MAVLink(None) for _ in socks]
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        for sock, parser, counts in zip(socks, parsers, seen, strict=True):
            with suppress(BlockingIOError):
                while True:  # what has arrived
                    data = sock.recv(65535)
                    counts.update(m.get_srcSystem() for m in parser.parse_buffer(data) or [])
        time.sleep(0.001)
    return seen


def test_eleven_vehicles_and_a_ground_station_each_get_their_own_streams():
    """Vehicle 11 (instance 10) sends its API link to 14610, not to QGroundControl's 14550,
    which gets every vehicle's GCS link and nothing else."""
    with served(11, gcs=True) as (_server, cfg):
        api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        api.bind(("127.0.0.1", cfg.api_ports(10)[1]))
        gcs.bind(("127.0.0.1", px4.GCS_REMOTE_PORT + cfg.port_offset))
        assert cfg.api_ports(10)[1] == 14610 + cfg.port_offset
        seen_api, seen_gcs = senders_heard([api, gcs], 3.0)
        api.close()
        gcs.close()
    assert set(seen_api) == {11} and seen_api[11] > 20
    assert set(seen_gcs) == set(range(1, 12))


def test_a_fleet_beyond_px4s_ports_never_talks_to_itself():
    """48 vehicles (PX4's layout would send vehicle 40's stream to vehicle 0's own socket):
    every client port gets its own vehicle's telemetry and nothing else, and the server, which
    no client has spoken to, decodes nothing."""
    n = 48
    with served(n, speed=1.0) as (server, cfg):
        socks = []
        for i in range(n):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(("127.0.0.1", cfg.api_ports(i)[1]))
            socks.append(sock)
        seen = senders_heard(socks, 3.0)
        received = server.stats().rx.messages
        for sock in socks:
            sock.close()
    assert [sorted(s) for s in seen] == [[i + 1] for i in range(n)]
    assert min(s[i + 1] for i, s in enumerate(seen)) > 20
    assert received == 0


def test_the_codec_drops_garbage_but_not_ctrl_c(monkeypatch):
    from lpac_physics.mavlink.codec import Codec

    codec = Codec(1, 1)

    def raising(error: BaseException):
        def parse(data: bytes) -> None:
            raise error

        return parse

    monkeypatch.setattr(codec.mav, "parse_buffer", raising(ValueError("garbage")))
    assert codec.decode(b"\xfd\x00") == [] and codec.rx.malformed == 1
    monkeypatch.setattr(codec.mav, "parse_buffer", raising(_interrupt_in_a_kernel()))
    with pytest.raises(SystemError):
        codec.decode(b"\xfd\x00")
