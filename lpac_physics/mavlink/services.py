"""Link services a PX4 autopilot answers besides flying: parameters, (empty) mission, fence and
rally lists, message requests and intervals, PING, TIMESYNC, and UNSUPPORTED for the rest."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.mavlink.fleet import Response
from lpac_physics.mavlink.px4_params import ParamStore
from lpac_physics.mavlink.telemetry import StreamSchedule, Telemetry

_MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY, mavlink.MAV_MISSION_TYPE_ALL)  # fmt: skip


def command(k: int, cmd: int, p: tuple[float, ...], schedule: StreamSchedule,
            telemetry: Telemetry) -> tuple[int, Response]:  # fmt: skip
    """A non-flight COMMAND_LONG / COMMAND_INT: its MAV_RESULT and what to send with the ACK."""
    out = Response()
    if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
        capabilities = cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        msg_id = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION if capabilities else _int(p[0])
        if msg_id not in telemetry.builders:
            return mavlink.MAV_RESULT_DENIED, out
        out.requested.append(msg_id)
        return mavlink.MAV_RESULT_ACCEPTED, out
    if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        msg_id = _int(p[0])
        ok = msg_id is not None and schedule.set_interval(k, msg_id, p[1])
        return (mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED), out
    if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
        msg_id = _int(p[0])
        if msg_id is None or not schedule.knows(msg_id):
            return mavlink.MAV_RESULT_DENIED, out
        out.messages.append(
            mavlink.MAVLink_message_interval_message(msg_id, schedule.interval_us(k, msg_id))
        )
        return mavlink.MAV_RESULT_ACCEPTED, out
    return mavlink.MAV_RESULT_UNSUPPORTED, out


def _int(x: float) -> int | None:
    """A float parameter that must hold a whole message id; None if it does not."""
    if not math.isfinite(x) or x != int(x) or not 0 <= x < 2**24:
        return None
    return int(x)


def params(k: int, m: mavlink.MAVLink_message, store: ParamStore) -> list[mavlink.MAVLink_message]:
    """PARAM_REQUEST_LIST -> every PARAM_VALUE; PARAM_REQUEST_READ -> one (nothing if unknown,
    as PX4); PARAM_SET -> the value now held, echoed."""
    kind = m.get_type()
    if kind == "PARAM_REQUEST_LIST":
        return [store.message(k, i) for i in range(len(store))]
    name = _param_name(m.param_id)
    if kind == "PARAM_REQUEST_READ":
        i = store.find(name, int(m.param_index))
    else:
        i = store.set(k, name, float(m.param_value), int(m.param_type))
    return [] if i is None else [store.message(k, i)]


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def mission(m: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
    """Empty mission, fence and rally lists; uploads are refused (none is flown here)."""
    sender = (m.get_srcSystem(), m.get_srcComponent())
    mission_type = int(getattr(m, "mission_type", 0))
    if mission_type not in _MISSION_TYPES:
        return [mavlink.MAVLink_mission_ack_message(
            *sender, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]  # fmt: skip
    kind = m.get_type()
    if kind == "MISSION_REQUEST_LIST":
        return [mavlink.MAVLink_mission_count_message(*sender, 0, mission_type)]
    if kind == "MISSION_CLEAR_ALL" or (kind == "MISSION_COUNT" and m.count == 0):
        return [mavlink.MAVLink_mission_ack_message(
            *sender, mavlink.MAV_MISSION_ACCEPTED, mission_type)]  # fmt: skip
    return [mavlink.MAVLink_mission_ack_message(
        *sender, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]  # fmt: skip
