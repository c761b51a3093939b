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
from lpac_physics.mavlink.codec import Codec, Columns, WireLayout, encode_batch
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
_NAN21 = (float("nan"),) * 21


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
        M = mavlink
        # what each stream or requested message is, and its fields for the vehicles ks
        self.builders: dict[int, tuple[type, Callable[[Snapshot, np.ndarray], Columns]]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: (M.MAVLink_heartbeat_message, self.heartbeat),
            M.MAVLINK_MSG_ID_ATTITUDE: (M.MAVLink_attitude_message, self.attitude),
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                (M.MAVLink_attitude_quaternion_message, self.attitude_quaternion),
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                (M.MAVLink_local_position_ned_message, self.local_position),
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                (M.MAVLink_global_position_int_message, self.global_position),
            M.MAVLINK_MSG_ID_SYS_STATUS: (M.MAVLink_sys_status_message, self.sys_status),
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                (M.MAVLink_extended_sys_state_message, self.extended_sys_state),
            M.MAVLINK_MSG_ID_HOME_POSITION: (M.MAVLink_home_position_message, self.home_position),
            M.MAVLINK_MSG_ID_GPS_RAW_INT: (M.MAVLink_gps_raw_int_message, self.gps_raw),
            M.MAVLINK_MSG_ID_ALTITUDE: (M.MAVLink_altitude_message, self.altitude),
            M.MAVLINK_MSG_ID_BATTERY_STATUS: (M.MAVLink_battery_status_message, self.battery),
            M.MAVLINK_MSG_ID_VFR_HUD: (M.MAVLink_vfr_hud_message, self.vfr_hud),
            M.MAVLINK_MSG_ID_ODOMETRY: (M.MAVLink_odometry_message, self.odometry),
            M.MAVLINK_MSG_ID_HIGHRES_IMU: (M.MAVLink_highres_imu_message, self.highres_imu),
            M.MAVLINK_MSG_ID_TIMESYNC: (M.MAVLink_timesync_message, self.timesync),
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
                (M.MAVLink_position_target_local_ned_message, self.position_target),
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                (M.MAVLink_autopilot_version_message, self.autopilot_version),
        }  # fmt: skip

    def frames(self, msg_id: int, s: Snapshot, ks: np.ndarray, codecs: list[Codec]) -> list[bytes]:
        """Message ``msg_id`` of vehicle ks[i] through codecs[i] (unsigned), all at once."""
        message_class, build = self.builders[msg_id]
        return encode_batch(codecs, message_class, build(s, ks))

    def messages(self, msg_id: int, s: Snapshot, ks: np.ndarray) -> list[mavlink.MAVLink_message]:
        """Message ``msg_id`` of each vehicle of ks as a pymavlink message (signed links)."""
        message_class, build = self.builders[msg_id]
        dtype = WireLayout.of(message_class).dtype
        columns = []
        for name, column in zip(message_class.fieldnames, build(s, ks), strict=False):
            array_field = dtype[name].shape != ()
            values = np.asarray(column).tolist()
            per_vehicle = np.ndim(column) == (2 if array_field else 1)
            columns.append(values if per_vehicle else [values] * len(ks))
        return [message_class(*row) for row in zip(*columns, strict=True)]

    def message(self, msg_id: int, s: Snapshot, k: int) -> mavlink.MAVLink_message:
        """Message ``msg_id`` of vehicle k as a pymavlink message (a reply)."""
        return self.messages(msg_id, s, np.array([k]))[0]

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

    # --- fields of the vehicles ks, in each message's constructor order -------------------------
    def heartbeat(self, s: Snapshot, ks: np.ndarray) -> Columns:
        st = self.vehicles.state
        base = np.where(st.armed[ks], mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)  # fmt: skip
        mode = px4.custom_modes(st.main_mode[ks], st.sub_mode[ks])
        return (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode,
                s.system_status[ks], 3)  # fmt: skip

    def attitude(self, s: Snapshot, ks: np.ndarray) -> Columns:
        r = s.rates_frd[ks]
        return (s.time_boot_ms, s.roll[ks], s.pitch[ks], s.yaw[ks], r[:, 0], r[:, 1], r[:, 2])

    def attitude_quaternion(self, s: Snapshot, ks: np.ndarray) -> Columns:
        q, r = s.quaternion[ks], s.rates_frd[ks]
        return (s.time_boot_ms, q[:, 0], q[:, 1], q[:, 2], q[:, 3], r[:, 0], r[:, 1], r[:, 2],
                (0.0, 0.0, 0.0, 0.0))  # fmt: skip

    def local_position(self, s: Snapshot, ks: np.ndarray) -> Columns:
        p, v = s.position_ned[ks], s.velocity_ned[ks]
        return (s.time_boot_ms, p[:, 0], p[:, 1], p[:, 2], v[:, 0], v[:, 1], v[:, 2])

    def global_position(self, s: Snapshot, ks: np.ndarray) -> Columns:
        v, alt = s.velocity_ned[ks], s.alt_m[ks]
        return (
            s.time_boot_ms, _e7(s.lat_deg[ks]), _e7(s.lon_deg[ks]), _mm(alt),
            _mm(alt - self.home_alt[ks]), _cm(v[:, 0]), _cm(v[:, 1]), _cm(v[:, 2]),
            _centidegrees(np.degrees(s.yaw[ks])),
        )  # fmt: skip

    def sys_status(self, s: Snapshot, ks: np.ndarray) -> Columns:
        ok = np.where(s.system_status[ks] != mavlink.MAV_STATE_EMERGENCY, px4.SENSORS, 0)
        return (px4.SENSORS, px4.SENSORS, ok, 200, 16200, 1000, 100, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, s: Snapshot, ks: np.ndarray) -> Columns:
        return (mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state[ks])

    def home_position(self, s: Snapshot, ks: np.ndarray) -> Columns:
        return (
            _e7(self.home_lat[ks]), _e7(self.home_lon[ks]), _mm(self.home_alt[ks]),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, s.time_usec,
        )  # fmt: skip

    def gps_raw(self, s: Snapshot, ks: np.ndarray) -> Columns:
        v = s.velocity_ned[ks]
        return (
            s.time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, _e7(s.fix_lat_deg[ks]),
            _e7(s.fix_lon_deg[ks]), _mm(s.alt_m[ks]), 70, 100, _cm(np.hypot(v[:, 0], v[:, 1])),
            _centidegrees(np.degrees(np.arctan2(v[:, 1], v[:, 0]))), 12,
        )  # fmt: skip

    def altitude(self, s: Snapshot, ks: np.ndarray) -> Columns:
        a = s.alt_m[ks]
        rel = a - self.home_alt[ks]
        return (s.time_usec, a, a, -s.position_ned[ks, 2], rel, float("nan"), rel)

    def battery(self, s: Snapshot, ks: np.ndarray) -> Columns:
        return (0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500,
                _CELLS_MV, 1000, -1, -1, 100)  # fmt: skip

    def vfr_hud(self, s: Snapshot, ks: np.ndarray) -> Columns:
        v = s.velocity_ned[ks]
        speed = np.hypot(v[:, 0], v[:, 1])
        heading = np.trunc(np.degrees(s.yaw[ks]) % 360.0).astype(np.int64) % 360
        throttle = np.where(s.landed_state[ks] != mavlink.MAV_LANDED_STATE_ON_GROUND, 50, 0)
        return (speed, speed, heading, throttle, s.alt_m[ks], -v[:, 2])

    def odometry(self, s: Snapshot, ks: np.ndarray) -> Columns:
        p, r, v_body = s.position_ned[ks], s.rates_frd[ks], s.velocity_frd[ks]
        return (
            s.time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, p[:, 0],
            p[:, 1], p[:, 2], s.quaternion[ks], v_body[:, 0], v_body[:, 1], v_body[:, 2],
            r[:, 0], r[:, 1], r[:, 2], _NAN21, _NAN21, 0, mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100,
        )  # fmt: skip

    def highres_imu(self, s: Snapshot, ks: np.ndarray) -> Columns:
        a, r, alt = s.accel_frd[ks], s.rates_frd[ks], s.alt_m[ks]
        pressure_hpa = 1013.25 - 0.12 * (alt - self.home_alt[ks])
        return (s.time_usec, a[:, 0], a[:, 1], a[:, 2], r[:, 0], r[:, 1], r[:, 2], 0.21, 0.01,
                0.42, pressure_hpa, 0.0, alt, 25.0, 0x1FFF)  # fmt: skip

    def timesync(self, s: Snapshot, ks: np.ndarray) -> Columns:
        return (0, int(s.time_s * 1e9))

    def position_target(self, s: Snapshot, ks: np.ndarray) -> Columns:
        st = self.vehicles.state
        raw = st.applied_raw[ks]
        return (
            s.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, st.applied_mask[ks], raw[:, 0],
            raw[:, 1], raw[:, 2], raw[:, 3], raw[:, 4], raw[:, 5], 0.0, 0.0, 0.0,
            np.pi / 2 - st.yaw_sp[ks], -st.yaw_rate[ks],
        )  # fmt: skip

    def autopilot_version(self, s: Snapshot, ks: np.ndarray) -> Columns:
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL
        return (px4.CAPABILITIES, version, version, 0, 0, _ZEROS8, _ZEROS8, _ZEROS8, 0, 0,
                self.vehicles.system_ids[ks], _ZEROS18)  # fmt: skip


_CELLS_MV = (4050,) * 4 + (65535,) * 6  # four cells, the rest unused (UINT16_MAX)
_ZEROS8 = (0,) * 8
_ZEROS18 = (0,) * 18


def _e7(deg: np.ndarray) -> np.ndarray:
    return np.rint(deg * 1e7).astype(np.int64)


def _mm(m: np.ndarray) -> np.ndarray:
    return np.trunc(m * 1000.0).astype(np.int64)


def _cm(v: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(v * 100.0), -32768, 32767).astype(np.int64)


def _centidegrees(deg: np.ndarray) -> np.ndarray:
    return np.trunc(deg % 360.0 * 100.0).astype(np.int64) % 36000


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
