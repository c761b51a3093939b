"""Configuration of the physics backend and the check that its rates divide each other."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from lpac_physics.physics.camera import CameraParams
from lpac_physics.physics.gps import GpsParams
from lpac_physics.physics.tracker import TrackerGains
from lpac_physics.physics.vehicle import VehicleParams

_RATIO_TOL = 1e-9


FOOTPRINT_SIDE_M = 64.0  # m; the paper's sensor sees a 64 m x 64 m square (sensor.fov_m)
CRUISE_ALTITUDE_M = 20.0  # m; covering altitude, where the default camera sees that square


@dataclass(frozen=True)
class PhysicsConfig:
    """Everything ``MujocoSwarm`` needs besides the starts, the world and the control period.

    Rates: physics_dt_s divides the low-level period 1 / lowlevel_rate_hz, which divides the GPS
    period and the control period (checked by :func:`check_rates`).
    """

    physics_dt_s: float = 0.002  # s; 500 Hz: 6 steps per spin-up time constant, contacts stiff
    # enough at MuJoCo's default solref (0.02 s >= 2 dt)
    lowlevel_rate_hz: float = 250.0  # Hz; PX4's rate loop runs at the gyro rate, 250-1000 Hz
    # (IMU_GYRO_RATEMAX, default 400 Hz); 250 Hz calls Python half as often as 500 Hz
    cruise_altitude_m: float = CRUISE_ALTITUDE_M
    landing_speed_mps: float = 0.7  # m/s below landing_slow_altitude_m; PX4 MPC_LAND_SPEED 0.7
    landing_slow_altitude_m: float = 5.0  # m; PX4 MPC_LAND_ALT2 5
    takeoff_tolerance_m: float = 0.2  # m from the altitude setpoint (and m/s vertical) ends
    # takeoff
    touchdown_speed_mps: float = 0.3  # m/s; slower than this on the skids = landed, motors off
    crash_speed_mps: float = 3.0  # m/s; hitting the ground faster is a crash in any phase
    min_altitude_m: float = 1.0  # m; a covering drone below this has crashed
    altitude_floor_margin_m: float = 0.5  # m; altitude setpoints stay this far above
    # min_altitude_m (a commanded descent stops there): room for transients and knocks; a
    # 1.5 m/s descent stopped there dips < 1 cm below it (tests/test_physics_altitude.py)
    max_altitude_m: float = 120.0  # m, ceiling of altitude setpoints: the 120 m above ground of
    # the EU open category (Regulation (EU) 2019/947, UAS.OPEN.010) and FAA Part 107.51 (400 ft)
    geofence_margin_m: float = 2.0  # m; commands towards an edge are limited inside this band
    geofence_decel_mps2: float = 2.0  # m/s^2; braking used by the edge speed limit sqrt(2 a d)
    visuals: bool = False  # keep the visual geoms (for rendering); off = ~2x faster steps
    use_kernel: bool = True  # fused Numba tick; False = the NumPy reference (same numbers)
    seed: int = 0  # seeds the GPS noise when no Generator is given
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    gains: TrackerGains = field(default_factory=TrackerGains)
    gps: GpsParams = field(default_factory=GpsParams)
    camera: CameraParams = field(
        default_factory=lambda: CameraParams.for_footprint(FOOTPRINT_SIDE_M, CRUISE_ALTITUDE_M)
    )

    def __post_init__(self) -> None:
        for name in ("physics_dt_s", "lowlevel_rate_hz", "cruise_altitude_m", "landing_speed_mps",
                     "takeoff_tolerance_m", "touchdown_speed_mps", "crash_speed_mps",
                     "geofence_decel_mps2", "altitude_floor_margin_m",
                     "max_altitude_m"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PhysicsConfig.{name} must be a positive number, got {value}")
        if self.cruise_altitude_m <= self.min_altitude_m:
            raise ValueError(
                f"cruise_altitude_m ({self.cruise_altitude_m}) must exceed min_altitude_m "
                f"({self.min_altitude_m}), else every covering drone counts as crashed"
            )
        lo, hi = self.altitude_range_m
        if not lo < hi:
            raise ValueError(
                f"max_altitude_m ({self.max_altitude_m}) must exceed min_altitude_m + "
                f"altitude_floor_margin_m ({lo}), else no altitude setpoint is allowed"
            )
        if self.cruise_altitude_m > hi:
            raise ValueError(
                f"cruise_altitude_m ({self.cruise_altitude_m}) is above max_altitude_m ({hi}): "
                "fly lower or raise the ceiling"
            )

    @property
    def altitude_range_m(self) -> tuple[float, float]:
        """(lowest, highest) altitude setpoint (m above the ground, the world's z = 0)."""
        return self.min_altitude_m + self.altitude_floor_margin_m, self.max_altitude_m

    @property
    def lowlevel_period_s(self) -> float:
        return 1.0 / self.lowlevel_rate_hz


def whole_ratio(numerator_s: float, denominator_s: float, what: str, fix: str) -> int:
    """numerator / denominator as an int >= 1, or a ValueError naming ``what`` and ``fix``."""
    ratio = numerator_s / denominator_s
    whole = round(ratio)
    if whole < 1 or abs(ratio - whole) > _RATIO_TOL * max(1.0, ratio):
        raise ValueError(
            f"{what}: {numerator_s:g} s is not a whole multiple of {denominator_s:g} s "
            f"(ratio {ratio:g}); {fix}"
        )
    return int(whole)


@dataclass(frozen=True)
class Rates:
    """Substeps per low-level tick, ticks per control period, ticks per GPS fix."""

    substeps_per_tick: int
    ticks_per_control: int
    ticks_per_gps: int


_DEFAULT_NAMES = {
    "physics_dt_s": "physics_dt_s",
    "lowlevel_rate_hz": "lowlevel_rate_hz",
    "gps.rate_hz": "gps.rate_hz",
    "control_dt_s": "control dt",
}


def _fitting_rate(step_s: float, period_s: float, near_hz: float) -> float | None:
    """The rate closest to ``near_hz`` whose period is a whole number of ``step_s`` and divides
    ``period_s`` (None if there is none)."""
    best = None
    for m in range(1, 100_001):
        tick = m * step_s
        if tick > period_s * (1.0 + _RATIO_TOL):
            break
        ratio = period_s / tick
        if abs(ratio - round(ratio)) <= _RATIO_TOL * max(1.0, ratio):
            rate = 1.0 / tick
            if best is None or abs(rate - near_hz) < abs(best - near_hz):
                best = rate
    return best


def check_rates(
    config: PhysicsConfig, control_dt_s: float, names: Mapping[str, str] | None = None
) -> Rates:
    """The integer rate ratios, or a ValueError that says how to fix them.

    ``names`` renames the parameters in the messages (keys: physics_dt_s, lowlevel_rate_hz,
    gps.rate_hz, control_dt_s), e.g. to the scenario keys that set them.
    """
    n = {**_DEFAULT_NAMES, **(names or {})}
    dt, low, gps_key, ctl = (n["physics_dt_s"], n["lowlevel_rate_hz"], n["gps.rate_hz"],
                             n["control_dt_s"])  # fmt: skip
    tick = config.lowlevel_period_s
    fit = _fitting_rate(config.physics_dt_s, control_dt_s, config.lowlevel_rate_hz)
    example = (
        f", e.g. {low} = {fit:g}" if fit is not None
        else f"; no rate fits both, so also pick a {dt} that divides {ctl} = {control_dt_s:g} s"
    )  # fmt: skip
    sub = whole_ratio(
        tick, config.physics_dt_s, f"low-level period (1 / {low})",
        f"pick {low} so that 1/rate is a whole multiple of {dt} = {config.physics_dt_s:g} s"
        f"{example}",
    )  # fmt: skip
    ticks = whole_ratio(
        control_dt_s, tick, "control period",
        f"pick {low} so that {ctl} = {control_dt_s:g} s is a whole multiple of its period"
        f"{example}",
    )  # fmt: skip
    # suggest a GPS period that also divides the control period: round numbers (10 Hz, 5 Hz)
    ks = [k for k in range(1, ticks + 1) if ticks % k == 0]
    k = min(ks, key=lambda k: abs(1.0 / (k * tick) - config.gps.rate_hz))
    gps = whole_ratio(
        config.gps.period_s, tick, f"GPS period (1 / {gps_key})",
        f"pick {gps_key} so that 1/rate is a whole multiple of the low-level period {tick:g} s, "
        f"e.g. {gps_key} = {1.0 / (k * tick):g}",
    )  # fmt: skip
    return Rates(sub, ticks, gps)
