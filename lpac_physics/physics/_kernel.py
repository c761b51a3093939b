"""Fused low-level tick (Numba): the maths of ``lowlevel.LowLevel`` NumPy path, one loop over
drones. Keep the two in step: ``tests/test_physics_lowlevel.py`` holds them equal."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Packed parameter vector, in this order.
_NAMES = (
    "mass", "gravity", "kp_xy", "kp_z", "ki_xy", "ki_z", "pos_z_p", "pos_xy_p", "i_max",
    "drag_ff", "acc_xy_max", "acc_up", "acc_down", "climb_max", "descent_max", "tan_tilt",
    "kr_x", "kr_y", "kr_z", "kw_x", "kw_y", "kw_z", "j_x", "j_y", "j_z", "f_max", "kf", "w_max",
    "tau_up", "tau_down", "rotor_drag", "share", "rest_height", "z_floor", "z_ceiling",
    "landing_speed",
    "slow_alt", "airborne", "hold_speed", "dt", "e_up", "g1_up", "g2_up", "e_down", "g1_down",
    "g2_down",
)  # fmt: skip
(MASS, GRAV, KP_XY, KP_Z, KI_XY, KI_Z, POS_Z_P, POS_XY_P, I_MAX, DRAG_FF, ACC_XY, ACC_UP,
 ACC_DOWN, CLIMB, DESCENT, TAN_TILT, KR_X, KR_Y, KR_Z, KW_X, KW_Y, KW_Z, J_X, J_Y, J_Z, F_MAX, KF,
 W_MAX, TAU_UP, TAU_DOWN, ROTOR_DRAG, SHARE, REST, Z_FLOOR, Z_CEILING, LAND_SPEED, SLOW_ALT,
 AIRBORNE,
 HOLD_SPEED, DT, E_UP, G1_UP, G2_UP, E_DOWN, G1_DOWN, G2_DOWN) = range(len(_NAMES))  # fmt: skip


def pack_params(config, tracker, airborne_m: float, hold_speed_mps: float) -> np.ndarray:
    """The parameter vector of the kernel from a PhysicsConfig, its VelocityTracker and the
    low-level controller's constants (``lowlevel.AIRBORNE_M``, ``lowlevel.HOLD_SPEED_MPS``)."""
    v, g = config.vehicle, config.gains
    h = config.lowlevel_period_s
    lag = {}  # motor lag over one tick: e = exp(-h/tau), g1, g2 as in rotors.RotorBank.advance
    for name, tau in (("up", v.tau_up_s), ("down", v.tau_down_s)):
        e = math.exp(-h / tau)
        lag |= {f"e_{name}": e, f"g1_{name}": tau / h * (1 - e),
                f"g2_{name}": tau / (2 * h) * (1 - e * e)}  # fmt: skip
    values = dict(
        mass=v.mass_kg, gravity=v.gravity_mps2, kp_xy=g.vel_xy_p, kp_z=g.vel_z_p,
        ki_xy=g.vel_xy_i, ki_z=g.vel_z_i, pos_z_p=g.pos_z_p, pos_xy_p=g.pos_xy_p,
        i_max=g.integrator_max_mps2, drag_ff=tracker._drag_ff, acc_xy_max=g.acc_xy_max_mps2,
        acc_up=g.acc_up_max_mps2, acc_down=g.acc_down_max_mps2, climb_max=g.climb_max_mps,
        descent_max=g.descent_max_mps, tan_tilt=tracker._tan_tilt,
        kr_x=tracker._kr[0], kr_y=tracker._kr[1], kr_z=tracker._kr[2],
        kw_x=tracker._kw[0], kw_y=tracker._kw[1], kw_z=tracker._kw[2],
        j_x=tracker._j[0], j_y=tracker._j[1], j_z=tracker._j[2],
        f_max=v.max_rotor_thrust_n, kf=v.thrust_coeff, w_max=v.max_rotor_speed_radps,
        tau_up=v.tau_up_s, tau_down=v.tau_down_s, rotor_drag=v.rotor_drag_coeff,
        share=tracker.mixer.share, rest_height=v.rest_height_m,
        z_floor=config.altitude_range_m[0], z_ceiling=config.altitude_range_m[1],
        landing_speed=config.landing_speed_mps, slow_alt=config.landing_slow_altitude_m,
        airborne=airborne_m, hold_speed=hold_speed_mps, dt=h, **lag,
    )  # fmt: skip
    return np.array([float(values[k]) for k in _NAMES])


@njit(cache=True, nogil=True)
def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True, nogil=True)
def lowlevel_tick(
    qpos, qvel, modes, ff, ref, z_ref, vz_ref, hold_xy, yaw_sp, integral, speeds, prm, rp_t,
    yaw_pat, alloc_t, out, vel_out,
):  # fmt: skip
    """Setpoints, cascade, mixer, motor lag and world wrench for every drone.

    Reads the free-joint state qpos (N, 7) = (p, q_wxyz), qvel (N, 6) = (v world, w body) and,
    for COVER drones, the horizontal reference ``ref`` (N, 2) and its feedforward velocity
    ``ff`` (N, 2), and for TAKEOFF and COVER drones the altitude reference ``z_ref`` (N,) and
    its rate ``vz_ref`` (N,); advances ``ref`` by one tick of ``ff``, ``z_ref`` by one of
    ``vz_ref`` (stopped at the altitude range's ends) and updates ``integral`` (N, 3) and
    ``speeds`` (N, 4) in place, writes ``out`` (N, 6) and the velocities read, ``vel_out``
    (N, 3). Returns the lowest com altitude (m) of the drones that are not parked.
    """
    n_drones = qpos.shape[0]
    dt = prm[DT]
    f = np.empty(4)
    rot = np.empty((3, 3))
    min_z = np.inf
    for n in range(n_drones):
        mode = modes[n]
        px, py, pz = qpos[n, 0], qpos[n, 1], qpos[n, 2]
        vx, vy, vz = qvel[n, 0], qvel[n, 1], qvel[n, 2]
        vel_out[n, 0], vel_out[n, 1], vel_out[n, 2] = vx, vy, vz
        if mode == 5:  # parked: hold its weight, nothing else (see swarm.MujocoSwarm._park)
            for i in range(4):
                speeds[n, i] = 0.0
            out[n, 0], out[n, 1], out[n, 2] = 0.0, 0.0, prm[MASS] * prm[GRAV]
            out[n, 3], out[n, 4], out[n, 5] = 0.0, 0.0, 0.0
            continue
        min_z = min(min_z, pz)
        qn = math.sqrt(qpos[n, 3] ** 2 + qpos[n, 4] ** 2 + qpos[n, 5] ** 2 + qpos[n, 6] ** 2)
        qw, qx, qy, qz = qpos[n, 3] / qn, qpos[n, 4] / qn, qpos[n, 5] / qn, qpos[n, 6] / qn
        rot[0, 0] = 1 - 2 * (qy * qy + qz * qz)
        rot[0, 1] = 2 * (qx * qy - qw * qz)
        rot[0, 2] = 2 * (qx * qz + qw * qy)
        rot[1, 0] = 2 * (qx * qy + qw * qz)
        rot[1, 1] = 1 - 2 * (qx * qx + qz * qz)
        rot[1, 2] = 2 * (qy * qz - qw * qx)
        rot[2, 0] = 2 * (qx * qz - qw * qy)
        rot[2, 1] = 2 * (qy * qz + qw * qx)
        rot[2, 2] = 1 - 2 * (qx * qx + qy * qy)
        # phase setpoints
        if mode == 0 or mode == 2:
            sx = _clip(prm[POS_XY_P] * (hold_xy[n, 0] - px), -prm[HOLD_SPEED], prm[HOLD_SPEED])
            sy = _clip(prm[POS_XY_P] * (hold_xy[n, 1] - py), -prm[HOLD_SPEED], prm[HOLD_SPEED])
        elif mode == 1:  # cover: PX4's position loop on the reference, velocity feedforward
            sx = ff[n, 0] + prm[POS_XY_P] * (ref[n, 0] - px)
            sy = ff[n, 1] + prm[POS_XY_P] * (ref[n, 1] - py)
            ref[n, 0] += ff[n, 0] * dt
            ref[n, 1] += ff[n, 1] * dt
        else:
            sx, sy = 0.0, 0.0
        landing = mode == 2
        zs = prm[REST] - 1.0 if landing else z_ref[n]
        vzf = vz_ref[n] if mode <= 1 else 0.0
        if vzf != 0.0:  # the reference moves; it stops at the range's ends
            z_next = z_ref[n] + vzf * dt
            if z_next <= prm[Z_FLOOR] or z_next >= prm[Z_CEILING]:
                vz_ref[n] = 0.0
            z_ref[n] = _clip(z_next, prm[Z_FLOOR], prm[Z_CEILING])
        descent = prm[LAND_SPEED] if (landing and pz < prm[SLOW_ALT]) else prm[DESCENT]
        integrate = pz > prm[REST] + prm[AIRBORNE] and mode <= 2
        # altitude and velocity loops
        vz_raw = vzf + prm[POS_Z_P] * (zs - pz)
        vzs = _clip(vz_raw, -descent, prm[CLIMB])
        ex, ey, ez = sx - vx, sy - vy, vzs - vz
        rx = prm[KP_XY] * ex + integral[n, 0] + prm[DRAG_FF] * sx
        ry = prm[KP_XY] * ey + integral[n, 1] + prm[DRAG_FF] * sy
        rz = prm[KP_Z] * ez + integral[n, 2]
        if vzs == vz_raw:
            rz += prm[POS_Z_P] * (vzf - vz)
        az = _clip(rz, -prm[ACC_DOWN], prm[ACC_UP])
        limit = min(prm[ACC_XY], (prm[GRAV] + az) * prm[TAN_TILT])
        scale = min(1.0, limit / max(math.sqrt(rx * rx + ry * ry), 1e-12))
        ax, ay = rx * scale, ry * scale
        if integrate:
            if abs(rx - ax) < 1e-9:
                integral[n, 0] += prm[KI_XY] * ex * dt
            if abs(ry - ay) < 1e-9:
                integral[n, 1] += prm[KI_XY] * ey * dt
            if abs(rz - az) < 1e-9:
                integral[n, 2] += prm[KI_Z] * ez * dt
        for k in range(3):
            integral[n, k] = _clip(integral[n, k], -prm[I_MAX], prm[I_MAX])
        # thrust vector and desired attitude
        m = prm[MASS]
        fx, fy, fz = m * ax, m * ay, m * (az + prm[GRAV])
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        hx, hy = math.cos(yaw_sp[n]), math.sin(yaw_sp[n])
        b2x, b2y, b2z = -b3z * hy, b3z * hx, b3x * hy - b3y * hx  # b3 x (hx, hy, 0)
        b2n = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / b2n, b2y / b2n, b2z / b2n
        b1x = b2y * b3z - b2z * b3y
        b1y = b2z * b3x - b2x * b3z
        b1z = b2x * b3y - b2y * b3x
        collective = max(fx * rot[0, 2] + fy * rot[1, 2] + fz * rot[2, 2], 0.0)
        # attitude error E = R*^T R: E[i, k] = b_i . R[:, k]
        e21 = b3x * rot[0, 1] + b3y * rot[1, 1] + b3z * rot[2, 1]
        e12 = b2x * rot[0, 2] + b2y * rot[1, 2] + b2z * rot[2, 2]
        e02 = b1x * rot[0, 2] + b1y * rot[1, 2] + b1z * rot[2, 2]
        e20 = b3x * rot[0, 0] + b3y * rot[1, 0] + b3z * rot[2, 0]
        e10 = b2x * rot[0, 0] + b2y * rot[1, 0] + b2z * rot[2, 0]
        e01 = b1x * rot[0, 1] + b1y * rot[1, 1] + b1z * rot[2, 1]
        wx, wy, wz = qvel[n, 3], qvel[n, 4], qvel[n, 5]
        jwx, jwy, jwz = prm[J_X] * wx, prm[J_Y] * wy, prm[J_Z] * wz
        tx = -prm[KR_X] * 0.5 * (e21 - e12) - prm[KW_X] * wx + (wy * jwz - wz * jwy)
        ty = -prm[KR_Y] * 0.5 * (e02 - e20) - prm[KW_Y] * wy + (wz * jwx - wx * jwz)
        tz = -prm[KR_Z] * 0.5 * (e10 - e01) - prm[KW_Z] * wz + (wx * jwy - wy * jwx)
        # mixer with priorities: roll/pitch, collective, yaw
        f_max = prm[F_MAX]
        lo_rp, hi_rp = np.inf, -np.inf
        for i in range(4):
            f[i] = tx * rp_t[0, i] + ty * rp_t[1, i]
            lo_rp, hi_rp = min(lo_rp, f[i]), max(hi_rp, f[i])
        shrink = min(1.0, f_max / max(hi_rp - lo_rp, 1e-12))
        for i in range(4):
            f[i] *= shrink
        share = _clip(collective * prm[SHARE], -lo_rp * shrink, f_max - hi_rp * shrink)
        lam = 1.0
        for i in range(4):
            f[i] += share
            fy_i = tz * yaw_pat[i]
            if abs(fy_i) > 1e-12:
                room = f_max - f[i] if fy_i > 0.0 else f[i]
                lam = min(lam, room / abs(fy_i))
        lam = max(lam, 0.0)
        # motors: exact first-order lag over the tick, mean thrust
        armed = mode <= 2
        spin_sum = 0.0
        t_sum, mx, my, mz = 0.0, 0.0, 0.0, 0.0
        for i in range(4):
            fi = _clip(f[i] + lam * tz * yaw_pat[i], 0.0, f_max)
            c = math.sqrt(fi / prm[KF]) if armed else 0.0
            c = _clip(c, 0.0, prm[W_MAX])
            d = speeds[n, i] - c
            if d < 0.0:
                e1, g1, g2 = prm[E_UP], prm[G1_UP], prm[G2_UP]
            else:
                e1, g1, g2 = prm[E_DOWN], prm[G1_DOWN], prm[G2_DOWN]
            thrust = prm[KF] * (c * c + 2.0 * c * d * g1 + d * d * g2)
            speeds[n, i] = c + d * e1
            spin_sum += abs(speeds[n, i])
            t_sum += thrust * alloc_t[i, 0]
            mx += thrust * alloc_t[i, 1]
            my += thrust * alloc_t[i, 2]
            mz += thrust * alloc_t[i, 3]
        # world wrench: T b3 + rotor drag, R tau
        bzx, bzy, bzz = rot[0, 2], rot[1, 2], rot[2, 2]
        v_ax = vx * bzx + vy * bzy + vz * bzz
        k_drag = -prm[ROTOR_DRAG] * spin_sum
        out[n, 0] = t_sum * bzx + k_drag * (vx - v_ax * bzx)
        out[n, 1] = t_sum * bzy + k_drag * (vy - v_ax * bzy)
        out[n, 2] = t_sum * bzz + k_drag * (vz - v_ax * bzz)
        for r in range(3):
            out[n, 3 + r] = rot[r, 0] * mx + rot[r, 1] * my + rot[r, 2] * mz
    return min_z
