"""PX4's vehicle logic for N drones at once: arming, modes, commands, offboard setpoints and the
offboard-loss failsafe, on top of the swarm's flight phases.

State is one array per quantity over the vehicles (``FleetState``); a message changes one row,
and each control period (``control``, ``after_period``) is computed for all rows together.
Positions, velocities and yaw are world ENU here; ``setpoint`` converts the NED/FRD message.

Altitudes are each drone's own (``physics.swarm``: altitude setpoints and vertical velocity
commands), as PX4 flies them: an offboard setpoint's z (or, when z is ignored, its vz; NED
down-positive, converted to ENU up in ``setpoint``) is flown, a setpoint that ignores both
holds the altitude; MAV_CMD_NAV_TAKEOFF climbs to param7 (AMSL; NaN: MIS_TAKEOFF_ALT above
home), raised to home + MIS_TAKEOFF_ALT and never below the current altitude, as PX4's
navigator does; Hold holds the altitude where it starts, Return climbs to RTL_RETURN_ALT above
home first if lower. Altitudes are clipped to what the swarm flies (``altitude_range_m``: above
its crash altitude, at most its ceiling). Commands are applied at the swarm's control-period
boundaries, the latest setpoint of each vehicle at each boundary.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.control.backend import Backend
from lpac_physics.enums import CodeEnum
from lpac_physics.mavlink.coordinates import ned_to_enu, wrap_pi, yaw_ned_to_enu
from lpac_physics.mavlink.px4 import AutoMode, MainMode, OffboardLossAction
from lpac_physics.mavlink.px4_params import ParamStore
from lpac_physics.physics.params import Rates
from lpac_physics.physics.swarm import Mode

R = mavlink  # MAV_RESULT_* and friends
ARM_FORCE_MAGIC = 21196.0
RTL_ARRIVED_M = 1.0  # m from home: return -> land
CLIMB_MPS = 0.2  # m/s up: an offboard setpoint that climbs (takes off from the ground)
CLIMB_M = 0.5  # m above the drone: an offboard position setpoint that climbs
# m; a takeoff altitude this far below home + MIS_TAKEOFF_ALT is raised with a warning, as
# PX4's navigator (takeoff.cpp) does; closer, silently
TAKEOFF_RAISE_QUIET_M = 0.1
# deg/s; the heading commanded to the swarm turns towards the setpoint no faster than this, as
# PX4's attitude loop limits yaw rate (MC_YAWRATE_MAX); the swarm's SO(3) tracker has no such
# limit, and its attitude error vanishes at a 180 deg yaw error (the drone then stops steering)
YAW_SLEW_DEG_S = 90.0
# m/s^2; position targets (offboard, Hold, Return) are approached on this braking profile, below
# PX4's MPC_ACC_HOR (3) because the swarm's velocity tracker lags by ~0.35 s
BRAKE_MPS2 = 1.5
NEAR_M = 1.0  # m; closer than this a target is one displacement away
# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (1 = ignore)
_POS_XY, _POS_Z, _VEL_XY, _VEL_Z, _ACC, _YAW, _YAW_RATE = 0x3, 0x4, 0x18, 0x20, 0x1C0, 0x400, 0x800
_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
           mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)  # fmt: skip


class FlyableSwarm(Backend, Protocol):
    """What the vehicles need of ``physics.MujocoSwarm``: the run loop's ``Backend`` and the
    autopilot's handles on each drone (phases, altitude and yaw setpoints, sliced steps)."""

    modes: np.ndarray
    ticks: int
    rates: Rates

    @property
    def positions_3d_m(self) -> np.ndarray: ...

    @property
    def quaternions_wxyz(self) -> np.ndarray: ...

    @property
    def true_velocities_mps(self) -> np.ndarray: ...

    @property
    def body_rates_radps(self) -> np.ndarray: ...

    @property
    def altitude_range_m(self) -> tuple[float, float]: ...

    def set_phases(self, robots: np.ndarray, mode: Mode) -> None: ...

    def set_altitude_setpoints(
        self, robots: np.ndarray, altitude_m: np.ndarray | float
    ) -> None: ...

    def set_vertical_velocity(
        self, robots: np.ndarray, velocity_mps: np.ndarray | float
    ) -> None: ...

    def set_yaw_setpoints(self, yaw_rad: np.ndarray) -> None: ...

    def step_slices(self, velocities_mps: np.ndarray, slices: int) -> Iterator[None]: ...


class Setpoint(CodeEnum):
    NONE = 0
    VELOCITY = 1
    POSITION = 2


@dataclass
class FleetState:
    """PX4 state of every vehicle, (N, ...) arrays; world ENU."""

    armed: np.ndarray
    main_mode: np.ndarray
    sub_mode: np.ndarray
    failsafe: np.ndarray
    flew: np.ndarray  # left the ground since arming
    armed_at_s: np.ndarray
    landed_at_s: np.ndarray  # NaN while not down after a flight
    setpoint_at_s: np.ndarray  # last accepted setpoint (-inf: none)
    setpoint_kind: np.ndarray
    setpoint_velocity: np.ndarray  # (N, 2) m/s
    setpoint_position: np.ndarray  # (N, 2) m
    setpoint_up: np.ndarray  # (N,) m, the altitude to fly to (NaN: the setpoint ignores z)
    setpoint_climb_mps: np.ndarray  # (N,) m/s up, the vertical velocity (NaN: vz ignored too)
    setpoint_climbs: np.ndarray
    setpoint_raw: np.ndarray  # (N, 6) the NED x y z vx vy vz last received
    setpoint_mask: np.ndarray
    applied_raw: np.ndarray  # (N, 6) and mask of the setpoint flown since the last boundary:
    applied_mask: np.ndarray  # what POSITION_TARGET_LOCAL_NED reports, as PX4's does
    yaw_sp: np.ndarray  # rad, the setpoint
    yaw_cmd: np.ndarray  # rad, what the swarm is told (slewed towards yaw_sp)
    yaw_rate: np.ndarray  # rad/s, ENU (counter-clockwise)
    hold_xy: np.ndarray  # (N, 2) where Hold holds
    home: np.ndarray  # (N, 3) home = local origin (start on the ground)

    @classmethod
    def initial(cls, home_enu: np.ndarray) -> FleetState:
        n = len(home_enu)
        return cls(
            armed=np.zeros(n, bool), main_mode=np.full(n, int(MainMode.AUTO)),
            sub_mode=np.full(n, int(AutoMode.LOITER)), failsafe=np.zeros(n, bool),
            flew=np.zeros(n, bool), armed_at_s=np.zeros(n), landed_at_s=np.full(n, np.nan),
            setpoint_at_s=np.full(n, -np.inf), setpoint_kind=np.zeros(n, int),
            setpoint_velocity=np.zeros((n, 2)), setpoint_position=np.zeros((n, 2)),
            setpoint_up=np.full(n, np.nan), setpoint_climb_mps=np.full(n, np.nan),
            setpoint_climbs=np.zeros(n, bool), setpoint_raw=np.zeros((n, 6)),
            setpoint_mask=np.full(n, 0xFFF), applied_raw=np.zeros((n, 6)),
            applied_mask=np.full(n, 0xFFF), yaw_sp=np.zeros(n), yaw_cmd=np.zeros(n),
            yaw_rate=np.zeros(n), hold_xy=np.array(home_enu[:, 0:2], dtype=float),
            home=np.array(home_enu, dtype=float),
        )  # fmt: skip


@dataclass
class RejectCounters:
    wrong_target: int = 0  # addressed to another system or component
    bad_values: int = 0  # non-finite or out-of-range fields, unknown frames or masks


@dataclass
class Notice:
    """A STATUSTEXT for every link of one vehicle."""

    vehicle: int
    severity: int
    text: str


@dataclass
class Response:
    """What a handled message asks the link to send back: messages to the sender, message ids
    to build from telemetry (REQUEST_MESSAGE), and whether to send a heartbeat right away."""

    messages: list[mavlink.MAVLink_message] = field(default_factory=list)
    requested: list[int] = field(default_factory=list)
    heartbeat: bool = False


class Vehicles:
    """The PX4 logic of all drones of ``swarm``.

    Args:
      swarm: the drones (``FlyableSwarm``); they start LANDED, disarmed.
      system_ids: (N,) MAVLink system ids.
      params: every vehicle's parameters.
      dt_s: control period (s): position targets are flown as (target - p) / dt, the law the
        swarm's commands are made for.
      origin_alt_m: AMSL altitude (m) of the world origin (z = 0), the reference of
        MAV_CMD_NAV_TAKEOFF's param7.
    """

    def __init__(self, swarm: FlyableSwarm, system_ids: np.ndarray, params: ParamStore,
                 dt_s: float, origin_alt_m: float) -> None:  # fmt: skip
        self.swarm = swarm
        self.system_ids = np.asarray(system_ids, dtype=np.int64)
        self.params = params
        self.dt_s = float(dt_s)
        self.origin_alt_m = float(origin_alt_m)
        n = swarm.num_robots
        flying = swarm.modes != Mode.LANDED
        if flying.any():
            swarm.set_phases(np.flatnonzero(flying), Mode.LANDED)
        home = np.column_stack([swarm.positions_3d_m[:, 0:2], np.zeros(n)])
        self.state = FleetState.initial(home)
        self.rejected = RejectCounters()
        self.notices: list[Notice] = []

    # --- queries ---------------------------------------------------------------------------------
    def offboard_available(self, k: int, now_s: float) -> bool:
        """PX4's rule: a setpoint younger than COM_OF_LOSS_T."""
        return now_s - self.state.setpoint_at_s[k] < self.params.column("COM_OF_LOSS_T")[k]

    def system_status(self) -> np.ndarray:
        s = self.state
        status = np.where(s.armed, mavlink.MAV_STATE_ACTIVE, mavlink.MAV_STATE_STANDBY)
        status = np.where(s.failsafe, mavlink.MAV_STATE_CRITICAL, status)
        return np.where(self.swarm.modes >= Mode.EXCLUDED, mavlink.MAV_STATE_EMERGENCY, status)

    def landed_state(self) -> np.ndarray:
        m = self.swarm.modes
        out = np.full(len(m), mavlink.MAV_LANDED_STATE_ON_GROUND)
        out[m == Mode.TAKEOFF] = mavlink.MAV_LANDED_STATE_TAKEOFF
        out[m == Mode.COVER] = mavlink.MAV_LANDED_STATE_IN_AIR
        out[m == Mode.LANDING] = mavlink.MAV_LANDED_STATE_LANDING
        # a drone in TAKEOFF that has not left the ground yet is still on it
        return np.where((m == Mode.TAKEOFF) & (self.swarm.positions_3d_m[:, 2] < 0.5),
                        mavlink.MAV_LANDED_STATE_ON_GROUND, out)  # fmt: skip

    # --- messages --------------------------------------------------------------------------------
    def targets_me(self, k: int, system: int, component: int, broadcast_ok: bool) -> bool:
        ok_sys = system == self.system_ids[k] or (broadcast_ok and system == 0)
        if ok_sys and component in (0, 1):
            return True
        self.rejected.wrong_target += 1
        return False

    def command(self, k: int, command: int, p: tuple[float, ...], now_s: float,
                estimate: np.ndarray) -> int | None:  # fmt: skip
        """Run a vehicle command (COMMAND_LONG / COMMAND_INT); its MAV_RESULT, or None if it is
        not a vehicle command (the link's services handle it)."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(k, p[0], p[1], now_s)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._set_mode(k, MainMode.AUTO, AutoMode.TAKEOFF, now_s, estimate, p[6])
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self._set_mode(k, MainMode.AUTO, AutoMode.LAND, now_s, estimate)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(k, MainMode.AUTO, AutoMode.RTL, now_s, estimate)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]) or not int(p[0]) & 1:
                self.rejected.bad_values += 1
                return R.MAV_RESULT_DENIED
            return self._set_mode(k, int(p[1]), int(p[2]), now_s, estimate)
        return None

    def set_mode_message(self, k: int, base_mode: int, custom: int, now_s: float,
                         estimate: np.ndarray) -> int:  # fmt: skip
        """SET_MODE (MAVROS): the packed custom_mode; no ACK is sent for it."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.rejected.bad_values += 1
            return R.MAV_RESULT_DENIED
        return self._set_mode(k, (custom >> 16) & 0xFF, (custom >> 24) & 0xFF, now_s, estimate)

    def setpoint(self, k: int, m: mavlink.MAVLink_set_position_target_local_ned_message,
                 now_s: float, estimate: np.ndarray, yaw_ned: float) -> bool:  # fmt: skip
        """Store a SET_POSITION_TARGET_LOCAL_NED; False (and counted) if it cannot be flown."""
        mask = int(m.type_mask)
        use_pos, use_vel = not mask & _POS_XY, not mask & _VEL_XY
        use_z, use_vz = not mask & _POS_Z, not mask & _VEL_Z
        use_yaw, use_rate = not mask & _YAW, not mask & _YAW_RATE
        used = [m.x, m.y] * use_pos + [m.z] * use_z + [m.vx, m.vy] * use_vel + [m.vz] * use_vz
        used += [m.yaw] * use_yaw + [m.yaw_rate] * use_rate
        if (m.coordinate_frame not in _FRAMES or not (use_pos or use_vel)
                or not all(math.isfinite(v) and abs(v) < 1e9 for v in used)):  # fmt: skip
            self.rejected.bad_values += 1
            return False
        s = self.state
        body = m.coordinate_frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        c, sn = (math.cos(yaw_ned), math.sin(yaw_ned)) if body else (1.0, 0.0)
        here = estimate[k]
        base = s.home[k] if m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED else here
        # the body frames turn with the heading only (PX4), so z and vz are NED's in every frame
        target = base + ned_to_enu(np.array([c * m.x - sn * m.y, sn * m.x + c * m.y, m.z]))
        velocity = ned_to_enu(np.array([c * m.vx - sn * m.vy, sn * m.vx + c * m.vy, m.vz]))
        if use_pos:
            s.setpoint_position[k] = target[0:2]
            s.setpoint_kind[k] = Setpoint.POSITION
        else:
            s.setpoint_velocity[k] = velocity[0:2]
            s.setpoint_kind[k] = Setpoint.VELOCITY
        s.setpoint_up[k] = target[2] if use_z else np.nan
        s.setpoint_climb_mps[k] = velocity[2] if use_vz and not use_z else np.nan
        s.setpoint_climbs[k] = (target[2] > here[2] + CLIMB_M) if use_z else (
            use_vz and velocity[2] > CLIMB_MPS)  # fmt: skip
        if use_yaw:
            s.yaw_sp[k] = float(yaw_ned_to_enu(m.yaw))
        s.yaw_rate[k] = -m.yaw_rate if use_rate else 0.0
        s.setpoint_raw[k] = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        s.setpoint_mask[k] = mask
        s.setpoint_at_s[k] = now_s
        return True

    # --- every control period --------------------------------------------------------------------
    def control(self, now_s: float, estimate: np.ndarray) -> np.ndarray:
        """The (N, 2) horizontal commands of the coming control period (the swarm flies them
        for drones that are covering), after the failsafe check and mode-driven phases."""
        s, modes = self.state, self.swarm.modes
        timeout = self.params.column("COM_OF_LOSS_T")
        offboard = s.main_mode == MainMode.OFFBOARD
        for k in np.flatnonzero(offboard & (now_s - s.setpoint_at_s > timeout)).tolist():
            self._offboard_lost(k, now_s, estimate)
        offboard = s.main_mode == MainMode.OFFBOARD
        auto = s.main_mode == MainMode.AUTO
        # a client's position targets are in its frame, the estimate's; Hold and Return fly
        # on the drone's own (true) position, as PX4's EKF-smoothed estimate would
        p_est, p_true = estimate[:, 0:2], self.swarm.positions_3d_m[:, 0:2]
        u = np.zeros((len(modes), 2))
        vel = offboard & (s.setpoint_kind == Setpoint.VELOCITY)
        u[vel] = s.setpoint_velocity[vel]
        s.applied_raw[offboard] = s.setpoint_raw[offboard]
        s.applied_mask[offboard] = s.setpoint_mask[offboard]
        to_target = offboard & (s.setpoint_kind == Setpoint.POSITION)
        u[to_target] = self._go_to(s.setpoint_position[to_target] - p_est[to_target])
        goal = np.full((len(modes), 2), np.nan)
        hold = auto & (s.sub_mode == AutoMode.LOITER)
        goal[hold] = s.hold_xy[hold]
        rtl = auto & (s.sub_mode == AutoMode.RTL)
        goal[rtl] = s.home[rtl, 0:2]
        has_goal = ~np.isnan(goal[:, 0])
        u[has_goal] = self._go_to(goal[has_goal] - p_true[has_goal])
        home_dist = np.linalg.norm(s.home[:, 0:2] - p_true, axis=1)
        arrived = rtl & (modes == Mode.COVER) & (home_dist < RTL_ARRIVED_M)
        if arrived.any():
            self.swarm.set_phases(np.flatnonzero(arrived), Mode.LANDING)
        self._fly_vertical(offboard & (s.setpoint_kind != Setpoint.NONE))
        climb = offboard & s.armed & (modes == Mode.LANDED) & s.setpoint_climbs
        if climb.any():
            self.swarm.set_phases(np.flatnonzero(climb), Mode.TAKEOFF)
        s.yaw_sp = wrap_pi(s.yaw_sp + s.yaw_rate * self.dt_s)
        turn = math.radians(YAW_SLEW_DEG_S) * self.dt_s
        s.yaw_cmd = wrap_pi(s.yaw_cmd + np.clip(wrap_pi(s.yaw_sp - s.yaw_cmd), -turn, turn))
        self.swarm.set_yaw_setpoints(s.yaw_cmd)
        return u

    def _fly_vertical(self, rows: np.ndarray) -> None:
        """The vertical part of the offboard setpoints of ``rows`` (N,): to the altitude z where
        it is used, else at the vertical velocity, 0 (hold) where vz is ignored too."""
        s = self.state
        lo, hi = self.swarm.altitude_range_m
        to_altitude = rows & np.isfinite(s.setpoint_up)
        if to_altitude.any():
            self.swarm.set_altitude_setpoints(
                np.flatnonzero(to_altitude), np.clip(s.setpoint_up[to_altitude], lo, hi)
            )
        by_rate = rows & ~to_altitude
        if by_rate.any():
            self.swarm.set_vertical_velocity(
                np.flatnonzero(by_rate), np.nan_to_num(s.setpoint_climb_mps[by_rate])
            )

    def _takeoff_altitude(self, k: int, param7_amsl_m: float, estimate: np.ndarray) -> float:
        """PX4's takeoff altitude (navigator ``Takeoff::set_takeoff_position``) as world z (m):
        param7 (AMSL) if finite, at least home + MIS_TAKEOFF_ALT, never below the vehicle; then
        clipped to what the swarm flies."""
        home_amsl = self.origin_alt_m + self.state.home[k, 2]
        lowest = home_amsl + float(self.params.column("MIS_TAKEOFF_ALT")[k])
        minimum = f"Using minimum takeoff altitude: {lowest - home_amsl:.2f} m"
        if not math.isfinite(param7_amsl_m):
            altitude = lowest
            self._notice(k, mavlink.MAV_SEVERITY_INFO, minimum)
        elif param7_amsl_m < lowest:
            altitude = lowest
            if param7_amsl_m < lowest - TAKEOFF_RAISE_QUIET_M:
                self._notice(k, mavlink.MAV_SEVERITY_CRITICAL, minimum)
        else:
            altitude = param7_amsl_m
        now = self.origin_alt_m + float(estimate[k, 2])
        if altitude < now:
            altitude = now
            self._notice(k, mavlink.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
        lo, hi = self.swarm.altitude_range_m
        return float(np.clip(altitude - self.origin_alt_m, lo, hi))

    def _go_to(self, d: np.ndarray) -> np.ndarray:
        """Velocities (M, 2) that bring drones to offsets ``d`` (M, 2) and stop there: within
        NEAR_M, d / dt (the swarm flies it as that displacement and stops); farther, no faster
        than a BRAKE_MPS2 braking profile to NEAR_M allows, so a far target is not overshot
        at full speed."""
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        brake = np.sqrt(2.0 * BRAKE_MPS2 * np.maximum(dist - NEAR_M, 0.0))
        speed = np.where(dist <= NEAR_M, dist / self.dt_s, np.minimum(dist / self.dt_s, brake))
        return np.where(dist > 0, d / np.maximum(dist, 1e-12) * speed, 0.0)

    def after_period(self, now_s: float, estimate: np.ndarray) -> None:
        """Phase changes of the period just flown: takeoff done -> Hold, landed -> auto-disarm,
        lost drones disarmed."""
        s, modes = self.state, self.swarm.modes
        done = (s.main_mode == MainMode.AUTO) & (s.sub_mode == AutoMode.TAKEOFF)
        done &= modes == Mode.COVER
        s.sub_mode[done] = AutoMode.LOITER
        s.hold_xy[done] = self.swarm.positions_3d_m[done, 0:2]
        s.flew |= s.armed & (modes != Mode.LANDED)
        down = s.armed & s.flew & (modes == Mode.LANDED)
        s.landed_at_s[down & np.isnan(s.landed_at_s)] = now_s
        late = down & (now_s - s.landed_at_s >= self.params.column("COM_DISARM_LAND"))
        idle = s.armed & ~s.flew & (modes == Mode.LANDED)
        prflt = self.params.column("COM_DISARM_PRFLT")
        idle &= (prflt > 0) & (now_s - s.armed_at_s >= prflt)
        lost = s.armed & (modes >= Mode.EXCLUDED)
        for k in np.flatnonzero(late | idle | lost).tolist():
            why = "landed" if late[k] else "preflight timeout" if idle[k] else "vehicle lost"
            self._disarm(k, f"Disarmed by auto disarm ({why})", mavlink.MAV_SEVERITY_INFO
                         if not lost[k] else mavlink.MAV_SEVERITY_EMERGENCY)  # fmt: skip

    # --- transitions -----------------------------------------------------------------------------
    def _arm(self, k: int, p1: float, p2: float, now_s: float) -> int:
        s, mode = self.state, self.swarm.modes[k]
        if p1 == 1.0:
            if mode >= Mode.EXCLUDED:
                self._notice(k, mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: vehicle lost")
                return R.MAV_RESULT_DENIED
            if not s.armed[k]:
                s.armed[k], s.flew[k], s.armed_at_s[k] = True, False, now_s
                s.landed_at_s[k] = np.nan
                self._notice(k, mavlink.MAV_SEVERITY_INFO, "Armed by external command")
            return R.MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            if s.armed[k] and mode != Mode.LANDED:
                # a forced disarm in the air would drop the drone; this simulator refuses it
                self._notice(k, mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return R.MAV_RESULT_DENIED
            if s.armed[k]:
                self._disarm(k, "Disarmed by external command", mavlink.MAV_SEVERITY_INFO)
            return R.MAV_RESULT_ACCEPTED
        self.rejected.bad_values += 1
        return R.MAV_RESULT_DENIED

    def _disarm(self, k: int, text: str, severity: int) -> None:
        s = self.state
        s.armed[k], s.failsafe[k] = False, False
        s.landed_at_s[k] = np.nan
        if self.swarm.modes[k] == Mode.TAKEOFF:
            self.swarm.set_phases(np.array([k]), Mode.LANDED)
        self._notice(k, severity, text)

    def _set_mode(self, k: int, main: int, sub: int, now_s: float, estimate: np.ndarray,
                  takeoff_amsl_m: float = math.nan) -> int:  # fmt: skip
        """Switch vehicle k's mode; ``takeoff_amsl_m``: NAV_TAKEOFF's param7 (NaN: none)."""
        s, mode = self.state, Mode(self.swarm.modes[k])
        if mode >= Mode.EXCLUDED:
            return R.MAV_RESULT_DENIED
        in_air = mode in (Mode.TAKEOFF, Mode.COVER, Mode.LANDING)
        here = np.array([k])
        if main == MainMode.OFFBOARD:
            if not self.offboard_available(k, now_s):
                self._notice(k, mavlink.MAV_SEVERITY_CRITICAL,
                             "Switching to Offboard is currently not available")  # fmt: skip
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            if mode == Mode.LANDING:
                self.swarm.set_phases(here, Mode.TAKEOFF)
        elif main == MainMode.AUTO and sub == AutoMode.LOITER:
            s.hold_xy[k] = self.swarm.positions_3d_m[k, 0:2]
            if in_air:  # hold the altitude where Hold starts
                self.swarm.set_vertical_velocity(here, 0.0)
            if mode == Mode.LANDING:
                self.swarm.set_phases(here, Mode.TAKEOFF)
        elif main == MainMode.AUTO and sub == AutoMode.TAKEOFF:
            if not s.armed[k]:
                self._notice(k, mavlink.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
                return R.MAV_RESULT_DENIED
            altitude = self._takeoff_altitude(k, takeoff_amsl_m, estimate)
            self.swarm.set_altitude_setpoints(here, altitude)
            if mode == Mode.LANDED:
                self.swarm.set_phases(here, Mode.TAKEOFF)
            elif mode != Mode.TAKEOFF:  # already up: it climbs there in Hold (PX4: takeoff,
                sub = AutoMode.LOITER  # done at once, then Hold)
                s.hold_xy[k] = self.swarm.positions_3d_m[k, 0:2]
                if mode == Mode.LANDING:
                    self.swarm.set_phases(here, Mode.TAKEOFF)
        elif main == MainMode.AUTO and sub == AutoMode.LAND:
            if mode in (Mode.TAKEOFF, Mode.COVER):
                self.swarm.set_phases(here, Mode.LANDING)
        elif main == MainMode.AUTO and sub == AutoMode.RTL:
            if not (s.armed[k] and in_air):
                return R.MAV_RESULT_DENIED
            lo, hi = self.swarm.altitude_range_m
            rtl_z = s.home[k, 2] + float(self.params.column("RTL_RETURN_ALT")[k])
            self.swarm.set_altitude_setpoints(here, np.clip(max(estimate[k, 2], rtl_z), lo, hi))
            if mode == Mode.LANDING:
                self.swarm.set_phases(here, Mode.TAKEOFF)
        else:  # manual modes need RC, a mission needs a mission: neither exists here
            if main not in tuple(MainMode) and main != 0:
                self.rejected.bad_values += 1
            return R.MAV_RESULT_DENIED
        s.main_mode[k], s.sub_mode[k] = main, sub if main == MainMode.AUTO else 0
        s.failsafe[k] = False
        return R.MAV_RESULT_ACCEPTED

    def _offboard_lost(self, k: int, now_s: float, estimate: np.ndarray) -> None:
        action = int(self.params.column("COM_OBL_RC_ACT")[k])
        sub = {OffboardLossAction.RETURN: AutoMode.RTL,
               OffboardLossAction.LAND: AutoMode.LAND}.get(action, AutoMode.LOITER)  # fmt: skip
        if sub == AutoMode.RTL and not self.state.armed[k]:
            sub = AutoMode.LOITER
        self._set_mode(k, MainMode.AUTO, sub, now_s, estimate)
        self.state.failsafe[k] = True
        name = {AutoMode.RTL: "Return", AutoMode.LAND: "Land"}.get(sub, "Hold")
        self._notice(k, mavlink.MAV_SEVERITY_CRITICAL,
                     f"Failsafe activated: offboard signal lost, {name}")  # fmt: skip

    def _notice(self, k: int, severity: int, text: str) -> None:
        self.notices.append(Notice(k, severity, text))
