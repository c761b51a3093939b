"""MujocoSwarm: N X500 quadrotors in MuJoCo, driven like ``KinematicSwarm`` by velocity commands.

One control period (``dt_s``, 0.2 s) starts by turning the commands into each covering drone's
position reference (``LowLevel.command``: the motion the kinematic robot would make, flown as a
position set point with velocity feedforward; see ``lowlevel``) and is ``ticks_per_control``
low-level ticks; each tick
  1. reads every drone's state (qpos, qvel) and runs phase setpoints (the reference advances),
     tracker (velocity/altitude -> rotor commands) and rotor model (``lowlevel``, one fused
     kernel call for all drones),
  2. writes each drone's rotor wrench (thrust, torques, rotor drag) into ``xfrc_applied``,
  3. ``mj_step(nstep = substeps)``: the wrench is held for the tick,
  4. looks at contacts (only when MuJoCo has any) and takes a GPS fix when one is due.
So Python runs once per tick (250 Hz), not per physics step (500 Hz): the rotor model integrates
the motor lag exactly over the tick and applies its exact mean thrust (see ``rotors``); the only
approximation is holding the world-frame wrench for 4 ms, over which the attitude turns by
~0.004 rad at 1 rad/s.

Phases per drone (``modes``): TAKEOFF (start: on the ground, climb to the drone's altitude
setpoint over the start point, position held), COVER (flies the commands at its altitude
setpoint), LANDING (descend over the current point), LANDED (motors off), EXCLUDED (after an
event, motors off). Takeoff happens on its own during the first ``step`` calls (commands to a
drone still climbing are ignored); ``takeoff()`` runs it to completion first, ``land()`` brings
everyone down.

Altitudes: every drone has its own altitude setpoint, the cruise altitude unless
``set_altitude_setpoints`` moves it; ``set_vertical_velocity`` makes it move at a vertical
speed instead, and a vertical speed of 0 holds the altitude reached (``lowlevel``). Both take
altitudes within ``config.altitude_range_m`` (above min_altitude_m, at most max_altitude_m). A
takeoff ends when the drone holds its setpoint or, with a vertical speed commanded, once it has
climbed above the range's floor (PX4 flies an offboard velocity from lift-off); the coverage
runs never set them, so they fly the cruise altitude as before.

Events (``events``): "flip" (tilt > 90 deg), "crash" (ground contact faster than crash_speed_mps,
ground contact or altitude below min_altitude_m while covering), "left_world". The drone is
excluded: no more commands, motors off, its reported positions frozen where the event happened;
the others carry on. Once it lies still on the ground it is PARKED: its hull stops colliding and
a wrench holds its weight, so a wreck costs no contact work (nor keeps the ground in MuJoCo's
broadphase) for the rest of the run. ``collisions`` counts drone-drone collisions: contact onsets
of a pair, a pair that touches again within COLLISION_DEBOUNCE_S counting once (bouncing hulls
make and break contact every few milliseconds).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from lpac_physics.control.commands import checked_commands
from lpac_physics.enums import CodeEnum
from lpac_physics.physics._mujoco import mujoco
from lpac_physics.physics.camera import (
    camera_footprints,
    camera_rotations,
    rotations_from_quaternions,
)
from lpac_physics.physics.gps import GpsReceivers
from lpac_physics.physics.lowlevel import AIRBORNE_M, LowLevel
from lpac_physics.physics.params import PhysicsConfig, check_rates
from lpac_physics.physics.scene import build_swarm_spec, compile_swarm
from lpac_physics.sensing.sensed import SensedMaps

GROUND_CHECK_M = 2.0  # m; ground collisions are computed while some com is below this
PARK_SPEED = 0.05  # m/s and rad/s (norm of qvel); an excluded drone this still is parked
COLLISION_DEBOUNCE_S = 1.0  # s; a pair touching again within this is the same collision


class Mode(CodeEnum):
    TAKEOFF = 0
    COVER = 1
    LANDING = 2
    LANDED = 3
    EXCLUDED = 4
    PARKED = 5  # excluded and at rest: out of the collision model, held in place


@dataclass(frozen=True)
class SwarmEvent:
    """A drone lost to the run: ``kind`` is "flip", "crash" or "left_world"."""

    step: int  # completed step() calls when it was detected
    robot: int
    kind: str
    time_s: float  # simulated time, takeoff included
    position_m: tuple[float, float, float]  # where it happened (world frame)

    def to_json(self) -> dict:
        return {"step": self.step, "robot": self.robot, "kind": self.kind,
                "time_s": self.time_s, "position_m": list(self.position_m)}  # fmt: skip


class MujocoSwarm:
    """Quadrotor swarm with the ``KinematicSwarm`` interface (plus takeoff, landing, events).

    Args:
      positions_m: (N, 2) start positions on the ground, inside [0, W] x [0, H].
      world_size_m: (W, H).
      dt_s: control period (s); the period of ``step``.
      max_speed_mps: horizontal speed commands are clamped to this.
      config: physics, controller, sensor parameters.
      rng: GPS noise stream; default ``np.random.default_rng(config.seed)``.
    """

    name = "mujoco"

    def __init__(
        self,
        positions_m: np.ndarray,
        world_size_m: tuple[float, float],
        dt_s: float,
        max_speed_mps: float,
        config: PhysicsConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config = config or PhysicsConfig()
        self.world_size_m = (float(world_size_m[0]), float(world_size_m[1]))
        self.dt_s = float(dt_s)
        self.max_speed_mps = float(max_speed_mps)
        self.rates = check_rates(config, self.dt_s)
        start = self._check_starts(np.array(positions_m, dtype=np.float64))
        n = len(start)
        v = config.vehicle
        spec = build_swarm_spec(
            start, self.world_size_m, config.physics_dt_s, v.rest_height_m, config.visuals
        )
        self.model, self.layout = compile_swarm(spec, n)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self._qpos = self.data.qpos.reshape(n, 7)
        self._qvel = self.data.qvel.reshape(n, 6)
        self._xfrc = self.data.xfrc_applied[1:]
        self.lowlevel = LowLevel(config, n, use_kernel=config.use_kernel)
        self.gps = GpsReceivers(
            config.gps, n, rng if rng is not None else np.random.default_rng(config.seed)
        )
        self._measured = self.gps.fix(start)
        self.modes = np.full(n, Mode.TAKEOFF, dtype=np.int8)
        self._hold_xy = start.copy()
        self._yaw_sp = np.zeros(n)
        self._frozen_true = np.zeros((n, 2))
        self._frozen_measured = np.zeros((n, 2))
        self._motors_off = np.zeros(n, dtype=bool)  # failed motors (a fault): no thrust
        self._on_ground = np.ones(n, dtype=bool)
        self._any_on_ground = True
        self._ground_on = True
        self._vel_before = np.zeros((n, 3))
        self._touching = np.zeros(n, dtype=bool)
        self._pair_seen: dict[tuple[int, int], int] = {}
        self._debounce_ticks = round(COLLISION_DEBOUNCE_S / config.lowlevel_period_s)
        self.events: list[SwarmEvent] = []
        self.collisions = 0
        self.time_s = 0.0
        self.steps = 0
        self.ticks = 0
        self.wall_time_s = 0.0

    def __repr__(self) -> str:
        return (
            f"MujocoSwarm(num_robots={self.num_robots}, world_size_m={self.world_size_m}, "
            f"dt_s={self.dt_s}, max_speed_mps={self.max_speed_mps})"
        )

    def _check_starts(self, p: np.ndarray) -> np.ndarray:
        if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
            raise ValueError(f"start positions must have shape (N, 2), N >= 1, got {p.shape}")
        sx, sy = self.world_size_m
        inside = np.isfinite(p).all(axis=1) & (p >= 0).all(axis=1)
        inside &= (p[:, 0] <= sx) & (p[:, 1] <= sy)
        if not inside.all():
            k = int(np.argmin(inside))
            raise ValueError(f"start of robot {k} {p[k].tolist()} is outside the world [0, {sx}] "
                             f"x [0, {sy}]")  # fmt: skip
        # Hulls are axis-aligned boxes at the start (yaw 0): they overlap iff both |dx| and |dy|
        # are below the hull width, i.e. the Chebyshev distance is.
        gap = 2.0 * self.config.vehicle.hull_half_m[0]
        pairs = cKDTree(p).query_pairs(gap, p=np.inf, output_type="ndarray")
        if len(pairs):
            d = np.abs(p[pairs[:, 0]] - p[pairs[:, 1]]).max(axis=1)
            k = int(np.argmin(d))
            if d[k] < gap:
                i, j = sorted(pairs[k].tolist())
                raise ValueError(
                    f"robots {i} and {j} start {d[k]:.3f} m apart (largest axis); standing "
                    f"drones need >= {gap:.3f} m: spread the start positions"
                )
        return p

    # --- the KinematicSwarm interface -----------------------------------------------------------
    @property
    def num_robots(self) -> int:
        return len(self.modes)

    @property
    def true_positions_m(self) -> np.ndarray:
        """(N, 2) horizontal com positions; excluded drones stay where their event happened."""
        p = self._qpos[:, 0:2].copy()
        out = self.modes >= Mode.EXCLUDED
        p[out] = self._frozen_true[out]
        return p

    @property
    def measured_positions_m(self) -> np.ndarray:
        """(N, 2) latest GPS fixes; excluded drones keep their last fix."""
        p = self._measured.copy()
        out = self.modes >= Mode.EXCLUDED
        p[out] = self._frozen_measured[out]
        return p

    @property
    def mapped_positions_m(self) -> np.ndarray:
        """(N, 2) where each drone's images are mapped (``camera.mapped_at``, ``footprints``):
        its latest fix, or its true position; an excluded drone's are frozen with them."""
        gps = self.config.camera.mapped_at == "gps"
        return self.measured_positions_m if gps else self.true_positions_m

    def step(self, velocities_mps: np.ndarray) -> None:
        """One control period: horizontal velocity commands (N, 2) m/s for the covering drones.

        Rejects non-finite or wrongly shaped commands (nothing moves then); speeds above the
        limit are scaled down to it.
        """
        self._advance(checked_commands(velocities_mps, self.num_robots, self.max_speed_mps))
        self.steps += 1

    # --- extras ---------------------------------------------------------------------------------
    @property
    def positions_3d_m(self) -> np.ndarray:
        """(N, 3) true com positions (not frozen)."""
        return self._qpos[:, 0:3].copy()

    @property
    def quaternions_wxyz(self) -> np.ndarray:
        """(N, 4) true attitudes, w x y z."""
        return self._qpos[:, 3:7].copy()

    @property
    def true_velocities_mps(self) -> np.ndarray:
        """(N, 3) com velocities, world frame."""
        return self._qvel[:, 0:3].copy()

    @property
    def body_rates_radps(self) -> np.ndarray:
        """(N, 3) angular velocities in each drone's body frame (rad/s)."""
        return self._qvel[:, 3:6].copy()

    @property
    def active(self) -> np.ndarray:
        """(N,) drones that are flying (taking off, covering or landing)."""
        return self.modes <= Mode.LANDING

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second spent in this object's stepping."""
        return self.time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def camera_pose(self, robot: int) -> tuple[np.ndarray, np.ndarray]:
        """Camera centre (3,) m and camera-to-world rotation (3, 3) of drone ``robot``, on its
        mount: what ``footprints`` projects, and what ``render.GroundRenderer.render`` takes."""
        pose = self._qpos[robot]
        rot = rotations_from_quaternions(pose[None, 3:7])
        return pose[0:3].copy(), camera_rotations(rot, self.config.camera)[0]

    def footprints(self, resolution_m: float) -> tuple[np.ndarray, ...]:
        """Camera footprints of the flying drones, the camera on its mount (``config.camera.mount``:
        a nadir gimbal or the airframe): (robots, cols, lo, hi) for ``SensedMaps.add_footprints``
        (see ``camera.camera_footprints``).

        Each footprint's shape comes from the drone's true altitude and attitude. With
        ``camera.mapped_at = "gps"`` it is placed where the drone's GPS puts it: a robot maps its
        image at its own position estimate, so its latest image is centred on the position its
        controller is given, as on a real vehicle (the importance read there is the field's, off
        by the GPS error); with "true", at the true position."""
        idx = np.flatnonzero(self.active)
        pose = self._qpos[idx]
        rot = camera_rotations(rotations_from_quaternions(pose[:, 3:7]), self.config.camera)
        xy = self.mapped_positions_m[idx]
        robots, cols, lo, hi = camera_footprints(np.column_stack([xy, pose[:, 2]]), rot,
                                                 self.config.camera, resolution_m)  # fmt: skip
        return idx[robots], cols, lo, hi

    def sense(self, sensed: SensedMaps, fov_m: float) -> None:
        """Add the flying drones' camera footprints to ``sensed`` (the ``control.backend.Backend``
        interface). ``fov_m`` is not used: the camera (``config.camera``, built to see that
        square when level at cruise altitude) projected from each drone's pose decides."""
        sensed.add_footprints(*self.footprints(sensed.field.resolution_m))

    def takeoff(self, max_time_s: float = 60.0) -> None:
        """Run control periods with zero commands until no drone is taking off."""
        self._run_until(Mode.TAKEOFF, max_time_s, "take off")

    def land(self, max_time_s: float = 120.0) -> None:
        """Land every flying drone where it is (ending vertical velocity commands); returns when
        none is still landing."""
        flying = (self.modes == Mode.TAKEOFF) | (self.modes == Mode.COVER)
        self._hold_xy[flying] = self._qpos[flying, 0:2]
        self.modes[flying] = Mode.LANDING
        self.lowlevel.stop_vertical_velocities(np.flatnonzero(flying))
        self._run_until(Mode.LANDING, max_time_s, "land")

    # --- faults ---------------------------------------------------------------------------------
    def remove(self, robots: np.ndarray) -> None:
        """Take ``robots`` out of the run (a fault: ``vanish``): frozen where they are, out of
        the collision model, sensing nothing, with no event."""
        idx = np.asarray(robots, dtype=np.int64)
        idx = idx[self.modes[idx] < Mode.EXCLUDED]
        self._frozen_true[idx] = self._qpos[idx, 0:2]
        self._frozen_measured[idx] = self._measured[idx]
        self._park(idx)

    def fail_motors(self, robots: np.ndarray) -> None:
        """Stop every motor of ``robots`` (a fault: ``motor``): no thrust from the next tick,
        so they fall; the crash that follows is an event like any other."""
        self._motors_off[np.asarray(robots, dtype=np.int64)] = True

    # --- per-drone control (the MAVLink bridge) --------------------------------------------------
    def set_phases(self, robots: np.ndarray, mode: Mode) -> None:
        """Put drones into TAKEOFF (from LANDED or LANDING: climb back to the altitude
        setpoint), LANDING (from TAKEOFF or COVER; ends a vertical velocity command) or LANDED
        (motors off; only drones already LANDED or on the ground), holding each drone's
        current point; ValueError for any other change."""
        robots = np.asarray(robots, dtype=np.int64).reshape(-1)
        allowed = {Mode.TAKEOFF: (Mode.LANDED, Mode.LANDING),
                   Mode.LANDING: (Mode.TAKEOFF, Mode.COVER),
                   Mode.LANDED: (Mode.LANDED, Mode.TAKEOFF)}.get(Mode(mode))  # fmt: skip
        if allowed is None:
            raise ValueError(f"set_phases: mode must be TAKEOFF, LANDING or LANDED, got {mode!r}")
        ok = np.isin(self.modes[robots], allowed)
        if mode == Mode.LANDED:
            ok &= self._on_ground[robots] | (self.modes[robots] == Mode.LANDED)
        if not ok.all():
            k = int(robots[np.argmin(ok)])
            raise ValueError(
                f"robot {k} cannot go from {Mode(self.modes[k]).name} to {Mode(mode).name}"
            )
        self._hold_xy[robots] = self._qpos[robots, 0:2]
        self.modes[robots] = mode
        if mode != Mode.TAKEOFF:
            self.lowlevel.stop_vertical_velocities(robots)

    @property
    def altitude_setpoints_m(self) -> np.ndarray:
        """(N,) altitude setpoints (m above the ground); with a vertical velocity commanded,
        where the moving reference is now."""
        return self.lowlevel.z_ref.copy()

    @property
    def altitude_range_m(self) -> tuple[float, float]:
        """(lowest, highest) altitude setpoint accepted, m (``PhysicsConfig.altitude_range_m``)."""
        return self.config.altitude_range_m

    def set_altitude_setpoints(self, robots: np.ndarray, altitude_m: np.ndarray | float) -> None:
        """Fly ``robots`` to and hold ``altitude_m`` (m above the ground, one value or one per
        robot); ends their vertical velocity commands. ValueError for unknown robots or an
        altitude that is not finite or outside ``altitude_range_m``."""
        ids = self._robot_ids(robots, "set_altitude_setpoints")
        z = self._per_robot(altitude_m, ids, "altitude_m", "set_altitude_setpoints")
        lo, hi = self.altitude_range_m
        bad = ~((z >= lo) & (z <= hi))
        if bad.any():
            k = int(np.argmax(bad))
            c = self.config
            raise ValueError(
                f"set_altitude_setpoints: altitude {z[k]!r} m for robot {int(ids[k])} is outside "
                f"[{lo:g}, {hi:g}] m: give one at least min_altitude_m + altitude_floor_margin_m "
                f"({c.min_altitude_m:g} + {c.altitude_floor_margin_m:g} m; lower, a covering "
                f"drone counts as crashed) and at most max_altitude_m ({hi:g} m)"
            )
        self.lowlevel.set_altitudes(ids, z)

    def set_vertical_velocity(self, robots: np.ndarray, velocity_mps: np.ndarray | float) -> None:
        """Move the altitude setpoints of ``robots`` at ``velocity_mps`` (m/s, up positive, one
        value or one per robot), clipped to the tracker's climb and descent limits and stopped
        at ``altitude_range_m``'s ends; 0 holds the altitude reached. A robot not already
        flying a vertical velocity starts from its current altitude. ValueError for unknown
        robots or a non-finite velocity."""
        ids = self._robot_ids(robots, "set_vertical_velocity")
        v = self._per_robot(velocity_mps, ids, "velocity_mps", "set_vertical_velocity")
        if not np.isfinite(v).all():
            k = int(np.argmin(np.isfinite(v)))
            raise ValueError(
                f"set_vertical_velocity: velocity {v[k]!r} m/s for robot {int(ids[k])} is not a "
                "finite number; pass 0 to hold the altitude"
            )
        self.lowlevel.set_vertical_velocities(ids, v, self._qpos[ids, 2])

    def _robot_ids(self, robots: np.ndarray, caller: str) -> np.ndarray:
        ids = np.asarray(robots).reshape(-1)
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"{caller}: robots must be integer indices, got {ids.dtype}")
        ids = ids.astype(np.int64)
        if ((ids < 0) | (ids >= self.num_robots)).any():
            raise ValueError(
                f"{caller}: robots {ids.tolist()} must be indices in [0, {self.num_robots})"
            )
        return ids

    @staticmethod
    def _per_robot(values: np.ndarray | float, ids: np.ndarray, name: str,
                   caller: str) -> np.ndarray:  # fmt: skip
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 0:
            return np.full(len(ids), float(v))
        if v.shape != ids.shape:
            raise ValueError(f"{caller}: {name} must be one value or one per robot "
                             f"({len(ids)}), got shape {v.shape}")  # fmt: skip
        return v

    def set_yaw_setpoints(self, yaw_rad: np.ndarray) -> None:
        """(N,) heading setpoints (rad, world frame, from x towards y) of every drone."""
        yaw = np.asarray(yaw_rad, dtype=np.float64)
        if yaw.shape != (self.num_robots,) or not np.isfinite(yaw).all():
            raise ValueError(f"yaw setpoints must be {self.num_robots} finite values")
        self._yaw_sp[:] = yaw

    def step_slices(self, velocities_mps: np.ndarray, slices: int) -> Iterator[None]:
        """``step`` run in ``slices`` equal runs of low-level ticks, yielding after each (the
        MAVLink bridge streams telemetry between them); the period ends with the last yield."""
        v = checked_commands(velocities_mps, self.num_robots, self.max_speed_mps)
        yield from self._advance_slices(v, slices)
        self.steps += 1

    def _run_until(self, mode: Mode, max_time_s: float, verb: str) -> None:
        zero = np.zeros((self.num_robots, 2))
        end = self.time_s + max_time_s
        while (self.modes == mode).any():
            if self.time_s >= end - 1e-9:
                late = np.flatnonzero(self.modes == mode).tolist()
                raise RuntimeError(
                    f"robots {late} did not {verb} within {max_time_s:g} s; raise max_time_s "
                    f"or check the vehicle's thrust-to-weight and the tracker gains"
                )
            self._advance(zero)

    # --- one control period ---------------------------------------------------------------------
    def _advance(self, v_cmd: np.ndarray) -> None:
        for _ in self._advance_slices(v_cmd, 1):
            pass

    def _advance_slices(self, v_cmd: np.ndarray, slices: int) -> Iterator[None]:
        ticks, rest = divmod(self.rates.ticks_per_control, slices)
        if slices < 1 or rest:
            raise ValueError(f"slices = {slices} must divide the {self.rates.ticks_per_control} "
                             "low-level ticks of a control period")  # fmt: skip
        start = time.perf_counter()
        cover = self.modes == Mode.COVER
        allowed = np.where(cover[:, None], self._geofence(v_cmd), 0.0)
        self.lowlevel.command(self.modes, self._qpos[:, 0:2], v_cmd, allowed, self.dt_s,
                              self.max_speed_mps)  # fmt: skip
        for k in range(slices):
            for _ in range(ticks):
                self._tick()
            if k == slices - 1:
                self.time_s += self.dt_s
                self._check_events()
                self._update_phases()
            self.wall_time_s += time.perf_counter() - start
            yield
            start = time.perf_counter()

    def _geofence(self, v: np.ndarray) -> np.ndarray:
        """Limit speed towards each world edge to sqrt(2 a (d - margin)), d the edge distance."""
        c = self.config
        p = self._qpos[:, 0:2]
        size = np.array(self.world_size_m)
        room_lo = np.sqrt(2 * c.geofence_decel_mps2 * np.maximum(p - c.geofence_margin_m, 0))
        room_hi = np.sqrt(2 * c.geofence_decel_mps2 * np.maximum(size - p - c.geofence_margin_m, 0))
        return np.clip(v, -room_lo, room_hi)

    def _tick(self) -> None:
        """One low-level tick: controller + rotors (one kernel call), then the physics steps.

        Ground collisions are handed to MuJoCo only while some drone is near the ground: the
        plane costs MuJoCo's broadphase more than all the drones together (it pairs with every
        drone every step), and a drone whose com is above GROUND_CHECK_M cannot reach the
        ground within one tick (its hull reaches 0.55 m below the com at any attitude; falling
        1.45 m in 4 ms takes 360 m/s), so no contact is missed.
        """
        m, d = self.model, self.data
        min_z = self.lowlevel.tick(
            self._qpos, self._qvel, self.modes, self._hold_xy, self._yaw_sp, self._xfrc,
            self._vel_before,
        )  # fmt: skip
        if self._motors_off.any():
            off = self._motors_off & (self.modes != Mode.PARKED)  # a wreck at rest is held
            self._xfrc[off] = 0.0
            self.lowlevel.rotors.speeds_radps[off] = 0.0
            min_z = min(min_z, float(self._qpos[off, 2].min(initial=np.inf)))
        near = min_z < GROUND_CHECK_M
        if near != self._ground_on:
            g = self.layout.ground_geom_id
            m.geom_contype[g] = m.geom_conaffinity[g] = int(near)
            self._ground_on = near
        mujoco.mj_step(m, d, nstep=self.rates.substeps_per_tick)
        self.ticks += 1
        if d.ncon or self._any_on_ground:
            self._contacts(self._vel_before)
        if self.ticks % self.rates.ticks_per_gps == 0:
            self._measured = self.gps.fix(self._qpos[:, 0:2])

    def _contacts(self, vel_before: np.ndarray) -> None:
        """Ground touches (crash checks), drone-drone collisions, who touches anything (parking)."""
        d, lay = self.data, self.layout
        geoms = d.contact.geom[: d.ncon] if d.ncon else np.zeros((0, 2), dtype=np.int64)
        owner = lay.geom_drone[geoms]
        ground = (geoms == lay.ground_geom_id).any(axis=1)
        on_ground = np.zeros(self.num_robots, dtype=bool)
        on_ground[owner[ground].max(axis=1)] = True
        touched = on_ground & ~self._on_ground
        self._on_ground = on_ground
        self._any_on_ground = bool(on_ground.any())
        if touched.any():
            fast = np.linalg.norm(vel_before, axis=1) > self.config.crash_speed_mps
            bad = touched & (fast | (self.modes == Mode.COVER))
            self._exclude(np.flatnonzero(bad), "crash")
        both = (owner >= 0).all(axis=1)
        self._touching = on_ground.copy()
        if both.any():
            self._touching[owner[both].ravel()] = True
            for a, b in owner[both].tolist():
                pair = (min(a, b), max(a, b))
                last = self._pair_seen.get(pair)
                if last is None or self.ticks - last > self._debounce_ticks:
                    self.collisions += 1
                self._pair_seen[pair] = self.ticks

    def _check_events(self) -> None:
        c = self.config
        p = self._qpos[:, 0:3]
        flying = self.modes <= Mode.LANDING
        self._exclude(np.flatnonzero(flying & (self._tilt_cos() < 0.0)), "flip")
        low = (self.modes == Mode.COVER) & (p[:, 2] < c.min_altitude_m)
        self._exclude(np.flatnonzero(low), "crash")
        sx, sy = self.world_size_m
        out = (p[:, 0] < 0) | (p[:, 0] > sx) | (p[:, 1] < 0) | (p[:, 1] > sy)
        self._exclude(np.flatnonzero(out & (self.modes < Mode.EXCLUDED)), "left_world")

    def _tilt_cos(self) -> np.ndarray:
        """cos(tilt) = z component of the body z axis, 1 - 2 (qx^2 + qy^2), (N,)."""
        q = self._qpos[:, 3:7]
        return 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) / (q * q).sum(axis=1)

    def _update_phases(self) -> None:
        c = self.config
        z = self._qpos[:, 2]
        vz = self._qvel[:, 2]
        up = np.abs(z - self.lowlevel.z_ref) < c.takeoff_tolerance_m
        up &= np.abs(vz) < c.takeoff_tolerance_m
        up |= (self.lowlevel.vz_ref != 0.0) & (z >= c.altitude_range_m[0])
        up &= self.modes == Mode.TAKEOFF
        self.modes[up] = Mode.COVER
        down = (self.modes == Mode.LANDING) & self._on_ground
        down &= np.linalg.norm(self._qvel[:, 0:3], axis=1) < c.touchdown_speed_mps
        down &= z < c.vehicle.rest_height_m + AIRBORNE_M
        self.modes[down] = Mode.LANDED
        still = np.linalg.norm(self._qvel, axis=1) < PARK_SPEED
        self._park(np.flatnonzero((self.modes == Mode.EXCLUDED) & self._touching & still))

    def _park(self, robots: np.ndarray) -> None:
        """Take wrecks at rest (on the ground or on another drone) out of the collision model;
        the tick then holds their weight where they lie."""
        if not len(robots):
            return
        hulls = self.layout.hull_geom_ids[robots]
        self.model.geom_contype[hulls] = 0
        self.model.geom_conaffinity[hulls] = 0
        self._qvel[robots] = 0.0
        self.modes[robots] = Mode.PARKED
        self._on_ground[robots] = False
        self._touching[robots] = False
        self._any_on_ground = bool(self._on_ground.any())

    def _exclude(self, robots: np.ndarray, kind: str) -> None:
        for k in robots.tolist():
            if self.modes[k] >= Mode.EXCLUDED:
                continue
            self.modes[k] = Mode.EXCLUDED
            self._frozen_true[k] = self._qpos[k, 0:2]
            self._frozen_measured[k] = self._measured[k]
            x, y, z = (float(a) for a in self._qpos[k, 0:3])
            self.events.append(SwarmEvent(self.steps, k, kind, self.time_s, (x, y, z)))
