"""The bridge: a MuJoCo swarm in (scaled) real time, each drone a PX4 vehicle on UDP.

One loop: at each control-period boundary the vehicles' logic turns modes and setpoints into the
swarm's commands (``Vehicles.control``); the period is flown in slices of a few low-level ticks
(``MujocoSwarm.step_slices``), and after each slice the loop sends the telemetry that is due,
then waits for the slice's wall-clock time while it answers whatever arrives. Sockets are opened
by ``open`` (or ``with``), never by the constructor.

Who a link talks to (``Endpoint.partner``): it sends to PX4's default address until a client
announces itself with a HEARTBEAT that is not an autopilot's (MAVSDK, QGroundControl and MAVROS
send MAV_AUTOPILOT_INVALID), then latches that client. Another address takes the link over only
after the partner has been silent for ``PARTNER_SILENT_S``, so a second local process cannot
steal a vehicle's telemetry from a live client; the server's own sockets are never a partner.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.config import Scenario
from lpac_physics.interrupts import is_interrupt
from lpac_physics.mavlink import px4, services
from lpac_physics.mavlink.codec import Codec, RxCounters, SeenSignatures
from lpac_physics.mavlink.fleet import FlyableSwarm, Response, Vehicles
from lpac_physics.mavlink.px4_params import ParamStore
from lpac_physics.mavlink.settings import ServeConfig
from lpac_physics.mavlink.telemetry import Snapshot, StreamSchedule, Telemetry

PARTNER_SILENT_S = 5.0  # wall s; a client heartbeats at 1 Hz, so 5 missed beats: it is gone
MAX_DATAGRAM = 1400  # bytes; telemetry of one slice is packed into datagrams up to this size
SLICE_S = 0.01  # s; longest simulated time between two telemetry sends
_PARAM_MSGS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
_MISSION_MSGS = ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL")


@dataclass
class Endpoint:
    """One vehicle's socket on one link; ``remote`` is where it sends (the default address,
    then the latched client: module docstring), ``heard_s`` when the client last spoke."""

    sock: socket.socket
    codec: Codec
    remote: tuple[str, int]
    latched: bool = False
    heard_s: float = -float("inf")
    pending: list[bytes] = field(default_factory=list)
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0


@dataclass
class LinkGroup:
    """The same link (API or GCS) of every vehicle, with its stream schedule."""

    name: str
    endpoints: list[Endpoint]
    schedule: StreamSchedule


@dataclass(frozen=True)
class ServerStats:
    sim_time_s: float
    wall_time_s: float
    rx: RxCounters
    wrong_target: int
    bad_values: int
    tx_messages: int
    tx_bytes: int
    tx_errors: int
    late_slices: int  # slices that ended behind their wall-clock time by more than a period
    handler_errors: int = 0  # messages whose handling raised (dropped, counted)

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def to_json(self) -> dict:
        return {
            "sim_time_s": self.sim_time_s, "wall_time_s": self.wall_time_s,
            "real_time_factor": self.real_time_factor, "rx": vars(self.rx),
            "wrong_target": self.wrong_target, "bad_values": self.bad_values,
            "tx_messages": self.tx_messages, "tx_bytes": self.tx_bytes,
            "tx_errors": self.tx_errors, "late_slices": self.late_slices,
            "handler_errors": self.handler_errors,
        }  # fmt: skip

    def line(self) -> str:
        r = self.rx
        return (
            f"t={self.sim_time_s:.1f} s  RTF {self.real_time_factor:.2f}x  tx {self.tx_messages} "
            f"rx {r.messages}  dropped: malformed {r.malformed}, unsigned {r.unsigned}, bad "
            f"signature {r.bad_signature}, wrong target {self.wrong_target}, bad values "
            f"{self.bad_values}"
        )


class MavlinkServer:
    """Every drone of ``swarm`` as a PX4 vehicle (system id = instance + 1).

    Args:
      swarm: a ``physics.MujocoSwarm`` (``FlyableSwarm``); its drones are put on the ground,
        disarmed.
      config: ports, speed, home, signing (``ServeConfig``).
      cruise_altitude_m, max_speed_mps: what MIS_TAKEOFF_ALT and MPC_XY_VEL_MAX report.
    """

    def __init__(self, swarm: FlyableSwarm, config: ServeConfig, cruise_altitude_m: float,
                 max_speed_mps: float) -> None:  # fmt: skip
        self.swarm = swarm
        self.config = config
        n = swarm.num_robots
        self.system_ids = np.arange(1, n + 1) + config.first_instance
        if self.system_ids[-1] > 255:
            raise ValueError(f"{n} vehicles from instance {config.first_instance} need system "
                             f"ids up to {self.system_ids[-1]}; at most 255")  # fmt: skip
        self.params = ParamStore(px4.px4_params(cruise_altitude_m, max_speed_mps),
                                 self.system_ids)  # fmt: skip
        self.vehicles = Vehicles(swarm, self.system_ids, self.params, swarm.dt_s,
                                 config.home.alt_m)  # fmt: skip
        self.telemetry = Telemetry(self.vehicles, config.home)
        ticks = swarm.rates.ticks_per_control
        self.tick_s = swarm.dt_s / ticks
        want = max(1, int(round(swarm.dt_s / SLICE_S)))
        self.slices = min((d for d in range(1, ticks + 1) if ticks % d == 0),
                          key=lambda d: (abs(d - want), d))  # fmt: skip
        self.groups: list[LinkGroup] = []
        self._own_ports: set[int] = set()
        self._seen_signatures = SeenSignatures()  # one key for all: no cross-vehicle replay
        self._selector: selectors.BaseSelector | None = None
        self._snap: Snapshot | None = None
        self._time_s = 0.0
        self._wall_s = 0.0
        self.late_slices = 0
        self.handler_errors = 0
        self.last_handler_error = ""

    @property
    def slice_s(self) -> float:
        """Simulated seconds per slice: telemetry goes out at most once per slice."""
        return self.swarm.dt_s / self.slices

    # --- sockets ---------------------------------------------------------------------------------
    def open(self) -> MavlinkServer:
        c = self.config
        n = self.swarm.num_robots
        links = [("api", c.api_ports, px4.API_RATES_HZ)]
        if c.gcs:
            links.append(("gcs", c.gcs_ports, px4.GCS_RATES_HZ))
        self._selector = selectors.DefaultSelector()
        try:
            for name, ports, rates in links:
                endpoints = []
                for i in range(n):
                    local, remote = ports(i)
                    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    sock.setblocking(False)
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                    try:
                        sock.bind((c.bind, local))
                    except OSError as err:
                        sock.close()
                        raise OSError(
                            f"cannot bind {name} port {c.bind}:{local} for vehicle {i}: "
                            f"{err.strerror}; is another simulator running? pick another "
                            "--port-offset"
                        ) from None
                    codec = Codec(int(self.system_ids[i]), px4.AUTOPILOT_COMPONENT,
                                  c.signing_key, link_id=len(self.groups),
                                  seen=self._seen_signatures)  # fmt: skip
                    endpoints.append(Endpoint(sock, codec, (c.remote_host, remote)))
                    self._own_ports.add(local)
                    self._selector.register(sock, selectors.EVENT_READ, (len(self.groups), i))
                schedule = StreamSchedule(n, rates, min_interval_s=self.slice_s)
                self.groups.append(LinkGroup(name, endpoints, schedule))
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        for g in self.groups:
            for e in g.endpoints:
                e.sock.close()
        self.groups = []
        if self._selector is not None:
            self._selector.close()
            self._selector = None

    def __enter__(self) -> MavlinkServer:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the loop --------------------------------------------------------------------------------
    def run(self, stop: threading.Event | None = None,
            on_status: Callable[[ServerStats], None] | None = None) -> ServerStats:  # fmt: skip
        """Serve until ``config.duration_s`` simulated seconds have passed or ``stop`` is set;
        ``on_status`` gets the counters about twice a wall second."""
        if not self.groups:
            raise RuntimeError("MavlinkServer.run: call open() first (or use `with`)")
        speed, end = self.config.speed, self._time_s + self.config.duration_s
        wall0, sim0 = time.perf_counter() - self._wall_s, self._time_s
        next_status = time.perf_counter()
        if self._snap is None:
            self._snap = self.telemetry.snapshot(self._time_s)
        while self._time_s < end - 1e-9 and not (stop is not None and stop.is_set()):
            u = self.vehicles.control(self._time_s, self._snap.estimate_enu)
            for _ in self.swarm.step_slices(u, self.slices):
                self._time_s = self.swarm.ticks * self.tick_s
                self._snap = self.telemetry.snapshot(self._time_s)
                self._send_due()
                due = wall0 + (self._time_s - sim0) / speed
                if time.perf_counter() - due > self.swarm.dt_s / speed:
                    self.late_slices += 1
                self._serve_until(due)
                if on_status is not None and time.perf_counter() >= next_status:
                    on_status(self.stats())
                    next_status = time.perf_counter() + 0.5
            self.vehicles.after_period(self._time_s, self._snap.estimate_enu)
            self._wall_s = time.perf_counter() - wall0
        return self.stats()

    def stats(self) -> ServerStats:
        rx = RxCounters()
        tx = [0, 0, 0]
        for g in self.groups:
            for e in g.endpoints:
                for k, v in vars(e.codec.rx).items():
                    setattr(rx, k, getattr(rx, k) + v)
                tx[0] += e.tx_messages
                tx[1] += e.tx_bytes
                tx[2] += e.tx_errors
        r = self.vehicles.rejected
        return ServerStats(self._time_s, self._wall_s, rx, r.wrong_target, r.bad_values, *tx,
                           self.late_slices, self.handler_errors)  # fmt: skip

    def _serve_until(self, deadline: float) -> None:
        """Answer incoming datagrams until the wall clock reaches ``deadline`` (at least once)."""
        assert self._selector is not None
        while True:
            timeout = max(0.0, deadline - time.perf_counter())
            for key, _ in self._selector.select(timeout):
                self._receive(*key.data)
            self._flush()
            if time.perf_counter() >= deadline:
                return

    def _receive(self, group: int, k: int) -> None:
        e = self.groups[group].endpoints[k]
        for _ in range(64):  # bounded: a flood cannot starve the physics
            try:
                data, addr = e.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on a later call
                continue
            messages = e.codec.decode(data)
            self._choose_partner(e, addr, messages)
            for m in messages:
                try:
                    self._dispatch(group, k, e, m)
                except Exception as err:  # a field no handler expected: drop it, keep serving
                    if is_interrupt(err):  # Ctrl-C inside a Numba kernel (``interrupts``)
                        raise
                    self.handler_errors += 1
                    self.last_handler_error = f"{m.get_type()}: {err!r}"

    def _choose_partner(self, e: Endpoint, addr: tuple[str, int],
                        messages: list[mavlink.MAVLink_message]) -> None:  # fmt: skip
        """Latch the client that announces itself (module docstring)."""
        now = time.perf_counter()
        if e.latched and addr == e.remote:
            if messages:
                e.heard_s = now
            return
        if e.latched and now - e.heard_s < PARTNER_SILENT_S:
            return
        if self._is_own(addr) or not any(
            m.get_type() == "HEARTBEAT" and m.autopilot == mavlink.MAV_AUTOPILOT_INVALID
            for m in messages
        ):
            return
        e.remote, e.latched, e.heard_s = addr, True, now

    def _is_own(self, addr: tuple[str, int]) -> bool:
        """Whether ``addr`` is one of this server's sockets (a datagram it sent to itself)."""
        host, port = addr
        local = host == self.config.bind or host.startswith("127.") or self.config.bind == "0.0.0.0"
        return local and port in self._own_ports

    # --- messages --------------------------------------------------------------------------------
    def _dispatch(self, group: int, k: int, e: Endpoint, m: mavlink.MAVLink_message) -> None:
        v, snap, now = self.vehicles, self._snap, self._time_s
        assert snap is not None
        kind = m.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not v.targets_me(k, m.target_system, m.target_component, broadcast_ok=True):
                return
            if kind == "COMMAND_LONG":
                p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            result = v.command(k, m.command, p, now, snap.estimate_enu)
            out = Response(heartbeat=result is not None)
            if result is None:
                result, out = services.command(k, m.command, p, self.groups[group].schedule,
                                               self.telemetry)  # fmt: skip
            ack = mavlink.MAVLink_command_ack_message(
                m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
            self._reply(e, k, out, first=ack)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if v.targets_me(k, m.target_system, m.target_component, broadcast_ok=False):
                v.setpoint(k, m, now, snap.estimate_enu, float(snap.yaw[k]))
        elif kind == "SET_MODE":
            if v.targets_me(k, m.target_system, 1, broadcast_ok=False):
                v.set_mode_message(k, m.base_mode, m.custom_mode, now, snap.estimate_enu)
                self._reply(e, k, Response(heartbeat=True))
        elif kind in _PARAM_MSGS or kind in _MISSION_MSGS:
            if v.targets_me(k, m.target_system, m.target_component, broadcast_ok=True):
                msgs = services.params(k, m, self.params) if kind in _PARAM_MSGS \
                    else services.mission(m)  # fmt: skip
                self._reply(e, k, Response(messages=msgs))
        elif kind == "PING" and m.target_system == 0:
            self._reply(e, k, Response(messages=[mavlink.MAVLink_ping_message(
                m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())]))  # fmt: skip
        elif kind == "TIMESYNC" and m.tc1 == 0:
            self._reply(e, k, Response(messages=[
                mavlink.MAVLink_timesync_message(int(now * 1e9), m.ts1)]))  # fmt: skip

    def _reply(self, e: Endpoint, k: int, out: Response,
               first: mavlink.MAVLink_message | None = None) -> None:  # fmt: skip
        assert self._snap is not None
        msgs = ([first] if first is not None else []) + out.messages
        msgs += [self.telemetry.message(i, self._snap, k) for i in out.requested]
        if out.heartbeat:  # the new mode shows at once (MAVSDK waits for it)
            msgs.append(self.telemetry.message(mavlink.MAVLINK_MSG_ID_HEARTBEAT, self._snap, k))
        for msg in msgs:
            e.pending.append(e.codec.encode(msg))
        self._flush_notices()

    # --- sending ---------------------------------------------------------------------------------
    def _send_due(self) -> None:
        """The streams due now, each message type built for all its vehicles at once and, on
        an unsigned link, framed at once too (a signed link signs frame by frame); each
        vehicle's frames go out in message-id order, as the schedule lists them."""
        snap, telemetry = self._snap, self.telemetry
        assert snap is not None
        for g in self.groups:
            rows, ids = g.schedule.due(self._time_s)
            if not len(ids):
                continue
            order = np.lexsort((rows, ids))
            rows, ids = rows[order], ids[order]
            starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]).tolist()
            for start, stop in zip(starts, [*starts[1:], len(ids)], strict=True):
                ks, msg_id = rows[start:stop], int(ids[start])
                endpoints = [g.endpoints[k] for k in ks.tolist()]
                if endpoints[0].codec.signed:
                    frames = [e.codec.encode(m) for e, m in
                              zip(endpoints, telemetry.messages(msg_id, snap, ks), strict=True)]
                else:
                    frames = telemetry.frames(msg_id, snap, ks, [e.codec for e in endpoints])
                for e, frame in zip(endpoints, frames, strict=True):
                    e.pending.append(frame)
        self._flush_notices()
        self._flush()

    def _flush_notices(self) -> None:
        notices, self.vehicles.notices = self.vehicles.notices, []
        for note in notices:
            text = note.text.encode()[:50]
            for g in self.groups:
                e = g.endpoints[note.vehicle]
                e.pending.append(e.codec.encode(mavlink.MAVLink_statustext_message(
                    note.severity, text)))  # fmt: skip

    def _flush(self) -> None:
        for g in self.groups:
            for e in g.endpoints:
                if e.pending:
                    self._send(e)

    def _send(self, e: Endpoint) -> None:
        chunk: list[bytes] = []
        size = 0
        for frame in [*e.pending, b""]:
            if chunk and (not frame or size + len(frame) > MAX_DATAGRAM):
                data = b"".join(chunk)
                try:
                    e.sock.sendto(data, e.remote)
                    e.tx_messages += len(chunk)
                    e.tx_bytes += len(data)
                except OSError:  # nobody listening yet, or a full buffer: UDP drops it
                    e.tx_errors += len(chunk)
                chunk, size = [], 0
            if frame:
                chunk.append(frame)
                size += len(frame)
        e.pending.clear()


def build_server(scenario: Scenario, config: ServeConfig) -> MavlinkServer:
    """The scenario's world and starts (as ``run`` builds them) flown by MuJoCo drones behind a
    ``MavlinkServer``; the scenario's run.backend is not used (the bridge always flies MuJoCo)."""
    from lpac_physics.physics.swarm import MujocoSwarm
    from lpac_physics.sim.swarms import make_backend
    from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

    scenario = scenario.replace(**{"run.backend": "mujoco"})
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field_ = build_field(scenario, world_rng)
    swarm = make_backend(scenario, field_, initial_positions(scenario, field_, robots_rng))
    assert isinstance(swarm, MujocoSwarm)
    return MavlinkServer(swarm, config, scenario.physics.cruise_altitude_m,
                         scenario.control.max_speed_mps)  # fmt: skip
