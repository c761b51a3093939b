"""Telemetry: one ``Snapshot`` of every vehicle per slice of simulated time (arrays over the
vehicles, NED/FRD and geodetic), the messages built from it, and per-link stream schedules.

The position estimate stands in for PX4's EKF: the true position plus the GPS error (fix minus
truth at each fix) low-passed over ESTIMATE_TAU_S, so it is smooth, carries the GPS bias the
controllers of ``run`` see, and most of the white noise is filtered out as EKF2's fusion with the
IMU does. Rates are in simulated time, as PX4's are in lockstep SITL.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.mavlink import px4
from lpac_physics.mavlink.coordinates import (
    GeoOrigin,
    attitude_ned_frd,
    enu_to_ned,
    euler_zyx,
    rates_flu_to_frd,
    rotation_matrices,
)
from lpac_physics.mavlink.fleet import FlyableSwarm, Vehicles

GRAVITY_MPS2 = 9.80665
ESTIMATE_TAU_S = 1.0  # s; time constant of the estimate's GPS error filter
_NAN21 = [float("nan")] * 21


@dataclass(frozen=True)
class Snapshot:
    """Every vehicle at one instant: (N, ...) arrays, NED/FRD, SI units unless named."""

    time_s: float
    estimate_enu: np.ndarray  # (N, 3) world ENU position estimate
    position_ned: np.ndarray  # (N, 3) about each vehicle's local origin (its home)
    velocity_ned: np.ndarray
    quaternion: np.ndarray  # (N, 4) FRD in NED, w x y z
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    rates_frd: np.ndarray
    accel_frd: np.ndarray  # specific force, m/s^2
    velocity_frd: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    fix_lat_deg: np.ndarray  # latest GPS fix
    fix_lon_deg: np.ndarray
    landed_state: np.ndarray
    system_status: np.ndarray

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000.0)

    @property
    def time_usec(self) -> int:
        return int(self.time_s * 1e6)


class Telemetry:
    """Builds snapshots and messages for the vehicles of ``vehicles`` about ``origin``."""

    def __init__(self, vehicles: Vehicles, origin: GeoOrigin) -> None:
        self.vehicles = vehicles
        self.swarm: FlyableSwarm = vehicles.swarm
        self.origin = origin
        n = self.swarm.num_robots
        self._gps_error = np.zeros((n, 2))
        self._last_fix = np.full((n, 2), np.nan)
        self._fix_period_s = self.swarm.rates.ticks_per_gps * self.swarm.dt_s / max(
            self.swarm.rates.ticks_per_control, 1)
        self._last_v = np.zeros((n, 3))
        self._last_t = 0.0
        self.home_lat, self.home_lon, self.home_alt = origin.to_geodetic(vehicles.state.home)
        self.builders: dict[int, Callable[[Snapshot, int], mavlink.MAVLink_message]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw,
            mavlink.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self.timesync,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def snapshot(self, time_s: float) -> Snapshot:
        sw, v = self.swarm, self.vehicles
        p = sw.positions_3d_m
        fix = sw.measured_positions_m
        new = ~(fix == self._last_fix).all(axis=1)
        if new.any():  # a fix was taken in the slice just run
            first = np.isnan(self._last_fix[:, 0])
            gain = np.where(first, 1.0, 1.0 - np.exp(-self._fix_period_s / ESTIMATE_TAU_S))
            err = fix - p[:, 0:2]
            self._gps_error[new] += gain[new, None] * (err[new] - self._gps_error[new])
            self._last_fix[new] = fix[new]
        est = p.copy()
        est[:, 0:2] += self._gps_error
        vel_enu = sw.true_velocities_mps
        q = attitude_ned_frd(sw.quaternions_wxyz)
        roll, pitch, yaw = euler_zyx(q)
        rates = rates_flu_to_frd(sw.body_rates_radps)
        dt = time_s - self._last_t
        acc_ned = enu_to_ned((vel_enu - self._last_v) / dt) if dt > 0 else np.zeros_like(p)
        self._last_v, self._last_t = vel_enu, time_s
        acc_ned[:, 2] -= GRAVITY_MPS2  # specific force = a - g, g = +9.8 down
        rot = rotation_matrices(q)
        accel = np.einsum("nji,nj->ni", rot, acc_ned)
        vel_ned = enu_to_ned(vel_enu)
        vel_body = np.einsum("nji,nj->ni", rot, vel_ned)
        lat, lon, alt = self.origin.to_geodetic(est)
        flat, flon, _ = self.origin.to_geodetic(np.column_stack([fix, p[:, 2]]))
        return Snapshot(
            time_s, est, enu_to_ned(est - v.state.home), vel_ned, q, roll, pitch, yaw, rates,
            accel, vel_body, lat, lon, alt, flat, flon, v.landed_state(), v.system_status(),
        )  # fmt: skip

    # --- messages of vehicle k -------------------------------------------------------------------
    def heartbeat(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        st = self.vehicles.state
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if st.armed[k]:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        mode = px4.custom_mode(st.main_mode[k], st.sub_mode[k])
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode,
            int(s.system_status[k]), 3,
        )  # fmt: skip

    def attitude(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        r = s.rates_frd[k]
        return mavlink.MAVLink_attitude_message(
            s.time_boot_ms, s.roll[k], s.pitch[k], s.yaw[k], r[0], r[1], r[2]
        )

    def attitude_quaternion(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        q, r = s.quaternion[k], s.rates_frd[k]
        return mavlink.MAVLink_attitude_quaternion_message(
            s.time_boot_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2], (0.0, 0.0, 0.0, 0.0)
        )

    def local_position(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        p, v = s.position_ned[k], s.velocity_ned[k]
        return mavlink.MAVLink_local_position_ned_message(
            s.time_boot_ms, p[0], p[1], p[2], v[0], v[1], v[2]
        )

    def global_position(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        v = s.velocity_ned[k]
        hdg = int(np.degrees(s.yaw[k]) % 360.0 * 100.0) % 36000
        return mavlink.MAVLink_global_position_int_message(
            s.time_boot_ms, _e7(s.lat_deg[k]), _e7(s.lon_deg[k]), int(s.alt_m[k] * 1000),
            int((s.alt_m[k] - self.home_alt[k]) * 1000), _cm(v[0]), _cm(v[1]), _cm(v[2]), hdg,
        )  # fmt: skip

    def sys_status(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        ok = px4.SENSORS if s.system_status[k] != mavlink.MAV_STATE_EMERGENCY else 0
        return mavlink.MAVLink_sys_status_message(
            px4.SENSORS, px4.SENSORS, ok, 200, 16200, 1000, 100, 0, 0, 0, 0, 0, 0
        )

    def extended_sys_state(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state[k])
        )

    def home_position(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_home_position_message(
            _e7(self.home_lat[k]), _e7(self.home_lon[k]), int(self.home_alt[k] * 1000),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, s.time_usec,
        )  # fmt: skip

    def gps_raw(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        v = s.velocity_ned[k]
        cog = int(np.degrees(np.arctan2(v[1], v[0])) % 360.0 * 100.0) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            s.time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, _e7(s.fix_lat_deg[k]),
            _e7(s.fix_lon_deg[k]), int(s.alt_m[k] * 1000), 70, 100, _cm(np.hypot(v[0], v[1])),
            cog, 12,
        )  # fmt: skip

    def altitude(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        a, rel = s.alt_m[k], s.alt_m[k] - self.home_alt[k]
        return mavlink.MAVLink_altitude_message(
            s.time_usec, a, a, -s.position_ned[k, 2], rel, float("nan"), rel
        )

    def battery(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        cells = [4050] * 4 + [65535] * 6
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            1000, -1, -1, 100,
        )  # fmt: skip

    def vfr_hud(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        v = s.velocity_ned[k]
        speed = float(np.hypot(v[0], v[1]))
        heading = int(np.degrees(s.yaw[k]) % 360.0) % 360
        throttle = 50 if s.landed_state[k] != mavlink.MAV_LANDED_STATE_ON_GROUND else 0
        return mavlink.MAVLink_vfr_hud_message(speed, speed, heading, throttle, s.alt_m[k], -v[2])

    def odometry(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        p, q, r, v_body = s.position_ned[k], s.quaternion[k], s.rates_frd[k], s.velocity_frd[k]
        return mavlink.MAVLink_odometry_message(
            s.time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, p[0], p[1],
            p[2], list(q), v_body[0], v_body[1], v_body[2], r[0], r[1], r[2], _NAN21, _NAN21,
            0, mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100,
        )  # fmt: skip

    def highres_imu(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        a, r = s.accel_frd[k], s.rates_frd[k]
        return mavlink.MAVLink_highres_imu_message(
            s.time_usec, a[0], a[1], a[2], r[0], r[1], r[2], 0.21, 0.01, 0.42, 1013.25 -
            0.12 * float(s.alt_m[k] - self.home_alt[k]), 0.0, float(s.alt_m[k]), 25.0, 0x1FFF,
        )  # fmt: skip

    def timesync(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_timesync_message(0, int(s.time_s * 1e9))

    def position_target(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        st = self.vehicles.state
        x, y, z, vx, vy, vz = (float(a) for a in st.applied_raw[k])
        return mavlink.MAVLink_position_target_local_ned_message(
            s.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, int(st.applied_mask[k]), x, y, z,
            vx, vy, vz, 0.0, 0.0, 0.0, float(np.pi / 2 - st.yaw_sp[k]), -float(st.yaw_rate[k]),
        )  # fmt: skip

    def autopilot_version(self, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL
        return mavlink.MAVLink_autopilot_version_message(
            px4.CAPABILITIES, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            int(self.vehicles.system_ids[k]), [0] * 18,
        )  # fmt: skip


def _e7(deg: float) -> int:
    return int(round(float(deg) * 1e7))


def _cm(v: float) -> int:
    return min(max(round(float(v) * 100.0), -32768), 32767)


class StreamSchedule:
    """When each of a link's streams is next due, for every vehicle: (N, M) arrays over the
    stream ids ``ids``; intervals change with MAV_CMD_SET_MESSAGE_INTERVAL, down to
    ``min_interval_s`` (the server's slice: it sends at most once per slice) and never below
    1 / ``px4.MAX_STREAM_HZ``."""

    def __init__(self, num_vehicles: int, default_rates_hz: dict[int, float],
                 min_interval_s: float = 0.0) -> None:  # fmt: skip
        self.min_interval_s = max(float(min_interval_s), 1.0 / px4.MAX_STREAM_HZ)
        ids = set(default_rates_hz) | {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
        self.ids = np.array(sorted(ids))
        self._column = {int(m): i for i, m in enumerate(self.ids)}
        rates = np.array([default_rates_hz.get(int(m), 0.0) for m in self.ids])
        self.default_interval_s = np.where(rates > 0, 1.0 / np.where(rates > 0, rates, 1), np.inf)
        self.interval_s = np.tile(self.default_interval_s, (num_vehicles, 1))
        self.next_s = np.where(np.isfinite(self.interval_s), 0.0, np.inf)

    def knows(self, msg_id: int) -> bool:
        return msg_id in self._column

    def set_interval(self, vehicle: int, msg_id: int, interval_us: float) -> bool:
        """PX4's rule: 0 = the default, -1 = off, > 0 = that interval, or ``min_interval_s``
        if shorter (what will be sent, and what ``interval_us`` reports); False for a message
        that is not a stream here or a bad interval."""
        i = self._column.get(msg_id)
        if i is None or not np.isfinite(interval_us) or interval_us < -1:
            return False
        if interval_us == 0:
            value = self.default_interval_s[i]
        elif interval_us == -1:
            value = np.inf
        elif interval_us > 0:
            value = max(interval_us * 1e-6, self.min_interval_s)
        else:
            return False
        self.interval_s[vehicle, i] = value
        if not np.isfinite(value):
            self.next_s[vehicle, i] = np.inf
        elif not np.isfinite(self.next_s[vehicle, i]):
            self.next_s[vehicle, i] = 0.0  # a stream switched on is due at once
        return True

    def interval_us(self, vehicle: int, msg_id: int) -> int:
        i = self._column.get(msg_id)
        if i is None:
            return 0
        v = self.interval_s[vehicle, i]
        return -1 if not np.isfinite(v) else round(v * 1e6)

    def due(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(vehicles, message ids) due at ``now_s``; their next times move on by one interval
        (to now if they fell more than one behind)."""
        due = self.next_s <= now_s + 1e-9
        rows, cols = np.nonzero(due)
        nxt = self.next_s[rows, cols] + self.interval_s[rows, cols]
        self.next_s[rows, cols] = np.where(nxt < now_s, now_s, nxt)
        return rows, self.ids[cols]
