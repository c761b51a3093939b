"""Rotor model, vectorised over drones: motor lag, saturation, thrust, yaw torque, rotor drag.

Each motor follows a first-order lag towards its saturated command c = clip(w_cmd, 0, w_max):

    dw/dt = (c - w) / tau,   tau = tau_up if c > w else tau_down,

which, for a command held over a step of length h (the sign of c - w cannot change within it),
integrates exactly to w(t) = c + (w0 - c) e^{-t/tau}. The force applied over the step is the exact
time average of the thrust kf w(t)^2 (so the impulse is exact), with

    mean(w^2) = c^2 + 2 c d g1 + d^2 g2,   d = w0 - c,
    g1 = tau/h (1 - e^{-h/tau}),   g2 = tau/(2h) (1 - e^{-2h/tau}).

Thrust f_i = kf w_i^2 along body +z; yaw reaction -s_i km f_i; both mixed by the vehicle's
allocation matrix into the body wrench. Rotor drag (PX4 gz MulticopterMotorModel) is linear in the
airspeed component perpendicular to the rotor axis: F = -c_rd sum_i |w_i| v_perp.
"""

from __future__ import annotations

import numpy as np

from lpac_physics.physics.vehicle import VehicleParams


class RotorBank:
    """The four motors of each of N drones; state ``speeds_radps`` (N, 4), rad/s."""

    def __init__(self, vehicle: VehicleParams, num_drones: int) -> None:
        self.vehicle = vehicle
        self.speeds_radps = np.zeros((num_drones, 4))
        self.allocation_t = vehicle.allocation().T.copy()  # (4 rotors, 4 wrench rows)

    def advance(self, commands_radps: np.ndarray, h_s: float) -> np.ndarray:
        """Advance the motors by ``h_s`` under held commands (N, 4); returns the mean thrust per
        rotor over the step, (N, 4) N."""
        v = self.vehicle
        c = np.clip(commands_radps, 0.0, v.max_rotor_speed_radps)
        w0 = self.speeds_radps
        d = w0 - c
        tau = np.where(d < 0.0, v.tau_up_s, v.tau_down_s)
        e1 = np.exp(-h_s / tau)
        g1 = tau / h_s * (1.0 - e1)
        g2 = tau / (2.0 * h_s) * (1.0 - e1 * e1)
        mean_sq = c * c + 2.0 * c * d * g1 + d * d * g2
        self.speeds_radps = c + d * e1
        return v.thrust_coeff * mean_sq

    def body_wrench(self, thrusts_n: np.ndarray) -> np.ndarray:
        """(N, 4) rotor thrusts -> (N, 4) body-frame [T, tau_x, tau_y, tau_z] (N, N m)."""
        return thrusts_n @ self.allocation_t

    def drag_force_w(self, velocity_w: np.ndarray, body_z_w: np.ndarray) -> np.ndarray:
        """Rotor drag in the world frame, (N, 3) N, from com velocity and body z axis (N, 3)."""
        v_axial = np.einsum("ni,ni->n", velocity_w, body_z_w)[:, None] * body_z_w
        spin = np.abs(self.speeds_radps).sum(axis=1, keepdims=True)
        return -self.vehicle.rotor_drag_coeff * spin * (velocity_w - v_axial)


def world_wrench(
    body_wrench: np.ndarray, rotation_wb: np.ndarray, drag_w: np.ndarray, out: np.ndarray
) -> None:
    """Write world-frame [force, torque] at the com into ``out`` (N, 6), e.g. xfrc_applied rows.

    Force = R [0, 0, T] + drag = T b3 + drag; torque = R tau_B (R: body-to-world, (N, 3, 3)).
    """
    out[:, 0:3] = body_wrench[:, 0:1] * rotation_wb[:, :, 2] + drag_w
    out[:, 3:6] = np.einsum("nij,nj->ni", rotation_wb, body_wrench[:, 1:4])
