"""Scenario configuration: TOML -> frozen dataclasses, with the paper's defaults defined once.

Every field carries its unit, bounds and a one-line description in its metadata; the loader rejects
unknown keys (suggesting the closest valid one), wrong types and out-of-range values with a message
that names the key, the bad value and what is allowed. ``Scenario()`` is the paper's main setting.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import tomllib
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lpac_physics.comm.channel import LOSS_MODELS, ChannelParams
from lpac_physics.physics.camera import MAPPED_AT, MOUNTS, CameraParams
from lpac_physics.physics.gps import GpsParams
from lpac_physics.physics.params import FOOTPRINT_SIDE_M, PhysicsConfig, check_rates, whole_ratio

BASELINE_NAMES = ("clairvoyant", "centralized-cvt", "decentralized-cvt")
# The shipped policy files: "lpac" (lpac_physics/assets/lpac-k3) and the policies of the paper's
# ablations (lpac_physics/assets/NAME); each folder holds the file's card.
POLICY_NAMES = ("lpac", "lpac-k1", "lpac-k2", "lpac-k3-study", "lpac-no-positions",
                "lpac-no-neighbour-maps")
CONTROLLER_NAMES = (*BASELINE_NAMES, *POLICY_NAMES)
# "lpac:PATH" names any other policy file.
POLICY_PREFIX = "lpac:"
BACKENDS = ("kinematic", "kinematic-gps", "mujoco")
FAULT_KINDS = ("stop", "vanish", "sensor", "motor")
_CHANNEL = ChannelParams()


class ConfigError(ValueError):
    """A scenario that cannot be used; the message says which key and how to fix it."""


def _spec(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    meta = {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    if isinstance(default, list | tuple):
        return field(default=tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class WorldConfig:
    """The importance field: generated as in the paper, or loaded from a file."""

    size_m: float = _spec(1024.0, "side of the square world", unit="m", lo=1.0, hi=1e6)
    resolution_m: float = _spec(
        1.0, "side of one grid cell", unit="m", lo=0.0, lo_open=True, hi=1e4
    )
    num_features: int = _spec(
        32, "random Gaussian features (when no field file is given)", lo=0, hi=100000
    )
    sigma_range_m: tuple[float, float] = _spec(
        (40.0, 60.0), "feature standard deviation ~ U[lo, hi]", unit="m", lo=0.0, lo_open=True
    )
    scale_range: tuple[float, float] = _spec((6.0, 10.0), "feature scale ~ U[lo, hi]", lo=0.0)
    truncation_sigmas: float = _spec(
        2.0, "a feature is zero where the cell midpoint is beyond this many sigmas", lo=0.0,
        lo_open=True, hi=100.0,
    )  # fmt: skip
    idf_file: str = _spec("", "grid file (.npy/.npz, [x, y] indexing); its shape sets the world")
    features_file: str = _spec("", "JSON list of {mean: [x, y], sigma, scale} in metres")
    points_file: str = _spec(
        "", "feature locations: CSV of x,y in metres or GeoJSON points (lon, lat)"
    )
    geo_origin_lat_lon: tuple[float, ...] = _spec(
        (), "GeoJSON: (lat, lon) of the world corner; empty = centre the points in the world",
        unit="deg",
    )  # fmt: skip


@dataclass(frozen=True)
class RobotsConfig:
    count: int = _spec(32, "number of robots", lo=1, hi=100000)
    positions_file: str = _spec(
        "", "initial positions, one 'x,y' or 'x y' per line in metres; empty = uniform random"
    )


@dataclass(frozen=True)
class SensorConfig:
    fov_m: float = _spec(FOOTPRINT_SIDE_M, "side of the square field of view", unit="m", lo=0.0,
                         lo_open=True)  # fmt: skip


@dataclass(frozen=True)
class CommConfig:
    """The communication graph and its channel (``comm.channel``: the defaults are the paper's
    perfect channel). The channel applies to the controllers that talk to their neighbours,
    D-CVT and LPAC."""

    range_m: float = _spec(128.0, "communication range (edge when distance <= range)", unit="m",
                           lo=0.0)  # fmt: skip
    packet_loss: float = _spec(
        _CHANNEL.packet_loss,
        "probability that one message on one directed link in one step is lost", lo=0.0, hi=1.0,
    )  # fmt: skip
    loss_model: str = _spec(
        _CHANNEL.loss_model, "losses independent (bernoulli) or in bursts (gilbert-elliott)",
        choices=LOSS_MODELS,
    )  # fmt: skip
    burst_length_steps: float = _spec(
        _CHANNEL.burst_length_steps, "gilbert-elliott: mean run of lost messages on a link",
        unit="steps", lo=1.0,
    )  # fmt: skip
    latency_steps: int = _spec(
        _CHANNEL.latency_steps, "control steps from sending a message to its arrival",
        unit="steps", lo=0, hi=100,
    )  # fmt: skip
    bandwidth_floats: int = _spec(
        _CHANNEL.bandwidth_floats,
        "floats a robot can send per step (0 = unlimited); a longer message takes several steps",
        lo=0,
    )  # fmt: skip
    timeout_steps: int = _spec(
        _CHANNEL.timeout_steps,
        "a received message older than this is no longer used (its sender drops out)",
        unit="steps", lo=0, hi=100,
    )  # fmt: skip

    def channel(self) -> ChannelParams:
        return ChannelParams(
            packet_loss=self.packet_loss, loss_model=self.loss_model,
            burst_length_steps=self.burst_length_steps, latency_steps=self.latency_steps,
            bandwidth_floats=self.bandwidth_floats, timeout_steps=self.timeout_steps,
        )  # fmt: skip


@dataclass(frozen=True)
class ControlConfig:
    dt_s: float = _spec(0.2, "control period", unit="s", lo=0.0, lo_open=True, hi=10.0)
    max_speed_mps: float = _spec(5.0, "robot speed limit", unit="m/s", lo=0.0, lo_open=True)
    local_window_m: float = _spec(
        256.0, "D-CVT: side of each robot's local map window", unit="m", lo=0.0, lo_open=True
    )
    freeze_oscillating: bool = _spec(
        True, "stop a robot for good once it revisits its position (the reference's check)"
    )
    reference_compat: bool = _spec(
        False,
        "CVTs as the reference implementation: an empty cell's goal is its exact polygon's "
        "vertex mean; its position history (kinematic backend only)",
    )  # fmt: skip


# The physics section's defaults are the physics layer's own (lpac_physics/physics), read here so
# that each number is written once.
_PHYSICS = PhysicsConfig()
_GPS = GpsParams()
_CAMERA = _PHYSICS.camera


@dataclass(frozen=True)
class PhysicsSection:
    """The MuJoCo backend (``run.backend = "mujoco"``); kinematic-gps reads its GPS keys and
    ``camera_mapped_at``, the kinematic backend none. Rates and altitudes are cross-checked when
    the backend is mujoco. See ``physics_config``."""

    dt_s: float = _spec(
        _PHYSICS.physics_dt_s, "mujoco: physics time step; divides the low-level period",
        unit="s", lo=0.0, lo_open=True, hi=0.1,
    )  # fmt: skip
    lowlevel_rate_hz: float = _spec(
        _PHYSICS.lowlevel_rate_hz,
        "mujoco: low-level controller rate; its period divides control.dt_s and the GPS period",
        unit="Hz", lo=0.0, lo_open=True, hi=100000.0,
    )  # fmt: skip
    cruise_altitude_m: float = _spec(
        _PHYSICS.cruise_altitude_m,
        "mujoco: coverage altitude; level there, the camera sees sensor.fov_m x sensor.fov_m",
        unit="m", lo=0.0, lo_open=True, hi=_PHYSICS.max_altitude_m,
    )  # fmt: skip
    min_altitude_m: float = _spec(
        _PHYSICS.min_altitude_m, "mujoco: a covering drone below this has crashed", unit="m",
        lo=0.0,
    )  # fmt: skip
    crash_speed_mps: float = _spec(
        _PHYSICS.crash_speed_mps, "mujoco: touching the ground faster than this is a crash",
        unit="m/s", lo=0.0, lo_open=True,
    )  # fmt: skip
    geofence_margin_m: float = _spec(
        _PHYSICS.geofence_margin_m,
        "mujoco: speed towards a world edge is limited inside this band", unit="m", lo=0.0,
    )  # fmt: skip
    camera_max_depth_m: float = _spec(
        _CAMERA.max_depth_m, "mujoco: the camera senses no ground farther along its axis",
        unit="m", lo=0.0, lo_open=True,
    )  # fmt: skip
    camera_mount: str = _spec(
        _CAMERA.mount,
        "mujoco: the camera on a nadir gimbal (footprint: the fov square at the drone's "
        "altitude) or fixed to the airframe (tilting moves and stretches it)",
        choices=MOUNTS,
    )  # fmt: skip
    camera_mapped_at: str = _spec(
        _CAMERA.mapped_at,
        "mujoco, kinematic-gps: each image is mapped at the robot's GPS fix, as a real vehicle "
        "georeferences it, or at its true position (an ideal map: the paper's noise study); "
        "LPAC's map windows are centred there",
        choices=MAPPED_AT,
    )  # fmt: skip
    gps_rate_hz: float = _spec(
        _GPS.rate_hz,
        "mujoco, kinematic-gps: GPS fixes per second; the period is a whole number of ticks "
        "(mujoco) and divides control.dt_s",
        unit="Hz", lo=0.0, lo_open=True, hi=1000.0,
    )  # fmt: skip
    gps_noise_sigma_m: float = _spec(
        _GPS.noise_sigma_m,
        "mujoco, kinematic-gps: white GPS noise per axis (the paper's noise study: 5-20 m)",
        unit="m", lo=0.0,
    )  # fmt: skip
    gps_bias_sigma_m: float = _spec(
        _GPS.bias_sigma_m,
        "mujoco, kinematic-gps: stationary std per axis of the slowly drifting GPS bias",
        unit="m", lo=0.0,
    )  # fmt: skip
    gps_bias_time_constant_s: float = _spec(
        _GPS.bias_time_constant_s, "mujoco, kinematic-gps: correlation time of the GPS bias",
        unit="s",
        lo=0.0, lo_open=True,
    )  # fmt: skip
    gps_dropout_probability: float = _spec(
        _GPS.dropout_probability,
        "mujoco, kinematic-gps: probability that a fix is lost (the last one is kept)",
        lo=0.0, hi=0.99,
    )  # fmt: skip


@dataclass(frozen=True)
class RunConfig:
    steps: int = _spec(900, "control steps per controller", lo=1, hi=10_000_000)
    controllers: tuple[str, ...] = _spec(
        BASELINE_NAMES, "controllers to run, in order ('lpac:PATH' = another policy file)",
        choices=CONTROLLER_NAMES,
    )
    policy_file: str = _spec(
        "", "the policy file the lpac controller flies ('' = the shipped one, "
        "lpac_physics/assets/lpac-k3); a path relative to the scenario file",
    )  # fmt: skip
    backend: str = _spec(
        "kinematic",
        "robots: points at the control rate; points whose positions come from [physics]'s GPS "
        "(kinematic-gps: fixes, noise, bias, dropouts; images mapped by camera_mapped_at); or "
        "quadrotors in MuJoCo ([physics])",
        choices=BACKENDS,
    )  # fmt: skip


@dataclass(frozen=True)
class FaultConfig:
    """One robot's failure (a ``[[faults]]`` entry; every key is required there)."""

    robot: int = _spec(0, "the robot that fails, 0 .. robots.count - 1", lo=0)
    step: int = _spec(0, "the control step from which it has failed, below run.steps",
                      unit="steps", lo=0)  # fmt: skip
    kind: str = _spec(
        "stop",
        "stop: holds still and stops communicating; vanish: removed, its cells go to the "
        "others; sensor: flies and talks but senses nothing; motor (mujoco): its motors stop "
        "and it falls",
        choices=FAULT_KINDS,
    )  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    """A complete experiment. ``Scenario()`` is the paper's main setting."""

    name: str = _spec("paper", "label written to the outputs")
    seed: int = _spec(0, "seed of every random choice in the run", lo=0, hi=2**63 - 1)
    world: WorldConfig = field(default_factory=WorldConfig)
    robots: RobotsConfig = field(default_factory=RobotsConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    physics: PhysicsSection = field(default_factory=PhysicsSection)
    run: RunConfig = field(default_factory=RunConfig)
    faults: tuple[FaultConfig, ...] = ()

    def __post_init__(self) -> None:
        _check_scenario(self)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with top-level or dotted-path changes, e.g. ``replace(**{"run.steps": 10})``."""
        data = to_dict(self)
        for key, value in changes.items():
            *parents, leaf = key.split(".")
            section = data
            for depth, part in enumerate(parents):
                child = section.get(part)
                if not isinstance(child, dict):
                    raise _unknown_key(".".join(parents[: depth + 1]), section)
                section = child
            if leaf not in section or isinstance(section[leaf], dict):
                raise _unknown_key(key, section)
            section[leaf] = value
        return _build(Scenario, data, "")


# --------------------------------------------------------------------------- memory
@dataclass(frozen=True)
class MemoryEstimate:
    """What a run holds, in bytes, by the keys that set it (``memory_estimate``)."""

    field: int  # world.size_m / world.resolution_m: values, prefix sums, rasterisation
    sensed: int  # robots.count x cells per side: every robot's sensed row runs
    graph: int  # robots.count and comm.range_m: the expected directed edges

    @property
    def total(self) -> int:
        return self.field + self.sensed + self.graph


_PARTS = {
    "field": "world.size_m / world.resolution_m",
    "sensed": "robots.count with world.size_m / world.resolution_m",
    "graph": "robots.count with comm.range_m",
}


def memory_estimate(cells_per_side: int | tuple[int, int], robots: int,
                    range_fraction: float) -> MemoryEstimate:  # fmt: skip
    """Bytes of a world of ``cells_per_side`` (W or (W, H)) with ``robots`` robots whose range
    is ``range_fraction`` of the world's side: the field 40 B a cell (8 for the values, 24 for
    the prefix sums, 8 while rasterising), the sensed sets 36 B a robot per column (4 runs of two
    int32 and a count, for the robot and the union), the graph 32 B per expected edge."""
    w, h = (cells_per_side, cells_per_side) if isinstance(cells_per_side, int) else cells_per_side
    share = min(1.0, math.pi * range_fraction**2)
    return MemoryEstimate(field=40 * w * h, sensed=36 * (robots + 1) * w,
                          graph=int(32 * robots * max(robots - 1, 0) * share))  # fmt: skip


def memory_limit_bytes() -> int:
    """What a run may hold: 80 % of this machine's memory (64 GiB where it cannot be read)."""
    try:
        return int(0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 64 << 30


def check_memory(estimate: MemoryEstimate, source: str = "") -> None:
    """A ConfigError naming the largest part's keys, the estimate and the limit if the run
    cannot fit (checked before anything is allocated)."""
    limit = memory_limit_bytes()
    if estimate.total <= limit:
        return
    part = max(_PARTS, key=lambda k: getattr(estimate, k))
    raise ConfigError(
        f"{source}this run needs about {estimate.total / 2**30:.1f} GiB ({_PARTS[part]}: "
        f"{getattr(estimate, part) / 2**30:.1f} GiB), more than the {limit / 2**30:.1f} GiB "
        "this machine allows (80 % of its memory); make the world coarser or smaller, or use "
        "fewer robots"
    )


MAX_CELLS_PER_SIDE = 65536

# a scenario's name labels its outputs and names its default output folder, runs/NAME
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def _check_scenario(s: Scenario) -> None:
    if not NAME_PATTERN.fullmatch(s.name):
        shown = s.name if len(s.name) <= 40 else s.name[:40] + "..."
        raise ConfigError(
            f"name = {shown!r}: use 1-64 letters, digits, '.', '_' or '-', the first a letter or "
            "digit (it names the output folder runs/NAME)"
        )
    w = s.world
    for key in ("sigma_range_m", "scale_range"):
        lo, hi = getattr(w, key)
        if lo > hi:
            raise ConfigError(f"world.{key} = [{lo:g}, {hi:g}]: lower bound exceeds upper bound")
    files = [k for k in ("idf_file", "features_file", "points_file") if getattr(w, k)]
    if len(files) > 1:
        raise ConfigError(
            f"world: {' and '.join(files)} are both set; give at most one source of the field"
        )
    defaults = WorldConfig()
    changed = [
        f.name for f in dataclasses.fields(w) if getattr(w, f.name) != getattr(defaults, f.name)
    ]
    _check_no_effect(changed, w)
    if w.geo_origin_lat_lon and len(w.geo_origin_lat_lon) != 2:
        raise ConfigError(
            f"world.geo_origin_lat_lon = {list(w.geo_origin_lat_lon)}: give [lat, lon] or []"
        )
    if w.geo_origin_lat_lon:
        lat, lon = w.geo_origin_lat_lon
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ConfigError(
                f"world.geo_origin_lat_lon = [{lat:g}, {lon:g}]: need lat in [-90, 90], "
                "lon in [-180, 180]"
            )
    if w.size_m / w.resolution_m > MAX_CELLS_PER_SIDE:
        raise ConfigError(
            f"world.size_m / world.resolution_m = {w.size_m / w.resolution_m:g} cells per side; "
            f"at most {MAX_CELLS_PER_SIDE} (coarsen the resolution)"
        )
    if not w.idf_file and abs(round(w.size_m / w.resolution_m) - w.size_m / w.resolution_m) > 1e-9:
        raise ConfigError(
            f"world.size_m = {w.size_m:g} is not a whole number of cells of "
            f"world.resolution_m = {w.resolution_m:g}"
        )
    for key, value in (("sensor.fov_m", s.sensor.fov_m),
                       ("control.local_window_m", s.control.local_window_m)):  # fmt: skip
        if value > 4 * w.size_m:
            raise ConfigError(f"{key} = {value:g} is more than 4 x world.size_m = {w.size_m:g}; "
                              "a robot sees or maps no more than the world")  # fmt: skip
    if not w.idf_file:  # a grid's size is known once its header is read (world.loaders)
        check_memory(memory_estimate(round(w.size_m / w.resolution_m), s.robots.count,
                                     s.comm.range_m / w.size_m))  # fmt: skip
    if s.sensor.fov_m < s.world.resolution_m:
        raise ConfigError(
            f"sensor.fov_m = {s.sensor.fov_m:g} is smaller than one cell "
            f"(world.resolution_m = {s.world.resolution_m:g})"
        )
    if not s.run.controllers:
        raise ConfigError("run.controllers is empty; name at least one of " + ", ".join(
            CONTROLLER_NAMES))  # fmt: skip
    if len(set(s.run.controllers)) != len(s.run.controllers):
        raise ConfigError(f"run.controllers = {list(s.run.controllers)} lists one twice")
    if s.run.policy_file and "lpac" not in s.run.controllers:
        raise ConfigError(
            f"run.policy_file = {s.run.policy_file!r} is what the lpac controller flies, but "
            f"run.controllers = {list(s.run.controllers)} has no lpac; add it or drop the key"
        )
    if s.control.reference_compat and s.run.backend != "kinematic":
        raise ConfigError(
            f'control.reference_compat needs run.backend = "kinematic" (got "{s.run.backend}"): '
            "the reference's rules assume exact positions; drop it or use the kinematic backend"
        )
    _check_faults(s)
    try:
        s.comm.channel()
    except ValueError as err:
        raise channel_error(err) from None
    c = s.comm
    if c.loss_model == "bernoulli" and c.burst_length_steps != _CHANNEL.burst_length_steps:
        raise ConfigError('comm.burst_length_steps has no effect with comm.loss_model = '
                          '"bernoulli"; remove it or use "gilbert-elliott"')  # fmt: skip
    if s.run.backend == "mujoco":
        physics_config(s)
    if s.run.backend == "kinematic-gps":
        gps_fixes_per_step(s)


def _check_faults(s: Scenario) -> None:
    seen = set()
    for i, f in enumerate(s.faults):
        where = f"faults[{i}]"
        if f.robot >= s.robots.count:
            raise ConfigError(f"{where}.robot = {f.robot}: there are {s.robots.count} robots, "
                              f"0 .. {s.robots.count - 1}")  # fmt: skip
        if f.step >= s.run.steps:
            raise ConfigError(f"{where}.step = {f.step} is not within the run's {s.run.steps} "
                              f"steps (run.steps); give 0 .. {s.run.steps - 1}")  # fmt: skip
        if f.kind == "motor" and s.run.backend != "mujoco":
            raise ConfigError(f'{where}.kind = "motor" needs run.backend = "mujoco" (a motor '
                              'fails on a simulated quadrotor); use "stop" or "vanish" for '
                              "points")  # fmt: skip
        if (f.robot, f.kind) in seen:
            raise ConfigError(f'{where}: robot {f.robot} already has a "{f.kind}" fault')
        seen.add((f.robot, f.kind))


# check_rates' parameter names -> the scenario keys that set them
_RATE_KEYS = {
    "physics_dt_s": "physics.dt_s",
    "lowlevel_rate_hz": "physics.lowlevel_rate_hz",
    "gps.rate_hz": "physics.gps_rate_hz",
    "control_dt_s": "control.dt_s",
}


def physics_config(s: Scenario) -> PhysicsConfig:
    """The ``PhysicsConfig`` of the scenario's MuJoCo backend, its rates and altitudes checked
    (a ConfigError names the key and the fix). The camera is the one that sees the sensor's
    ``fov_m`` square when level at the cruise altitude; every other parameter keeps the physics
    layer's default."""
    p = s.physics
    if p.cruise_altitude_m <= p.min_altitude_m:
        raise ConfigError(
            f"physics.cruise_altitude_m = {p.cruise_altitude_m:g} must exceed "
            f"physics.min_altitude_m = {p.min_altitude_m:g} (below it a covering drone has "
            "crashed); raise the altitude or lower the minimum"
        )
    if p.cruise_altitude_m >= p.camera_max_depth_m:
        raise ConfigError(
            f"physics.cruise_altitude_m = {p.cruise_altitude_m:g} is not below "
            f"physics.camera_max_depth_m = {p.camera_max_depth_m:g}: the camera would see no "
            "ground; raise the depth limit or fly lower"
        )
    config = dataclasses.replace(
        _PHYSICS,
        physics_dt_s=p.dt_s,
        lowlevel_rate_hz=p.lowlevel_rate_hz,
        cruise_altitude_m=p.cruise_altitude_m,
        min_altitude_m=p.min_altitude_m,
        crash_speed_mps=p.crash_speed_mps,
        geofence_margin_m=p.geofence_margin_m,
        seed=s.seed,
        gps=gps_params(s),
        camera=CameraParams.for_footprint(
            s.sensor.fov_m, p.cruise_altitude_m, max_depth_m=p.camera_max_depth_m,
            mount=p.camera_mount, mapped_at=p.camera_mapped_at,
        ),
    )
    try:
        check_rates(config, s.control.dt_s, names=_RATE_KEYS)
    except ValueError as err:
        raise ConfigError(f'run.backend = "mujoco": {err}') from None
    return config


def gps_params(s: Scenario) -> GpsParams:
    """The GPS model of ``[physics]`` (the MuJoCo drones' and the kinematic-gps points')."""
    p = s.physics
    return GpsParams(
        rate_hz=p.gps_rate_hz,
        noise_sigma_m=p.gps_noise_sigma_m,
        bias_sigma_m=p.gps_bias_sigma_m,
        bias_time_constant_s=p.gps_bias_time_constant_s,
        dropout_probability=p.gps_dropout_probability,
    )


def gps_fixes_per_step(s: Scenario) -> int:
    """GPS fixes per control step of the kinematic-gps points, or a ConfigError with the fix."""
    try:
        return whole_ratio(
            s.control.dt_s, 1.0 / s.physics.gps_rate_hz, "control period",
            "pick physics.gps_rate_hz so that control.dt_s is a whole number of GPS periods "
            f"(e.g. {1.0 / s.control.dt_s:g} Hz)",
        )  # fmt: skip
    except ValueError as err:
        raise ConfigError(f'run.backend = "kinematic-gps": {err}') from None


def channel_error(err: ValueError) -> ConfigError:
    """A ``comm.channel`` error as a ConfigError: its messages name its fields, comm's keys."""
    keys = "|".join(f.name for f in dataclasses.fields(ChannelParams))
    return ConfigError(re.sub(rf"\b({keys})\b", r"comm.\1", str(err)))


def position_noise_m(s: Scenario) -> float:
    """White noise per axis (m) of the positions the scenario's controllers get: the GPS's on
    the MuJoCo and kinematic-gps backends (D-CVT's freeze uses it, ``GoalSeekingLaw``), 0 for
    exact points and for a noise-free GPS (the reference's freeze test then)."""
    return s.physics.gps_noise_sigma_m if s.run.backend != "kinematic" else 0.0


# --------------------------------------------------------------------------- loading


def load_scenario(path: str | Path | None = None) -> Scenario:
    """The scenario in a TOML file (relative file paths resolved against its folder), or the
    paper's default when ``path`` is None."""
    if path is None:
        return Scenario()
    path = Path(path)
    data = read_toml(path, "scenario", "a scenario's values are numbers, strings and short lists")
    try:
        scenario = from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    return resolve_paths(scenario, path.parent)


def read_toml(
    path: Path, what: str, nesting_hint: str, error: type[ConfigError] = ConfigError
) -> dict[str, Any]:
    """The parsed TOML file at ``path``, a ``what`` (e.g. "scenario"); a missing, non-TOML,
    non-UTF-8 or too deeply nested file raises ``error`` naming it (``nesting_hint`` ends the
    last of these)."""
    if not path.is_file():
        raise error(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise error(f"{path}: not UTF-8 text: {err}") from None
    except RecursionError:
        raise error(f"{path}: nested too deeply to be a {what}; {nesting_hint}") from None


def resolve_paths(scenario: Scenario, base: Path) -> Scenario:
    """Make relative file paths in the scenario absolute against ``base``."""
    changes = {}
    for key in ("world.idf_file", "world.features_file", "world.points_file",
                "robots.positions_file", "run.policy_file"):  # fmt: skip
        section, leaf = key.split(".")
        value = getattr(getattr(scenario, section), leaf)
        if value and not Path(value).is_absolute():
            changes[key] = str((base / value).resolve())
    return scenario.replace(**changes) if changes else scenario


def from_toml(text: str) -> Scenario:
    """A Scenario from TOML text (e.g. a stored ``to_toml``), validating every key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario is not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError("scenario is nested too deeply to be one") from None
    return from_dict(data)


def from_dict(data: dict[str, Any]) -> Scenario:
    """Build a Scenario from plain data (parsed TOML), validating every key."""
    scenario = _build(Scenario, data, "")
    _check_no_effect(list(data.get("world", {})), scenario.world)  # also keys set to defaults
    return scenario


# keys that a file source of the field makes meaningless: setting both is an error, not a no-op
_UNUSED_WITH = {
    "idf_file": ("size_m", "num_features", "sigma_range_m", "scale_range", "truncation_sigmas"),
    "features_file": ("num_features", "sigma_range_m", "scale_range"),
    "points_file": ("num_features",),
}


def use_field_file(scenario: Scenario, source: str, path: str) -> Scenario:
    """``scenario`` with its field taken from ``path`` (source: idf_file, features_file or
    points_file): the other sources are cleared and keys the file makes meaningless reset."""
    if source not in _UNUSED_WITH:
        raise ValueError(f"source must be one of {', '.join(_UNUSED_WITH)}, got {source!r}")
    defaults = WorldConfig()
    changes: dict[str, Any] = {f"world.{k}": "" for k in _UNUSED_WITH}
    changes[f"world.{source}"] = path
    for key in _UNUSED_WITH[source]:
        changes[f"world.{key}"] = getattr(defaults, key)
    if source != "points_file":
        changes["world.geo_origin_lat_lon"] = ()
    return scenario.replace(**changes)


def _check_no_effect(set_keys: list[str], world: WorldConfig) -> None:
    """Reject world keys in ``set_keys`` that the world's field source makes meaningless."""
    for source, unused in _UNUSED_WITH.items():
        if getattr(world, source):
            clash = [k for k in unused if k in set_keys]
            if clash:
                raise ConfigError(
                    f"world.{clash[0]} has no effect when world.{source} is set; remove it"
                    + (" (the grid's shape and world.resolution_m give the size)"
                       if clash[0] == "size_m" else "")
                )  # fmt: skip
    if "geo_origin_lat_lon" in set_keys and world.geo_origin_lat_lon and not world.points_file:
        raise ConfigError("world.geo_origin_lat_lon needs world.points_file (a GeoJSON file)")


def _build(cls: type, data: Any, prefix: str) -> Any:
    where = prefix.rstrip(".") or "scenario"
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table, got {type(data).__name__} {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise _unknown_key(f"{prefix}{unknown[0]}", fields)
    kwargs = {}
    for name, value in data.items():
        kind = hints[name]
        entry = _table_list_entry(kind)
        if dataclasses.is_dataclass(kind):
            kwargs[name] = _build(kind, value, f"{prefix}{name}.")
        elif entry is not None:
            kwargs[name] = _build_entries(entry, value, f"{prefix}{name}")
        else:
            kwargs[name] = _coerce(f"{prefix}{name}", value, kind, fields[name].metadata)
    return cls(**kwargs)


def _table_list_entry(kind: Any) -> type | None:
    """The dataclass of a ``tuple[Dataclass, ...]`` field (an array of tables), else None."""
    args = typing.get_args(kind)
    if typing.get_origin(kind) is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0] if dataclasses.is_dataclass(args[0]) else None
    return None


def _build_entries(cls: type, value: Any, key: str) -> tuple:
    """An array of tables (``[[faults]]``): each entry gives every key of ``cls``."""
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key} must be a list of tables ([[{key}]] entries), got "
                          f"{type(value).__name__} {_shown(value)}")  # fmt: skip
    if len(value) > MAX_ITEMS:
        raise ConfigError(f"{key}: {len(value):,} entries; at most {MAX_ITEMS}")
    names = [f.name for f in dataclasses.fields(cls)]
    entries = []
    for i, item in enumerate(value):
        if dataclasses.is_dataclass(item):
            item = to_dict(item)
        where = f"{key}[{i}]"
        if isinstance(item, dict):
            unknown = [k for k in item if k not in names]
            if unknown:
                raise _unknown_key(f"{where}.{unknown[0]}", names)
            missing = [n for n in names if n not in item]
            if missing:
                raise ConfigError(f"{where}: give {', '.join(missing)} (each entry needs "
                                  f"{', '.join(names)})")  # fmt: skip
        entries.append(_build(cls, item, f"{where}."))
    return tuple(entries)


def _unknown_key(dotted: str, valid: Iterable[str]) -> ConfigError:
    """'unknown key' error naming the closest valid key and all valid keys of that section."""
    valid = list(valid)
    if len(dotted) > 100:
        return ConfigError(f"unknown key {_shown(dotted)} ({len(dotted):,} characters)")
    section, _, key = dotted.rpartition(".")
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    hint = f"; did you mean '{section + '.' if section else ''}{close[0]}'?" if close else ""
    if not close:  # a right key in the wrong section, e.g. count under [world]
        elsewhere = [k for k, *_ in schema_rows() if k.rpartition(".")[2] == key]
        hint = f"; did you mean '{elsewhere[0]}'?" if elsewhere else ""
    where = section or "scenario"
    return ConfigError(f"unknown key '{dotted}'{hint} (valid keys in {where}: {', '.join(valid)})")


def _describe(kind: Any) -> str:
    if kind is float:
        return "a number"
    if kind is int:
        return "an integer"
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    args = typing.get_args(kind)
    if len(args) == 2 and args[1] is Ellipsis:
        return f"a list of {_describe(args[0]).split(' ', 1)[1]}s"
    return f"a list of {len(args)} {_describe(args[0]).split(' ', 1)[1]}s"


MAX_STRING = 4096  # characters of any string value (paths, names, controllers)
MAX_ITEMS = 1000  # items of any list value


def _shown(value: Any) -> str:
    """``repr(value)``, cut to a readable length for an error line."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _coerce(key: str, value: Any, kind: Any, meta: Any) -> Any:
    def bad(allowed: str) -> ConfigError:
        return ConfigError(f"{key} = {_shown(value)}: expected {allowed}")

    if kind is bool:
        if not isinstance(value, bool):
            raise bad(_describe(kind))
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad(_describe(kind))
        _check_range(key, value, meta)
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad(_describe(kind))
        value = float(value)
        if not math.isfinite(value):
            raise bad("a finite number")
        _check_range(key, value, meta)
        return value
    if kind is str:
        if not isinstance(value, str):
            raise bad(_describe(kind))
        if len(value) > MAX_STRING:
            raise ConfigError(f"{key} = {_shown(value)}: {len(value):,} characters; at most "
                              f"{MAX_STRING}")  # fmt: skip
        choices = meta.get("choices")
        if choices and value not in choices and not _is_policy_choice(value, choices):
            close = difflib.get_close_matches(value, choices, n=1, cutoff=0.5)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(
                f"{key} = {_shown(value)} is not known; {hint}allowed: {', '.join(choices)}"
            )
        return value
    origin = typing.get_origin(kind)
    if origin is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            raise bad(_describe(kind))
        if len(value) > MAX_ITEMS:
            raise ConfigError(f"{key}: a list of {len(value):,} items; at most {MAX_ITEMS}")
        item = args[0]
        if args[-1] is not Ellipsis and len(value) != len(args):
            raise bad(_describe(kind))
        out = []
        for n, v in enumerate(value):
            out.append(_coerce(f"{key}[{n}]", v, item, meta))
        return tuple(out)
    raise TypeError(f"unsupported config type for {key}: {kind}")


def _is_policy_choice(value: str, choices: tuple[str, ...]) -> bool:
    return "lpac" in choices and value.startswith(POLICY_PREFIX) and len(value) > len(POLICY_PREFIX)


def _check_range(key: str, value: float, meta: Any) -> None:
    lo, hi, lo_open = meta.get("lo"), meta.get("hi"), meta.get("lo_open")
    below = lo is not None and (value <= lo if lo_open else value < lo)
    above = hi is not None and value > hi
    if below or above:
        left = "(" if lo_open else "["
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ConfigError(f"{key} = {value!r} is out of range; allowed {left}{lo_s}, {hi_s}]")


# --------------------------------------------------------------------------- writing


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain nested data (tuples as lists) of a config dataclass."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = [to_dict(v) if dataclasses.is_dataclass(v) else v for v in value]
        else:
            out[f.name] = value
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        # JSON's escapes are valid TOML basic-string escapes; TOML also forbids a raw DEL
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007F")
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def same_scenario(stored_toml: object, scenario: Scenario) -> bool:
    """Whether a scenario stored by ``to_toml`` resolves to ``scenario``. Compared as resolved
    settings, so a key added to the schema later does not stop a job from resuming."""
    if not isinstance(stored_toml, str):
        return False
    try:
        return from_toml(stored_toml) == scenario
    except (ConfigError, KeyError, TypeError):
        return False


def to_toml(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML (every key, defaults included); loads back equal."""
    data = to_dict(scenario)
    for source, unused in _UNUSED_WITH.items():
        if data["world"][source]:
            for key in unused:
                data["world"].pop(key, None)
    tables = [f.name for f in dataclasses.fields(Scenario)
              if _table_list_entry(typing.get_type_hints(Scenario)[f.name])]  # fmt: skip
    head = [f"{k} = {_toml_value(v)}" for k, v in data.items()
            if not isinstance(v, dict) and (k not in tables or not v)]  # fmt: skip
    parts = ["\n".join(head)]
    for k, v in data.items():
        if isinstance(v, dict):
            body = "\n".join(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
            parts.append(f"[{k}]\n{body}")
    for k in tables:  # [[faults]] after every table; none: "faults = []" above them
        for entry in data[k]:
            body = "\n".join(f"{kk} = {_toml_value(vv)}" for kk, vv in entry.items())
            parts.append(f"[[{k}]]\n{body}")
    return "\n\n".join(parts) + "\n"


def schema_rows() -> list[tuple[str, str, str, str, str]]:
    """(key, type, default, unit/range, description) for every scenario key, for the docs."""
    rows = []

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            kind = hints[f.name]
            if dataclasses.is_dataclass(kind):
                walk(kind, f"{prefix}{f.name}.")
                continue
            entry = _table_list_entry(kind)
            if entry is not None:  # [[faults]]: one row per key of an entry
                walk(entry, f"{prefix}{f.name}[].")
                continue
            meta = f.metadata
            default = f.default
            bounds = ""
            if meta.get("lo") is not None or meta.get("hi") is not None:
                left = "(" if meta.get("lo_open") else "["
                lo = "-inf" if meta.get("lo") is None else f"{meta['lo']:g}"
                hi = "inf" if meta.get("hi") is None else f"{meta['hi']:g}"
                bounds = f"{left}{lo}, {hi}]"
            if meta.get("choices"):
                bounds = " | ".join(meta["choices"])
            unit = " ".join(x for x in (meta.get("unit", ""), bounds) if x)
            rows.append(
                (prefix + f.name, _describe(kind), _toml_value(_plain(default)), unit, meta["doc"])
            )

    walk(Scenario, "")
    return rows


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value
