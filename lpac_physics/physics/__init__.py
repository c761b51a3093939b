"""MuJoCo quadrotor swarm: vehicle model, rotors, low-level tracker, GPS, camera, MujocoSwarm."""

from lpac_physics.physics.camera import CameraParams, camera_footprints
from lpac_physics.physics.gps import GpsParams, GpsReceivers
from lpac_physics.physics.params import PhysicsConfig, check_rates
from lpac_physics.physics.swarm import Mode, MujocoSwarm, SwarmEvent
from lpac_physics.physics.tracker import TrackerGains, VelocityTracker
from lpac_physics.physics.vehicle import VehicleParams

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
