"""PX4 parameters of every vehicle: the PARAM_* protocol with PX4's bytewise encoding of
integers (an INT32 travels as the float whose bytes are the integer's)."""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.mavlink.px4 import ParamSpec


def int_as_float(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def float_as_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


class ParamStore:
    """Values (vehicles, params) of ``specs``; MAV_SYS_ID is each vehicle's system id."""

    def __init__(self, specs: tuple[ParamSpec, ...], system_ids: np.ndarray) -> None:
        self.specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        n = len(system_ids)
        self.values = np.array([[s.default for s in specs]] * n, dtype=np.float64).reshape(
            n, len(specs)
        )
        if "MAV_SYS_ID" in self._index:
            self.values[:, self._index["MAV_SYS_ID"]] = system_ids

    def __len__(self) -> int:
        return len(self.specs)

    def column(self, name: str) -> np.ndarray:
        """(N,) values of one parameter (a view)."""
        return self.values[:, self._index[name]]

    def find(self, name: str, index: int) -> int | None:
        """The parameter named ``name`` or, when index >= 0, at ``index``; None if neither."""
        if 0 <= index < len(self.specs):
            return index
        return self._index.get(name)

    def message(self, vehicle: int, i: int) -> mavlink.MAVLink_param_value_message:
        s = self.specs[i]
        v = self.values[vehicle, i]
        wire = int_as_float(int(v)) if s.kind == mavlink.MAV_PARAM_TYPE_INT32 else float(v)
        return mavlink.MAVLink_param_value_message(
            s.name.encode(), wire, s.kind, len(self.specs), i
        )

    def set(self, vehicle: int, name: str, wire_value: float, kind: int) -> int | None:
        """Apply a PARAM_SET; returns the parameter's index (its value is echoed either way:
        PX4 answers a rejected set with the unchanged value), or None for an unknown name."""
        i = self._index.get(name)
        if i is None:
            return None
        s = self.specs[i]
        if s.read_only:
            return i
        if s.kind == mavlink.MAV_PARAM_TYPE_INT32:
            if kind not in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32):
                return i
            value = float(float_as_int(wire_value))
        else:
            value = float(wire_value)
        ok = math.isfinite(value) and s.lo <= value <= s.hi
        if ok and s.choices:
            ok = int(value) in s.choices
        if ok:
            self.values[vehicle, i] = value
        return i
