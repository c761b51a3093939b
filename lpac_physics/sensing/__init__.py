"""Sensor footprints and the sensed maps they build."""

from lpac_physics.sensing.footprint import nearest_cell, square_footprints
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.sensing.sensed import SensedMaps

__all__ = ["RunMasks", "SensedMaps", "nearest_cell", "square_footprints"]
