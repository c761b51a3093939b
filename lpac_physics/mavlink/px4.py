"""What PX4 looks like on MAVLink: ids, ports, mode encoding, default stream rates, parameters.

Sources: ../shared/design/PX4_MAVLINK.md (PX4-Autopilot, MAVSDK, QGroundControl, MAVROS).
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.enums import CodeEnum

AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1: the only component MAVSDK treats as autopilot
# PX4 SITL instance j: the API (offboard) link binds 14580 + j and sends to 14540 + j; the GCS
# link binds 18570 + j and sends to 14550.
API_LOCAL_PORT = 14580
API_REMOTE_PORT = 14540
GCS_LOCAL_PORT = 18570
GCS_REMOTE_PORT = 14550
# From j = 10 PX4's API client port would be the GCS's 14550, from j = 40 another instance's
# bound port; instances 10 and up get a block of their own (ports_of_instance).
PX4_BLOCK_INSTANCES = 10
API_LOCAL_PORT_BEYOND = 14900  # + j: 14910-15154
API_REMOTE_PORT_BEYOND = 14600  # + j: 14610-14854
MAX_INSTANCE = 254  # system id = instance + 1 <= 255


@dataclass(frozen=True)
class InstancePorts:
    """The UDP ports of one simulated vehicle, before any port offset: its API link binds
    ``api_local`` and sends to ``api_remote`` (where MAVSDK listens); its GCS link binds
    ``gcs_local`` and sends to ``gcs_remote`` (QGroundControl's 14550, shared by all)."""

    api_local: int
    api_remote: int
    gcs_local: int
    gcs_remote: int


def ports_of_instance(instance: int) -> InstancePorts:
    """PX4 SITL's ports for instances 0-9; for 10-254 the API link moves to a block of its own
    (binds 14900 + j, sends to 14600 + j), so no port of any instance is another's or the GCS's.
    """
    if not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(f"instance {instance}: need 0-{MAX_INSTANCE} (system id = instance + 1)")
    if instance < PX4_BLOCK_INSTANCES:
        api = (API_LOCAL_PORT + instance, API_REMOTE_PORT + instance)
    else:
        api = (API_LOCAL_PORT_BEYOND + instance, API_REMOTE_PORT_BEYOND + instance)
    return InstancePorts(*api, GCS_LOCAL_PORT + instance, GCS_REMOTE_PORT)


def port_ranges(ports: list[int]) -> str:
    """Ports as runs: [14540, 14541, 14610] -> "14540-14541, 14610"."""
    runs: list[list[int]] = []
    for p in sorted(ports):
        if runs and p == runs[-1][1] + 1:
            runs[-1][1] = p
        else:
            runs.append([p, p])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)
# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)


class MainMode(CodeEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoMode(CodeEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3  # Hold
    MISSION = 4
    RTL = 5
    LAND = 6


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's packed custom_mode: (sub_mode << 24) | (main_mode << 16)."""
    return (int(sub) << 24) | (int(main) << 16)


def custom_modes(main: np.ndarray, sub: np.ndarray) -> np.ndarray:
    """``custom_mode`` of arrays of main and sub modes."""
    return (np.asarray(sub, np.int64) << 24) | (np.asarray(main, np.int64) << 16)


def split_custom_mode(value: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a packed custom_mode."""
    return (int(value) >> 16) & 0xFF, (int(value) >> 24) & 0xFF


# SYS_STATUS sensor bits MAVSDK derives "position ok" and "armable" from
GYRO, ACCEL, MAG, GPS = 0x1, 0x2, 0x4, 0x20
PREARM_CHECK = 0x10000000
SENSORS = GYRO | ACCEL | MAG | GPS | PREARM_CHECK

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# Streams PX4 sends by default, Hz: message id -> rate (the onboard/API link, and the GCS link).
_M = mavlink
API_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,  # on each fix (the GPS rate)
    _M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    _M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    _M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    _M.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
}
GCS_RATES_HZ: dict[int, float] = {
    **API_RATES_HZ,
    _M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
}
# SET_MESSAGE_INTERVAL is honoured up to this rate, and up to one message per slice of the
# server's loop (PX4 caps streams at the link's rate too)
MAX_STREAM_HZ = 500.0


class OffboardLossAction(CodeEnum):
    """COM_OBL_RC_ACT values this simulator flies (no RC: Position mode holds)."""

    POSITION = 0
    RETURN = 3
    LAND = 4
    HOLD = 5


@dataclass(frozen=True)
class ParamSpec:
    """A PX4 parameter: name (at most 16 characters), default, MAV_PARAM_TYPE, allowed range."""

    name: str
    default: float
    kind: int
    lo: float
    hi: float
    choices: tuple[int, ...] = ()
    read_only: bool = False


_I32, _F32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


def px4_params(cruise_altitude_m: float, max_speed_mps: float) -> tuple[ParamSpec, ...]:
    """The parameters clients read (MAVSDK, QGC). The takeoff and return altitudes default to
    the coverage altitude, where the camera sees the sensor's field of view, so that a plain
    takeoff (param7 NaN) goes there; PX4's defaults are 2.5 m and 60 m, and PARAM_SET sets
    them (NAV_TAKEOFF's param7 is raised to home + MIS_TAKEOFF_ALT, as PX4 does)."""
    return (
        ParamSpec("MIS_TAKEOFF_ALT", cruise_altitude_m, _F32, 0.0, 10000.0),
        ParamSpec("MPC_XY_CRUISE", max_speed_mps, _F32, 0.0, 20.0),
        ParamSpec("MPC_XY_VEL_MAX", max_speed_mps, _F32, 0.0, 20.0),
        ParamSpec("RTL_RETURN_ALT", cruise_altitude_m, _F32, 0.0, 10000.0),
        ParamSpec("COM_OF_LOSS_T", 1.0, _F32, 0.0, 60.0),
        ParamSpec("COM_OBL_RC_ACT", 0, _I32, 0, 7, tuple(int(a) for a in OffboardLossAction)),
        ParamSpec("COM_DISARM_PRFLT", 10.0, _F32, -1.0, 20.0),
        ParamSpec("COM_DISARM_LAND", 2.0, _F32, -1.0, 20.0),
        ParamSpec("MAV_SYS_ID", 1, _I32, 1, 255, read_only=True),  # each vehicle's own id
        ParamSpec("SYS_AUTOSTART", 4001, _I32, 0, 9999999, read_only=True),
        ParamSpec("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, _I32, 0, 255, read_only=True),
    )


def free_port_offset(rng: np.random.Generator, vehicles: int, first_instance: int = 0) -> int:
    """A ``--port-offset`` whose API ports (both ends) and GCS ports for ``vehicles`` vehicles are
    all free on 127.0.0.1 right now (for tests and benchmarks that run beside other servers)."""
    for _ in range(50):
        off = int(rng.integers(1000, 20000))
        ports = {GCS_REMOTE_PORT + off}
        for j in range(first_instance, first_instance + vehicles):
            p = ports_of_instance(j)
            ports.update(q + off for q in (p.api_local, p.api_remote, p.gcs_local))
        socks = []
        try:
            for port in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return off
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range on 127.0.0.1; stop other MAVLink servers")
