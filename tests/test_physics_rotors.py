"""Rotor model and mixer against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.physics.mixer import Mixer
from lpac_physics.physics.rotors import RotorBank, world_wrench
from lpac_physics.physics.vehicle import VehicleParams

V = VehicleParams()


def test_spin_up_and_down_follow_their_time_constants():
    bank = RotorBank(V, 1)
    h, c = 0.004, 600.0
    for k in range(1, 21):
        bank.advance(np.full((1, 4), c), h)
        np.testing.assert_allclose(bank.speeds_radps, c * (1 - np.exp(-k * h / V.tau_up_s)))
    w0 = bank.speeds_radps.copy()
    for k in range(1, 21):
        bank.advance(np.full((1, 4), 100.0), h)
        expected = 100.0 + (w0 - 100.0) * np.exp(-k * h / V.tau_down_s)
        np.testing.assert_allclose(bank.speeds_radps, expected)


def test_commands_saturate_at_zero_and_max_speed():
    bank = RotorBank(V, 2)
    cmd = np.array([[-50.0, 5000.0, 200.0, 1000.0], [np.inf, 0.0, 1e9, -1e9]])
    for _ in range(500):
        bank.advance(cmd, 0.004)
    np.testing.assert_allclose(bank.speeds_radps[0], [0.0, 1000.0, 200.0, 1000.0], atol=1e-9)
    np.testing.assert_allclose(bank.speeds_radps[1], [1000.0, 0.0, 1000.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("w0, c", [(0.0, 900.0), (900.0, 300.0), (500.0, 500.0)])
def test_mean_thrust_is_the_time_average_of_kf_w_squared(w0, c):
    h = 0.004
    bank = RotorBank(V, 1)
    bank.speeds_radps[:] = w0
    mean = bank.advance(np.full((1, 4), c), h)[0, 0]
    tau = V.tau_up_s if c > w0 else V.tau_down_s
    t = (np.arange(100_000) + 0.5) * h / 100_000  # midpoint rule
    w = c + (w0 - c) * np.exp(-t / tau)
    assert mean == pytest.approx(V.thrust_coeff * np.mean(w**2), rel=1e-9)


def test_body_wrench_from_allocation_and_spin_directions():
    bank = RotorBank(V, 1)
    f = np.array([[1.0, 0.0, 0.0, 0.0]])  # front-right, ccw
    t, tx, ty, tz = bank.body_wrench(f)[0]
    assert t == 1.0
    # lifts the right side (y < 0) and the nose (x > 0)
    assert tx == pytest.approx(-0.174) and ty == pytest.approx(-0.174)
    assert tz == pytest.approx(-V.moment_coeff_m)  # ccw rotor turns the body clockwise
    hover = np.full((1, 4), V.hover_thrust_n / 4)
    np.testing.assert_allclose(bank.body_wrench(hover)[0], [V.hover_thrust_n, 0, 0, 0], atol=1e-12)


def test_world_wrench_rotates_and_adds_rotor_drag():
    bank = RotorBank(V, 1)
    bank.speeds_radps[:] = 700.0
    yaw90 = np.array([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    velocity = np.array([[3.0, 0.0, 2.0]])
    drag = bank.drag_force_w(velocity, yaw90[:, :, 2])
    np.testing.assert_allclose(drag, [[-V.rotor_drag_coeff * 2800.0 * 3.0, 0.0, 0.0]])
    out = np.zeros((1, 6))
    world_wrench(np.array([[20.0, 0.1, 0.0, 0.0]]), yaw90, drag, out)
    np.testing.assert_allclose(out[0, :3], [drag[0, 0], 0.0, 20.0])
    np.testing.assert_allclose(out[0, 3:], [0.0, 0.1, 0.0], atol=1e-15)  # body x is world y


def test_mixer_inverts_the_allocation_when_unsaturated():
    rng = np.random.default_rng(0)
    mixer = Mixer(V)
    collective = rng.uniform(8.0, 26.0, 200)
    torque = rng.uniform(-1, 1, (200, 3)) * np.array([0.3, 0.3, 0.05])
    f = mixer.thrusts(collective, torque)
    inside = ((f > 1e-9) & (f < mixer.f_max_n - 1e-9)).all(axis=1)
    assert inside.sum() > 150
    wrench = f @ V.allocation().T
    np.testing.assert_allclose(wrench[inside, 0], collective[inside], rtol=1e-12)
    np.testing.assert_allclose(wrench[inside, 1:], torque[inside], atol=1e-12)
    w = mixer.rotor_speeds(collective, torque)
    np.testing.assert_allclose(V.thrust_coeff * w**2, f, rtol=1e-12)


def test_mixer_keeps_roll_pitch_first_then_thrust_then_yaw():
    mixer = Mixer(V)
    f_max = mixer.f_max_n
    # more collective than the rotors can give: roll torque kept, thrust cut
    f = mixer.thrusts(np.array([40.0]), np.array([[0.5, 0.0, 0.0]]))
    wrench = f @ V.allocation().T
    assert wrench[0, 1] == pytest.approx(0.5) and wrench[0, 0] < 40.0
    assert f.max() == pytest.approx(f_max)
    # a yaw demand beyond the headroom is scaled down, roll/pitch and thrust untouched
    f = mixer.thrusts(np.array([20.0]), np.array([[0.2, -0.1, 5.0]]))
    wrench = f @ V.allocation().T
    np.testing.assert_allclose(wrench[0, :3], [20.0, 0.2, -0.1], atol=1e-12)
    assert 0.0 < wrench[0, 3] < 5.0
    # an impossible roll demand: shrunk to what the rotors can do, all within [0, f_max]
    f = mixer.thrusts(np.array([20.0]), np.array([[50.0, 0.0, 0.0]]))
    assert (f >= 0).all() and (f <= f_max + 1e-12).all()
    assert (f @ V.allocation().T)[0, 1] > 0


def test_hover_figures():
    assert V.max_rotor_thrust_n == pytest.approx(8.54858)
    assert V.hover_rotor_speed_radps == pytest.approx(769.56, abs=0.01)
    assert 4 * V.max_rotor_thrust_n / V.hover_thrust_n == pytest.approx(1.689, abs=1e-3)
