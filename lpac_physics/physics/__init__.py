"""MuJoCo quadrotor swarm: vehicle model, rotors, low-level tracker, GPS, camera, MujocoSwarm.

The parameter classes import only NumPy, so ``lpac_physics.config`` can build a
``PhysicsConfig`` without loading MuJoCo; ``MujocoSwarm`` and the rest load on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from lpac_physics.physics.camera import CameraParams, camera_footprints
from lpac_physics.physics.gps import GpsParams, GpsReceivers
from lpac_physics.physics.params import PhysicsConfig, check_rates
from lpac_physics.physics.tracker import TrackerGains, VelocityTracker
from lpac_physics.physics.vehicle import VehicleParams

_LAZY = {"Mode": "swarm", "MujocoSwarm": "swarm", "SwarmEvent": "swarm"}

__all__ = [
    "CameraParams",
    "GpsParams",
    "GpsReceivers",
    "Mode",
    "MujocoSwarm",
    "PhysicsConfig",
    "SwarmEvent",
    "TrackerGains",
    "VehicleParams",
    "VelocityTracker",
    "camera_footprints",
    "check_rates",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"lpac_physics.physics.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'lpac_physics.physics' has no attribute {name!r}")
