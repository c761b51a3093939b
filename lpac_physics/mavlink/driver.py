"""The offboard driver (``fly``): N PX4 vehicles flown by a coverage controller over MAVLink.

Per vehicle a ``VehicleLink`` (one UDP socket listening where PX4 sends, as MAVSDK's
udp://:14540 does) keeps a ``VehicleView`` of its telemetry. ``OffboardDriver`` waits until every
vehicle is ready (heartbeat, global position, home, healthy GPS and pre-arm bits), arms, takes
off, streams zero setpoints, enters offboard, and then each control period senses the field at
the reported positions, asks the controller for velocities and streams them as
SET_POSITION_TARGET_LOCAL_NED. Time is the vehicles' own (time_boot_ms), so the same driver
flies a bridge at any --speed or PX4 SITL in real time; each command is computed ``lead_s``
before the control-period boundary, where the bridge applies the latest setpoint. A boundary
the vehicles' clock has passed before the driver woke for it (a stall, a loaded machine) is
skipped, not caught up on: the vehicles hold the last setpoint through it, and the next step
is computed for the next boundary, on the positions reported by then. (Computed back to back,
the missed steps all saw the same reports, which the CVTs' oscillation test takes for robots
that stopped, and it stops them for good.) ``skipped_periods`` counts them, so a step is one
command, not always one control period, of the vehicles' time.
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.config import ConfigError, Scenario
from lpac_physics.control.commands import checked_commands
from lpac_physics.control.controller import Controller
from lpac_physics.mavlink import px4
from lpac_physics.mavlink.codec import Codec
from lpac_physics.mavlink.coordinates import enu_to_ned
from lpac_physics.mavlink.settings import FlyConfig
from lpac_physics.sensing.footprint import square_footprints
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.runner import ControllerResult, run_controller
from lpac_physics.world.field import ImportanceField

GCS_SYSTEM, GCS_COMPONENT = 245, 190  # MAVSDK's ground-station ids
VELOCITY_MASK = 0xDC7  # SET_POSITION_TARGET_LOCAL_NED: velocity only (no yaw, no yaw rate)
RETRY_S = 0.5  # wall s between command retries (MAVSDK's)
OFFBOARD = px4.custom_mode(px4.MainMode.OFFBOARD)
HOLD = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER)
LAND = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LAND)
_RETRY_RESULTS = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS,
                  mavlink.MAV_RESULT_TEMPORARILY_REJECTED)  # fmt: skip


class DriverError(ConnectionError):
    """The vehicles could not be brought to where the driver needs them; says which and why."""


@dataclass
class VehicleView:
    """What the driver knows of one vehicle, from its telemetry."""

    system_id: int
    heartbeat_wall_s: float = -math.inf
    seen_wall_s: float = -math.inf  # any message: a vehicle that streams is alive
    armed: bool = False
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    time_boot_s: float = -math.inf
    position_enu: np.ndarray | None = None  # world ENU, from GLOBAL_POSITION_INT
    home_seen: bool = False
    sensors_ok: bool = False
    acks: dict[int, int] = field(default_factory=dict)  # command -> latest result
    lost: bool = False  # no longer heard (or never ready): out of the flight
    released: bool = False  # left offboard in the flight (a failsafe, a pilot): out of it too,
    # but still heard, so it is landed at the end

    @property
    def ready(self) -> bool:
        return self.position_enu is not None and self.home_seen and self.sensors_ok

    @property
    def flown(self) -> bool:
        """Still in the flight: heard and not released."""
        return not (self.lost or self.released)


class VehicleLink:
    """One vehicle's socket: receives its telemetry into ``view``, sends to its address."""

    def __init__(self, index: int, config: FlyConfig) -> None:
        self.index = index
        self.config = config
        self.view = VehicleView(index + 1)
        self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT, config.signing_key, link_id=index)
        self.remote: tuple[str, int] | None = None
        self.sock: socket.socket | None = None
        self._send_lock = threading.Lock()  # the setpoint stream's thread sends too

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            sock.bind((self.config.bind, self.config.port(self.index)))
        except OSError as err:
            sock.close()
            raise OSError(f"cannot listen on {self.config.bind}:{self.config.port(self.index)} "
                          f"for vehicle {self.index}: {err.strerror}; is another client "
                          "(QGroundControl, MAVSDK) using it?") from None  # fmt: skip
        self.sock = sock

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def receive(self) -> None:
        assert self.sock is not None
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            for m in self.codec.decode(data):
                if m.get_srcSystem() != self.view.system_id:
                    continue
                if m.get_srcComponent() == px4.AUTOPILOT_COMPONENT:
                    self.remote = addr
                    self._update(m)

    def _update(self, m: mavlink.MAVLink_message) -> None:
        v, kind = self.view, m.get_type()
        v.seen_wall_s = time.perf_counter()
        if kind == "HEARTBEAT":
            v.heartbeat_wall_s = time.perf_counter()
            v.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            v.custom_mode, v.system_status = int(m.custom_mode), int(m.system_status)
        elif kind == "GLOBAL_POSITION_INT":
            v.time_boot_s = max(v.time_boot_s, m.time_boot_ms / 1000.0)
            p = self.config.home.to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
            v.position_enu = np.asarray(p, dtype=np.float64)
        elif kind == "HOME_POSITION":
            v.home_seen = True
        elif kind == "SYS_STATUS":
            need = px4.GPS | px4.PREARM_CHECK
            v.sensors_ok = (m.onboard_control_sensors_health & need) == need
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = int(m.landed_state)
        elif kind == "COMMAND_ACK":
            v.acks[int(m.command)] = int(m.result)
        elif kind in ("ATTITUDE", "LOCAL_POSITION_NED"):
            v.time_boot_s = max(v.time_boot_s, m.time_boot_ms / 1000.0)

    def send(self, message: mavlink.MAVLink_message) -> None:
        if self.remote is None or self.sock is None:
            return
        try:
            with self._send_lock:  # the codec numbers (and signs) each message
                self.sock.sendto(self.codec.encode(message), self.remote)
        except OSError:
            pass  # UDP: a lost datagram is a lost datagram; the stream repeats

    def command(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.view.acks.pop(command, None)
        self.send(mavlink.MAVLink_command_long_message(
            self.view.system_id, px4.AUTOPILOT_COMPONENT, command, 0, *p))  # fmt: skip

    def velocity(self, v_enu: np.ndarray) -> None:
        vn, ve, _ = enu_to_ned(np.array([v_enu[0], v_enu[1], 0.0]))
        nan = float("nan")
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(max(self.view.time_boot_s, 0.0) * 1000) & 0xFFFFFFFF, self.view.system_id,
            px4.AUTOPILOT_COMPONENT, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, nan, nan, nan,
            float(vn), float(ve), 0.0, nan, nan, nan, nan, nan))  # fmt: skip


@dataclass(frozen=True)
class LinkEvent:
    """A vehicle out of the flight: ``kind`` link_lost, left_offboard, not_<stage>, <command>_
    refused or no_<command>_ack, at the vehicles' ``time_s``, last seen at ``position_m`` (ENU,
    or None)."""

    robot: int
    kind: str
    time_s: float
    position_m: list[float] | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class OffboardDriver:
    """Flies the vehicles of ``config`` with ``controller`` on ``field`` (the scenario's world,
    whose origin is ``config.home``). Use as a context manager (sockets open in ``__enter__``).
    In ``cover`` it is the run loop's backend (``control.backend.Backend``, named "mavlink").

    A thread of its own sends the ground station's heartbeat (1 Hz) and, to vehicles in
    offboard, the latest velocity setpoints (``setpoint_rate_hz``), as MAVSDK's offboard plugin
    does: a controller step or a stall of the caller longer than PX4's offboard loss timeout
    (COM_OF_LOSS_T, 1 s) would otherwise make the vehicles leave offboard. A vehicle that
    leaves offboard during ``cover`` all the same (a failsafe, a pilot's switch) is out of the
    flight from then on, as a lost one is (event ``left_offboard``), but is landed at the end.
    """

    name = "mavlink"
    collisions = 0  # nothing reports them

    def __init__(self, scenario: Scenario, field_: ImportanceField, controller: Controller,
                 config: FlyConfig) -> None:  # fmt: skip
        if scenario.faults:
            raise ConfigError("faults are simulated ([[faults]]); PX4 vehicles fail on their "
                              "own: remove the [[faults]] entries to fly")  # fmt: skip
        self.scenario = scenario
        self.field = field_
        self.controller = controller
        self.config = config
        self.links = [VehicleLink(i, config) for i in range(config.vehicles)]
        self.dt_s = scenario.control.dt_s
        self.events: list[LinkEvent] = []
        self.late_commands = 0  # commands the vehicles' clock had passed the boundary of
        self.skipped_periods = 0  # boundaries passed before the driver woke for them
        self._selector: selectors.BaseSelector | None = None
        self._last_stream = -math.inf
        self._last_heartbeat = -math.inf
        self._u = np.zeros((config.vehicles, 2))
        self._u_lock = threading.Lock()  # self._u is read by the stream's thread
        self._streaming = False  # stream self._u even before the vehicles show offboard
        self._covering = False  # in ``cover``: a vehicle that leaves offboard is released
        self._stream_stop = threading.Event()
        self._stream: threading.Thread | None = None
        self.interrupted = False
        self._p = np.zeros((config.vehicles, 2))  # reported positions (lost: the last)
        self._sim0 = -math.inf  # the vehicles' clock at ``takeoff``
        self._boundary = -math.inf  # the control-period boundary the next command is for

    def __enter__(self) -> OffboardDriver:
        self._selector = selectors.DefaultSelector()
        try:
            for link in self.links:
                link.open()
                assert link.sock is not None
                self._selector.register(link.sock, selectors.EVENT_READ, link)
        except BaseException:
            self.__exit__()
            raise
        self._stream_stop.clear()
        self._stream = threading.Thread(target=self._stream_loop, name="fly-setpoints",
                                        daemon=True)  # fmt: skip
        self._stream.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._stream is not None:
            self._stream_stop.set()
            self._stream.join()
            self._stream = None
        for link in self.links:
            link.close()
        if self._selector is not None:
            self._selector.close()
            self._selector = None

    # --- plumbing --------------------------------------------------------------------------------
    @property
    def alive(self) -> list[VehicleLink]:
        """The vehicles still heard (those released included: they are landed at the end)."""
        return [link for link in self.links if not link.view.lost]

    @property
    def flown(self) -> list[VehicleLink]:
        """The vehicles the controller flies: heard and not released."""
        return [link for link in self.links if link.view.flown]

    def pump(self, seconds: float = 0.0) -> None:
        """Receive for ``seconds`` of wall time (at least once); mark vehicles whose heartbeats
        stopped as lost, and in ``cover`` those that left offboard as released."""
        assert self._selector is not None
        end = time.perf_counter() + seconds
        while True:
            for key, _ in self._selector.select(max(0.0, end - time.perf_counter())):
                key.data.receive()
            now = time.perf_counter()
            for link in self.alive:
                seen = link.view.seen_wall_s
                if math.isfinite(seen) and now - seen > self.config.lost_after_s:
                    self._lose(link, "link_lost")
            if self._covering:
                for link in self.flown:
                    if link.view.custom_mode != OFFBOARD:
                        link.view.released = True
                        self._event(link, "left_offboard")
            if now >= end:
                return

    def _stream_loop(self) -> None:
        """The stream's thread: heartbeats, and the latest setpoints to vehicles in offboard
        (or about to be switched to it), until ``__exit__``."""
        period = 1.0 / self.config.setpoint_rate_hz
        heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS,
                                                      mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        while not self._stream_stop.is_set():
            now = time.perf_counter()
            if now - self._last_heartbeat >= 1.0:  # a client announces itself, as MAVSDK does
                self._last_heartbeat = now
                for link in self.alive:
                    link.send(heartbeat)
            if now - self._last_stream >= period:
                self._last_stream = now
                with self._u_lock:
                    u = self._u.copy()
                for link in self.flown:
                    if link.view.custom_mode == OFFBOARD or self._streaming:
                        link.velocity(u[link.index])
            self._stream_stop.wait(max(0.0, self._last_stream + period - time.perf_counter()))

    def _lose(self, link: VehicleLink, kind: str) -> None:
        link.view.lost = True
        self._event(link, kind)

    def _event(self, link: VehicleLink, kind: str) -> None:
        p = link.view.position_enu
        self.events.append(LinkEvent(link.index, kind, link.view.time_boot_s,
                                     None if p is None else p.tolist()))  # fmt: skip

    def _wait(self, what: str, done: Any, timeout_s: float, links: list[VehicleLink]) -> None:
        """Pump until ``done(link)`` for every link in ``links``; lose the others at timeout
        (a DriverError when none is left)."""
        end = time.perf_counter() + timeout_s
        while True:
            pending = [link for link in links if not link.view.lost and not done(link)]
            if not pending:
                return
            if time.perf_counter() > end:
                for link in pending:
                    self._lose(link, f"not_{what.replace(' ', '_')}")
                if not self.alive:
                    raise DriverError(
                        f"no vehicle left: {len(pending)} did not {what} within {timeout_s:g} s "
                        f"(system ids {[link.view.system_id for link in pending]}); check that "
                        f"they run and send to ports {self.config.port(0)}+i on this host"
                    )
                return
            self.pump(0.05)

    def _command_all(self, what: str, command: int, *params: float) -> None:
        """Send ``command`` to every live vehicle, retried until ACCEPTED; lose the vehicles that
        refuse it or never answer."""
        links = self.alive
        end = time.perf_counter() + self.config.ready_timeout_s
        while links and time.perf_counter() < end:
            for link in links:
                link.command(command, *params)
            self.pump(RETRY_S)
            for link in links:
                result = link.view.acks.get(command)
                if result is not None and result not in _RETRY_RESULTS:
                    self._lose(link, f"{what.replace(' ', '_')}_refused")
            links = [k for k in links if not k.view.lost
                     and k.view.acks.get(command) != mavlink.MAV_RESULT_ACCEPTED]  # fmt: skip
        for link in links:
            self._lose(link, f"no_{what.replace(' ', '_')}_ack")
        if not self.alive:
            raise DriverError(f"no vehicle accepted {what} (MAV_CMD {command})")

    # --- the flight ------------------------------------------------------------------------------
    def connect(self) -> None:
        """Wait for every vehicle's heartbeat and readiness (position, home, GPS, pre-arm)."""
        t = self.config.ready_timeout_s
        self._wait("send a heartbeat", lambda k: math.isfinite(k.view.heartbeat_wall_s), t,
                   self.links)  # fmt: skip
        for link in self.alive:
            link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        self._wait("become ready", lambda k: k.view.ready, t, self.alive)

    def take_off(self) -> None:
        """Arm, take off (to MIS_TAKEOFF_ALT) and wait until every vehicle holds in the air."""
        self._command_all("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        nan = float("nan")
        self._command_all("take off", mavlink.MAV_CMD_NAV_TAKEOFF, -1.0, 0, 0, nan, nan, nan, nan)
        self._wait("reach takeoff altitude", lambda k: k.view.custom_mode == HOLD
                   and k.view.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR,
                   self.config.ready_timeout_s, self.alive)  # fmt: skip

    def start_offboard(self) -> None:
        """Stream zero velocities, then switch to offboard (PX4 refuses it before a stream)."""
        with self._u_lock:
            self._u[:] = 0.0
        self._streaming = True
        self.pump(0.3)
        self._command_all("start offboard", mavlink.MAV_CMD_DO_SET_MODE,
                          mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MainMode.OFFBOARD, 0)
        self._wait("show offboard", lambda k: k.view.custom_mode == OFFBOARD, 5.0, self.alive)

    def land(self, timeout_s: float | None = None) -> None:
        """Land every live vehicle and wait until they are down and disarmed."""
        self._streaming = False
        links = [k for k in self.alive if k.remote is not None]
        for link in links:
            link.command(mavlink.MAV_CMD_NAV_LAND)
        end = time.perf_counter() + (timeout_s or self.config.ready_timeout_s)
        last = time.perf_counter()
        while time.perf_counter() < end:
            down = [k for k in self.alive if not k.view.armed]
            if len(down) == len(self.alive):
                return
            if time.perf_counter() - last > RETRY_S:  # repeat: a lost LAND must not strand one
                last = time.perf_counter()
                for link in self.alive:
                    if link.view.custom_mode != LAND:
                        link.command(mavlink.MAV_CMD_NAV_LAND)
            self.pump(0.05)

    def _positions(self, last: np.ndarray) -> np.ndarray:
        """(N, 2) reported positions; a lost vehicle keeps its last one (as ``run`` does)."""
        p = last.copy()
        for link in self.alive:
            if link.view.position_enu is not None:
                p[link.index] = link.view.position_enu[0:2]
        return p

    def _clock(self) -> float:
        return max((k.view.time_boot_s for k in self.alive), default=-math.inf)

    # --- the flight as a run-loop backend (``control.backend.Backend``) ---------------------------
    @property
    def num_robots(self) -> int:
        return self.config.vehicles

    @property
    def time_s(self) -> float:
        """The vehicles' time since ``takeoff`` (0 before it)."""
        return self._clock() - self._sim0 if math.isfinite(self._sim0) else 0.0

    @property
    def true_positions_m(self) -> np.ndarray:
        """(N, 2) reported positions inside the world: the truth the driver has."""
        return np.clip(self._p, 0.0, np.asarray(self.field.size_m, dtype=np.float64))

    @property
    def measured_positions_m(self) -> np.ndarray:
        return self.true_positions_m

    @property
    def mapped_positions_m(self) -> np.ndarray:
        """(N, 2) the reported positions: the vehicles' own estimates are all the driver has."""
        return self.true_positions_m

    @property
    def active(self) -> np.ndarray:
        """(N,) the vehicles the controller flies (heard and still in offboard)."""
        return np.array([link.view.flown for link in self.links])

    def takeoff(self) -> None:
        """Start covering, the vehicles airborne in offboard (``start_offboard``): wait for the
        first control-period boundary surely in reach and read the positions reported then."""
        self._covering = True
        self._sim0 = self._clock()
        self._boundary = self._wait_for((math.floor(self._sim0 / self.dt_s) + 2) * self.dt_s)
        self._p = self._positions(self._p)

    def step(self, velocities_mps: np.ndarray) -> None:
        """Send the commands for the boundary waited for, then wait for the next one and read
        the positions reported by then."""
        u = checked_commands(velocities_mps, self.num_robots, self.scenario.control.max_speed_mps)
        with self._u_lock:
            self._u[:] = u
        for link in self.flown:
            link.velocity(u[link.index])
        self.pump()
        if self._clock() > self._boundary:  # sent after the boundary: the bridge held the last
            self.late_commands += 1
        self._boundary = self._wait_for(self._boundary + self.dt_s)
        self._p = self._positions(self._p)

    def remove(self, robots: np.ndarray) -> None:
        raise ValueError("a real vehicle cannot be removed by the run (faults are simulated)")

    def fail_motors(self, robots: np.ndarray) -> None:
        raise ValueError("a real vehicle's motors are not the run's to stop (faults are simulated)")

    def sense(self, sensed: SensedMaps, fov_m: float) -> None:
        """The flown vehicles sense the fov square at their reported positions."""
        robots, cols, lo, hi = square_footprints(self.true_positions_m, fov_m,
                                                 sensed.field.resolution_m)  # fmt: skip
        keep = self.active[robots]
        sensed.add_footprints(robots[keep], cols[keep], lo[keep], hi[keep])

    def cover(self, steps: int, progress: bool | None = False) -> ControllerResult:
        """Run the controller for ``steps`` control periods in offboard (after
        ``start_offboard``) in the run loop (``sim.runner``); Ctrl-C ends it early with the
        steps done (``interrupted``)."""
        try:
            result = run_controller(self.controller, self.scenario, self.field, None, steps,
                                    progress, backend=self, interruptible=True)  # fmt: skip
        finally:
            self._covering = False
        self.interrupted = result.interrupted
        return result

    def _wait_for(self, boundary: float) -> float:
        """Waits until ``lead_s`` before ``boundary`` or, where the vehicles' clock has passed
        it, before the first boundary after it that it has not (those passed are skipped);
        returns the boundary waited for."""
        dt, lead = self.dt_s, self.config.lead_s
        self.pump()  # what has arrived meanwhile: the clock as the vehicles report it now
        while True:
            clock = self._clock()
            if clock > boundary:
                missed = math.floor((clock - boundary) / dt) + 1
                self.skipped_periods += missed
                boundary += missed * dt
            if clock >= boundary - lead:
                return boundary
            self.pump(0.001)


def fly_scenario(scenario: Scenario, controller_name: str, config: FlyConfig, steps: int,
                 progress: bool | None = False) -> tuple[ControllerResult, OffboardDriver]:
    """Fly ``steps`` control periods of ``controller_name`` on the scenario's world (built as
    ``run`` builds it) with the vehicles of ``config``; lands them at the end, on an error and
    on Ctrl-C (then ``driver.interrupted`` is set and the result holds the steps done)."""
    from lpac_physics.sim.registry import make_controller
    from lpac_physics.sim.worlds import build_field, scenario_rngs

    world_rng, _ = scenario_rngs(scenario.seed)
    field_ = build_field(scenario, world_rng)
    if config.vehicles != scenario.robots.count:
        raise ValueError(f"--vehicles {config.vehicles} but the scenario has robots.count = "
                         f"{scenario.robots.count}; fly as many vehicles as robots")  # fmt: skip
    controller = make_controller(controller_name, scenario, field_)
    with OffboardDriver(scenario, field_, controller, config) as driver:
        try:
            driver.connect()
            driver.take_off()
            driver.start_offboard()
            result = driver.cover(steps, progress)
        finally:
            driver.land()
    return result, driver
