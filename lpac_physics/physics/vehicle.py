"""Physical parameters of the X500-class quadrotor (one source of truth, mirrored by the MJCF).

Sources (details and derivations in ``lpac_physics/assets/quadrotor/README.md``):
  [gz-base]  PX4/PX4-gazebo-models, models/x500_base/model.sdf (links, masses, inertias, poses).
  [gz-motor] PX4/PX4-gazebo-models, models/x500/model.sdf (MulticopterMotorModel plugin values).
  [x500]     Holybro X500 V2 kit: 500 mm wheelbase (motor-to-motor diagonal).
Body frame: x forward, y left, z up (FLU), origin at the centre of mass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.81  # MuJoCo's default |gravity|, m/s^2

# PX4 quad-X rotor layout [gz-base] link poses; spin +1 = counter-clockwise seen from above
# (turningDirection ccw in [gz-motor]): rotor 0 front-right, 1 rear-left (ccw), 2 front-left,
# 3 rear-right (cw).
_ROTOR_XY_M = ((0.174, -0.174), (-0.174, 0.174), (0.174, 0.174), (-0.174, -0.174))
_ROTOR_SPIN = (1, 1, -1, -1)


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body, rotor geometry and rotor aerodynamics of one quadrotor."""

    mass_kg: float = 2.0643077  # kg; [gz-base] base_link 2.0 + 4 rotors x 0.0160769
    inertia_kgm2: tuple[float, float, float] = (0.02389094, 0.02389094, 0.04399995)  # kg m^2;
    # [gz-base] base_link diag(0.021667, 0.021667, 0.04) + rotor links moved to the joint com
    rotor_xy_m: tuple[tuple[float, float], ...] = _ROTOR_XY_M  # m, body frame; [gz-base]
    rotor_spin: tuple[int, ...] = _ROTOR_SPIN  # +1 ccw / -1 cw from above; [gz-motor]
    thrust_coeff: float = 8.54858e-06  # N/(rad/s)^2, f = kf w^2; [gz-motor] motorConstant
    moment_coeff_m: float = 0.016  # m, yaw torque = km f; [gz-motor] momentConstant
    max_rotor_speed_radps: float = 1000.0  # rad/s; [gz-motor] maxRotVelocity
    tau_up_s: float = 0.0125  # s, spin-up time constant; [gz-motor] timeConstantUp
    tau_down_s: float = 0.025  # s, spin-down time constant; [gz-motor] timeConstantDown
    rotor_drag_coeff: float = 8.06428e-05  # N s/m per rad/s, drag = -|w| c v_perp;
    # [gz-motor] rotorDragCoefficient
    rest_height_m: float = 0.229  # m, com above ground standing on the skids; [gz-base] legs
    hull_half_m: tuple[float, float, float] = (0.315, 0.315, 0.1445)  # m, collision box; [gz-base]
    # frame plate + prop disks (r = 0.14 m) + landing gear; centre 0.0845 m below the com
    gravity_mps2: float = GRAVITY_MPS2  # m/s^2; MuJoCo default

    def __post_init__(self) -> None:
        if len(self.rotor_xy_m) != 4 or len(self.rotor_spin) != 4:
            raise ValueError("VehicleParams is a quadrotor: give 4 rotor positions and 4 spins")
        if sorted(self.rotor_spin) != [-1, -1, 1, 1]:
            raise ValueError(f"rotor_spin must hold two +1 and two -1, got {self.rotor_spin}")
        for name in ("mass_kg", "thrust_coeff", "moment_coeff_m", "max_rotor_speed_radps",
                     "tau_up_s", "tau_down_s"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)}")

    @property
    def inertia_diag(self) -> np.ndarray:
        """(3,) principal inertia, kg m^2."""
        return np.array(self.inertia_kgm2, dtype=np.float64)

    @property
    def max_rotor_thrust_n(self) -> float:
        """f_max = kf w_max^2, N (8.55 N for the X500)."""
        return self.thrust_coeff * self.max_rotor_speed_radps**2

    @property
    def hover_thrust_n(self) -> float:
        """Total thrust that holds the weight, m g, N."""
        return self.mass_kg * self.gravity_mps2

    @property
    def hover_rotor_speed_radps(self) -> float:
        """sqrt(m g / (4 kf)), rad/s (770 rad/s for the X500)."""
        return float(np.sqrt(self.hover_thrust_n / (4.0 * self.thrust_coeff)))

    def allocation(self) -> np.ndarray:
        """(4, 4) matrix A with [T, tau_x, tau_y, tau_z] = A f for rotor thrusts f (N, N m).

        T = sum f_i; tau_x = sum y_i f_i; tau_y = -sum x_i f_i (thrust along +z at (x_i, y_i));
        tau_z = -sum s_i km f_i: a rotor spinning ccw (s_i = +1) is dragged cw by the air, and
        the motor's reaction turns the body clockwise.
        """
        xy = np.array(self.rotor_xy_m, dtype=np.float64)
        spin = np.array(self.rotor_spin, dtype=np.float64)
        return np.stack([np.ones(4), xy[:, 1], -xy[:, 0], -spin * self.moment_coeff_m])
