"""Control allocation: body wrench -> rotor speed commands, with PX4-like saturation priorities.

Unsaturated, f = A^{-1} [T, tau]. When the rotors cannot deliver it, roll/pitch torque comes first
(it keeps the vehicle upright), then collective thrust, then yaw torque (as PX4's multirotor
mixer does):
  1. differential roll/pitch thrusts f_rp = A^{-1}[:, 1:3] tau_xy, scaled down if their spread
     exceeds f_max;
  2. a common collective share t = clip(T / 4, -min f_rp, f_max - max f_rp);
  3. the yaw pattern f_y = A^{-1}[:, 3] tau_z, scaled by the largest lambda in [0, 1] that keeps
     every rotor in [0, f_max].
Speeds follow from f = kf w^2.
"""

from __future__ import annotations

import numpy as np

from lpac_physics.physics.vehicle import VehicleParams


class Mixer:
    """Allocation for one vehicle type, applied to N drones at once."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        inverse = np.linalg.inv(vehicle.allocation())  # (4 rotors, 4 wrench rows)
        self.rp_t = inverse[:, 1:3].T.copy()  # (2, 4)
        self.yaw_pattern = inverse[:, 3].copy()  # (4,)
        if not np.allclose(inverse[:, 0], inverse[0, 0]):
            raise ValueError(
                "Mixer assumes rotors placed symmetrically about the com (equal collective "
                f"shares), got shares {inverse[:, 0].tolist()}; centre the rotor layout"
            )
        self.share = float(inverse[0, 0])  # 1/4: each rotor's share of the collective
        self.f_max_n = vehicle.max_rotor_thrust_n

    def thrusts(self, collective_n: np.ndarray, torque_b: np.ndarray) -> np.ndarray:
        """Rotor thrusts (N, 4) N for collective thrust (N,) N and body torques (N, 3) N m."""
        f_max = self.f_max_n
        f_rp = torque_b[:, 0:2] @ self.rp_t
        spread = f_rp.max(axis=1) - f_rp.min(axis=1)
        f_rp *= np.minimum(1.0, f_max / np.maximum(spread, 1e-12))[:, None]
        lo = -f_rp.min(axis=1)
        hi = f_max - f_rp.max(axis=1)
        share = np.clip(collective_n * self.share, lo, hi)
        f0 = f_rp + share[:, None]
        f_y = torque_b[:, 2:3] * self.yaw_pattern
        room = np.where(f_y > 0.0, f_max - f0, f0)
        with np.errstate(divide="ignore", invalid="ignore"):
            limits = np.where(np.abs(f_y) > 1e-12, room / np.abs(f_y), np.inf)
        lam = np.clip(limits.min(axis=1), 0.0, 1.0)
        return np.clip(f0 + lam[:, None] * f_y, 0.0, f_max)

    def rotor_speeds(self, collective_n: np.ndarray, torque_b: np.ndarray) -> np.ndarray:
        """Rotor speed commands (N, 4) rad/s: sqrt(f / kf) of :meth:`thrusts`."""
        return np.sqrt(self.thrusts(collective_n, torque_b) / self.vehicle.thrust_coeff)
