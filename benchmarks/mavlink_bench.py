"""The MAVLink bridge under load: 32 vehicles streaming PX4's default rates in real time.

Starts ``lpac-physics serve`` (32 drones on the px4-demo world, --speed 1, API link only unless
--gcs) as a child process and listens on every vehicle's API port, as 32 MAVSDK clients would.
Vehicle 0 is armed, taken off and put in offboard; then for --seconds of wall time it counts
  - messages received per vehicle and message id (rates against PX4's defaults),
  - messages lost on loopback: gaps in each vehicle's MAVLink sequence numbers,
  - the server's real-time factor, late slices and CPU use (its rusage over the window),
and measures setpoint-to-actuation latency on vehicle 0: velocity steps of +-2 m/s east sent at
random instants, timed in simulated time from the send (the latest ATTITUDE seen) to the first
POSITION_TARGET_LOCAL_NED (streamed at 100 Hz) that flies the step (applied) and to the first
ATTITUDE tilted by 1 deg (the drone responds), against the control period (0.2 s) at whose
boundaries the bridge applies setpoints.

python benchmarks/mavlink_bench.py [--vehicles 32] [--seconds 30] [--gcs] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.mavlink import px4

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "px4-demo.toml"


class Listener:
    """Every vehicle's API port: frames counted from their headers (no full decode, so the
    counting keeps up), and vehicle 0's messages decoded for the latency probe."""

    def __init__(self, n: int, off: int) -> None:
        self.socks = []
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            s.bind(("127.0.0.1", px4.ports_of_instance(i).api_remote + off))
            s.setblocking(False)
            self.socks.append(s)
        self.addr0: tuple[str, int] | None = None
        self.counts: dict[int, int] = {}
        self.per_vehicle = np.zeros(n, dtype=np.int64)
        self.lost = np.zeros(n, dtype=np.int64)
        self.last_seq = np.full(n, -1)
        self.mav = mavlink.MAVLink(None, 245, 190)
        self.mav.robust_parsing = True
        self.v0: dict[str, mavlink.MAVLink_message] = {}
        self.counting = False

    def poll(self) -> None:
        for i, s in enumerate(self.socks):
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except BlockingIOError:
                    break
                if i == 0:
                    self.addr0 = addr
                    for m in self.mav.parse_buffer(data) or []:
                        self.v0[m.get_type()] = m
                self._count(i, data)

    def _count(self, i: int, data: bytes) -> None:
        k = 0
        while k + 12 <= len(data) and data[k] == 0xFD:
            length, flags, seq = data[k + 1], data[k + 2], data[k + 4]
            msg_id = data[k + 7] | data[k + 8] << 8 | data[k + 9] << 16
            if self.counting:
                if self.last_seq[i] >= 0:
                    self.lost[i] += (seq - self.last_seq[i] - 1) % 256
                self.per_vehicle[i] += 1
                self.counts[msg_id] = self.counts.get(msg_id, 0) + 1
            self.last_seq[i] = seq
            k += 12 + length + (13 if flags & 1 else 0)

    def send0(self, m: mavlink.MAVLink_message) -> None:
        if self.addr0 is not None:
            self.socks[0].sendto(m.pack(self.mav), self.addr0)


def _wait(listen: Listener, cond, timeout_s: float, what: str) -> None:
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end:
        listen.poll()
        try:
            if cond():
                return
        except KeyError:
            pass
        time.sleep(0.001)
    raise RuntimeError(f"timed out: {what}")


def _command(listen: Listener, cmd: int, *p: float) -> None:
    args = [*p, *[0.0] * (7 - len(p))]
    for _ in range(10):
        listen.v0.pop("COMMAND_ACK", None)
        listen.send0(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *args))
        try:
            _wait(listen, lambda: listen.v0["COMMAND_ACK"].command == cmd, 0.5, f"ack {cmd}")
        except RuntimeError:
            continue
        if listen.v0["COMMAND_ACK"].result != 0:
            raise RuntimeError(f"command {cmd} refused: {listen.v0['COMMAND_ACK'].result}")
        return
    raise RuntimeError(f"no ACK for {cmd}")


def _velocity(listen: Listener, ve: float) -> None:
    nan = float("nan")
    listen.send0(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0xDC7, nan, nan, nan, 0.0, ve, 0.0, nan, nan, nan,
        nan, nan))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=30.0, help="measured wall seconds")
    ap.add_argument("--gcs", action="store_true", help="also stream the GCS link (to nobody)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    n = args.vehicles
    off = px4.free_port_offset(np.random.default_rng(), n)
    tmp = Path(tempfile.mkdtemp())
    scenario = tmp / "bench.toml"
    scenario.write_text(SCENARIO.read_text().replace("count = 8", f"count = {n}"))
    stats_file = tmp / "stats.json"
    cmd = [sys.executable, "-m", "lpac_physics.cli", "serve", str(scenario), "--speed", "1",
           "--port-offset", str(off), "--quiet", "--stats", str(stats_file)]
    if not args.gcs:
        cmd.append("--no-gcs")
    listen = Listener(n, off)
    server = subprocess.Popen(cmd)
    try:
        _wait(listen, lambda: "HEARTBEAT" in listen.v0 and "GLOBAL_POSITION_INT" in listen.v0,
              60, "vehicle 0 telemetry")  # fmt: skip
        # vehicle 0 in the air, in offboard, hovering
        _command(listen, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        _command(listen, mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                 math.nan)  # fmt: skip
        hold = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER)
        _wait(listen, lambda: listen.v0["EXTENDED_SYS_STATE"].landed_state == 2
              and listen.v0["HEARTBEAT"].custom_mode == hold, 60, "takeoff")  # fmt: skip
        for _ in range(10):
            _velocity(listen, 0.0)
            time.sleep(0.05)
            listen.poll()
        _command(listen, mavlink.MAV_CMD_DO_SET_MODE, 1, px4.MainMode.OFFBOARD)
        # the flown setpoint at 100 Hz on vehicle 0, to time when the bridge applies a step
        _command(listen, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                 mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10000)
        # the measured window
        rng = np.random.default_rng(0)
        cpu0 = _cpu_s(server.pid)
        listen.counting = True
        t0 = time.perf_counter()
        latencies: list[float] = []
        ve, last_sp, next_step = 0.0, 0.0, t0 + 2.0
        while time.perf_counter() - t0 < args.seconds:
            listen.poll()
            now = time.perf_counter()
            if now >= next_step:  # a velocity step; keep streaming it at 20 Hz
                ve = -2.0 if ve > 0 else 2.0
                att = listen.v0["ATTITUDE"]
                _velocity(listen, ve)
                last_sp = now
                latencies.append(_actuation(listen, att, ve, lambda v=ve: _velocity(listen, v)))
                next_step = time.perf_counter() + 1.5 + rng.random()
            if now - last_sp > 0.05:
                _velocity(listen, ve)
                last_sp = now
            time.sleep(0.0005)
        wall = time.perf_counter() - t0
        listen.counting = False
        cpu = _cpu_s(server.pid) - cpu0
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(60)
    stats = json.loads(stats_file.read_text())
    received = int(listen.per_vehicle.sum())
    rates = {
        mavlink.mavlink_map[m].msgname: c / wall / n for m, c in sorted(listen.counts.items())
    }
    lat = np.array(latencies).reshape(-1, 2)
    figures = {
        "vehicles": n,
        "wall_s": wall,
        "server_real_time_factor": stats["real_time_factor"],
        "server_late_slices": stats["late_slices"],
        "messages_received": received,
        "least_vehicle_vs_mean": float(listen.per_vehicle.min() / listen.per_vehicle.mean()),
        "messages_per_s": received / wall,
        "messages_lost": int(listen.lost.sum()),
        "server_tx_errors": stats["tx_errors"],
        "server_cpu_fraction": cpu / wall,
        "applied_latency_mean_s": float(np.nanmean(lat[:, 0])),
        "applied_latency_max_s": float(np.nanmax(lat[:, 0])),
        "tilt_latency_mean_s": float(np.nanmean(lat[:, 1])),
        "tilt_latency_max_s": float(np.nanmax(lat[:, 1])),
        "latency_samples": len(lat),
        "latency_missed": int(np.isnan(lat).any(axis=1).sum()),
        "control_period_s": 0.2,
        "rates_hz_per_vehicle": rates,
    }
    if args.json:
        print(json.dumps(figures, indent=1))
        return
    for k, v in figures.items():
        if k != "rates_hz_per_vehicle":
            print(f"{k:>26}: {v:.4g}" if isinstance(v, float) else f"{k:>26}: {v}")
    print("rates per vehicle (Hz) against PX4's defaults:")
    names = {mavlink.mavlink_map[m].msgname: hz for m, hz in px4.API_RATES_HZ.items()}
    for name, hz in rates.items():
        print(f"{name:>26}: {hz:7.2f}  (PX4 {names.get(name, 0):g})")


def _actuation(listen: Listener, before: mavlink.MAVLink_message, ve: float,
               keep) -> tuple[float, float]:  # fmt: skip
    """Simulated seconds from ``before`` (the latest ATTITUDE when the step was sent) to the
    first POSITION_TARGET_LOCAL_NED flying the new east velocity ``ve`` (the bridge applied it)
    and to the first ATTITUDE whose roll or pitch has moved by 1 deg (the drone responds)."""
    end = time.perf_counter() + 5.0
    last = time.perf_counter()
    applied = tilted = math.nan
    while time.perf_counter() < end and (math.isnan(applied) or math.isnan(tilted)):
        listen.poll()
        att, target = listen.v0["ATTITUDE"], listen.v0["POSITION_TARGET_LOCAL_NED"]
        if math.isnan(applied) and target.time_boot_ms > before.time_boot_ms and target.vy == ve:
            applied = (target.time_boot_ms - before.time_boot_ms) / 1000.0
        tilt = math.hypot(att.roll - before.roll, att.pitch - before.pitch)
        if math.isnan(tilted) and att.time_boot_ms > before.time_boot_ms and tilt > 0.0175:
            tilted = (att.time_boot_ms - before.time_boot_ms) / 1000.0
        if time.perf_counter() - last > 0.05:
            keep()
            last = time.perf_counter()
        time.sleep(0.0002)
    return applied, tilted


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


if __name__ == "__main__":
    main()
