"""Camera footprints: vectorised half-plane rasterisation vs a per-cell pinhole projection, the
level case vs square_footprints, and the effects of altitude, tilt and the depth limit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lpac_physics.physics.camera import (
    CameraParams,
    camera_footprints,
    camera_rotations,
    gimbal_rotations,
    rotations_from_quaternions,
)
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.sensing.footprint import square_footprints

CAM = CameraParams(1.6, mount="body")  # the tests below project from the rotations given


def cells(robots, cols, lo, hi, robot: int) -> set[tuple[int, int]]:
    out = set()
    for r, c, a, b in zip(robots, cols, lo, hi, strict=True):
        if r == robot:
            out.update((int(c), int(j)) for j in range(a, b))
    return out


def brute_force(position, rotation, camera, res, window=300) -> set[tuple[int, int]]:
    """Cells whose centre projects inside the square image (pinhole model), depth <= max."""
    cx, cy = np.floor(position[:2] / res).astype(int)
    i, j = np.meshgrid(np.arange(cx - window, cx + window), np.arange(cy - window, cy + window),
                       indexing="ij")  # fmt: skip
    g = np.stack([(i + 0.5) * res, (j + 0.5) * res, np.zeros(i.shape)], axis=-1) - position
    cam = g @ rotation  # components along r, u, b3
    depth = -cam[..., 2]
    t = camera.half_fov_tan
    seen = (depth > 0) & (depth <= camera.max_depth_m)
    seen &= (np.abs(cam[..., 0]) <= t * depth) & (np.abs(cam[..., 1]) <= t * depth)
    return {(int(a), int(b)) for a, b in zip(i[seen], j[seen], strict=True)}


def test_random_poses_match_the_pinhole_brute_force():
    rng = np.random.default_rng(3)
    n = 12
    positions = np.column_stack([rng.uniform(100, 400, (n, 2)), rng.uniform(3, 45, n)])
    euler = np.column_stack([rng.uniform(-40, 40, (n, 2)), rng.uniform(-180, 180, n)])
    rotations = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    camera = CameraParams(half_fov_tan=1.6, max_depth_m=60.0)
    for res in (1.0, 2.0):
        out = camera_footprints(positions, rotations, camera, res)
        for k in range(n):
            assert cells(*out, k) == brute_force(positions[k], rotations[k], camera, res), k


def test_level_drone_at_cruise_altitude_equals_the_square_footprint():
    rng = np.random.default_rng(4)
    xy = rng.uniform(50, 900, (16, 2))
    xy[:5] = np.round(xy[:5]) + 0.5  # exact ties: both round half up
    positions = np.column_stack([xy, np.full(16, 20.0)])
    level = np.repeat(np.eye(3)[None], 16, axis=0)
    for res in (1.0, 2.0, 0.5):
        got = camera_footprints(positions, level, CAM, res)
        want = square_footprints(xy, 64.0, res)
        for k in range(16):
            assert cells(*got, k) == cells(*want, k), (res, k)
    assert len(cells(*camera_footprints(positions, level, CAM, 1.0), 0)) == 64 * 64


def test_altitude_scales_the_footprint_and_tilt_moves_it():
    p = np.array([[500.0, 500.0, 10.0], [500.0, 500.0, 30.0]])
    level = np.repeat(np.eye(3)[None], 2, axis=0)
    out = camera_footprints(p, level, CAM, 1.0)
    assert len(cells(*out, 0)) == 32 * 32 and len(cells(*out, 1)) == 96 * 96
    # pitch nose-down by 20 deg (positive about body y, as when flying towards +x): the belly
    # camera looks backwards, so the view shifts to -x, grows, and is a trapezoid wider at its
    # far (-x) edge
    # (depth limit out of the way: the default one cuts the far edge, see the next test)
    pitch = Rotation.from_euler("y", 20, degrees=True).as_matrix()[None]
    deep = CameraParams(1.6, max_depth_m=100.0)
    tilted = cells(*camera_footprints(p[:1] + np.array([0, 0, 10.0]), pitch, deep, 1.0), 0)
    xs = np.array([c for c, _ in tilted])
    assert xs.mean() < 500 - 5
    widths = {c: sum(1 for cc, _ in tilted if cc == c) for c in (xs.min() + 2, xs.max() - 2)}
    assert widths[xs.min() + 2] > widths[xs.max() - 2]
    assert len(tilted) > 64 * 64


def test_the_default_depth_limit_bounds_tilted_footprints_at_cruise_altitude():
    # without it a 27 deg tilt (a 5 m/s^2 acceleration) sees to near the horizon
    p = np.array([[500.0, 500.0, 20.0]])
    areas = {}
    for camera in (CAM, CameraParams(1.6, max_depth_m=100.0)):
        areas[camera.max_depth_m] = [
            len(cells(*camera_footprints(p, Rotation.from_euler("y", deg, degrees=True)
                                         .as_matrix()[None], camera, 1.0), 0))
            for deg in range(0, 36, 1)
        ]  # fmt: skip
    print(f"cells vs tilt 0..35 deg: {areas}")
    assert max(areas[CAM.max_depth_m]) <= 1.3 * 64 * 64
    assert max(areas[100.0]) > 8 * 64 * 64


def test_upside_down_or_far_cameras_see_nothing():
    flipped = Rotation.from_euler("x", 180, degrees=True).as_matrix()[None]
    out = camera_footprints(np.array([[100.0, 100.0, 20.0]]), flipped, CAM, 1.0)
    assert len(out[0]) == 0
    far = camera_footprints(np.array([[100.0, 100.0, 150.0]]), np.eye(3)[None], CAM, 1.0)
    assert len(far[0]) == 0
    below = camera_footprints(np.array([[100.0, 100.0, -1.0]]), np.eye(3)[None], CAM, 1.0)
    assert len(below[0]) == 0


def test_looking_at_the_horizon_is_cut_by_the_depth_limit():
    side = Rotation.from_euler("y", 80, degrees=True).as_matrix()[None]
    p = np.array([[500.0, 500.0, 20.0]])
    camera = CameraParams(1.6, max_depth_m=50.0)
    got = cells(*camera_footprints(p, side, camera, 1.0), 0)
    assert got == brute_force(p[0], side[0], camera, 1.0, window=200)
    assert got and max(c for c, _ in got) < 500 + 200


def test_for_footprint_and_fov():
    cam = CameraParams.for_footprint(64.0, 20.0)
    assert cam.half_fov_tan == pytest.approx(1.6)
    assert cam.fov_deg == pytest.approx(115.989, abs=1e-3)
    with pytest.raises(ValueError, match="half_fov_tan"):
        CameraParams(half_fov_tan=0.0)


def test_quaternion_rotations_match_scipy():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(20, 4))
    xyzw = np.roll(q, -1, axis=1)
    np.testing.assert_allclose(
        rotations_from_quaternions(q), Rotation.from_quat(xyzw).as_matrix(), atol=1e-12
    )


def tilts() -> np.ndarray:
    """Body rotations (7, 3, 3): level, pitched and rolled 10 to 35 deg, and a mix with yaw."""
    eulers = [(0, 0, 0), (0, 20, 0), (0, -35, 0), (25, 0, 0), (-10, 15, 0), (20, 30, 0),
              (0, 27, 0)]  # fmt: skip
    return Rotation.from_euler("xyz", eulers, degrees=True).as_matrix()


def test_a_gimbal_camera_sees_the_level_footprint_whatever_the_tilt():
    # at cruise altitude, yaw 0 (the tracker's yaw hold): the paper's 64 m square, cell for cell
    n = len(tilts())
    p = np.column_stack([np.full(n, 500.3), np.full(n, 400.7), np.full(n, 20.0)])
    gimbal = CameraParams(1.6, mount="gimbal")
    got = camera_footprints(p, gimbal_rotations(tilts()), gimbal, 1.0)
    want = square_footprints(p[:, :2], 64.0, 1.0)
    for k in range(n):
        assert cells(*got, k) == cells(*want, k), k
    # with a heading the square turns with the body (its area stays 64 x 64 m)
    yawed = Rotation.from_euler("zyx", [[30, 20, 5]], degrees=True).as_matrix()
    turned = cells(*camera_footprints(p[:1], gimbal_rotations(yawed), gimbal, 1.0), 0)
    assert turned != cells(*want, 0) and abs(len(turned) / 64**2 - 1) < 0.02


def test_a_body_fixed_camera_footprint_changes_with_tilt():
    n = len(tilts())
    p = np.column_stack([np.full(n, 500.3), np.full(n, 400.7), np.full(n, 20.0)])
    body = CameraParams(1.6, mount="body")
    rot = camera_rotations(tilts(), body)
    np.testing.assert_array_equal(rot, tilts())
    got = camera_footprints(p, rot, body, 1.0)
    level = cells(*got, 0)
    areas = [len(cells(*got, k)) for k in range(n)]
    print(f"body-fixed camera cells at the tilts {areas} (level {64 * 64})")
    assert level == cells(*square_footprints(p[:1, :2], 64.0, 1.0), 0)
    assert all(cells(*got, k) != level for k in range(1, n))


def test_gimbal_rotations_keep_only_the_heading():
    rng = np.random.default_rng(6)
    yaw = rng.uniform(-180, 180, 20)
    euler = np.column_stack([yaw, rng.uniform(-40, 40, (20, 2))])  # intrinsic z, then y, x
    body = Rotation.from_euler("ZYX", euler, degrees=True).as_matrix()
    want = Rotation.from_euler("z", yaw[:, None], degrees=True).as_matrix()
    np.testing.assert_allclose(gimbal_rotations(body), want, atol=1e-12)
    assert camera_rotations(body, PhysicsConfig().camera) is not body  # the default is the gimbal
    with pytest.raises(ValueError, match="mount"):
        CameraParams(1.6, mount="belly")


def test_the_default_camera_sees_the_scenarios_square_from_the_cruise_altitude():
    from lpac_physics.config import Scenario

    physics = PhysicsConfig()
    side = 2.0 * physics.camera.half_fov_tan * physics.cruise_altitude_m
    assert side == pytest.approx(Scenario().sensor.fov_m) and side == pytest.approx(64.0)
