"""The opt-in rendered camera image (MuJoCo, headless EGL) agrees with the geometry: the grey
levels are the importance field under each pixel's ray, and the footprint polygon drawn on the
ground is seen exactly where the camera's frustum is."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_physics_camera import cells

from lpac_physics.config import load_scenario
from lpac_physics.physics.camera import CameraParams, camera_footprints, gimbal_rotations
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.render import GroundRenderer, pixel_ground, sample_grid
from lpac_physics.sim.worlds import build_field, scenario_rngs

ROOT = Path(__file__).resolve().parents[1]
SIZE = 128  # px: 2 px per metre at 20 m, so each cell of the 64 m footprint is ~4 pixels
CAMERA = PhysicsConfig().camera
# (position, body roll/pitch/yaw in degrees, mount)
POSES = [((120.3, 90.7, 20.0), (0, 0, 0), "gimbal"),
         ((100.0, 130.0, 20.0), (10, 25, 30), "body"),
         ((60.0, 60.0, 22.0), (5, -15, 40), "gimbal")]  # fmt: skip


@pytest.fixture(scope="module")
def field():
    scenario = load_scenario(ROOT / "scenarios" / "px4-demo.toml")
    return build_field(scenario, scenario_rngs(scenario.seed)[0])


def camera_rotation(euler_deg, mount: str) -> np.ndarray:
    body = Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    return gimbal_rotations(body[None])[0] if mount == "gimbal" else body


def renderer(field, camera: CameraParams, grid=None) -> GroundRenderer:
    try:
        return GroundRenderer(field, camera, SIZE, grid=grid)
    except RuntimeError as err:  # no headless OpenGL on this machine
        pytest.skip(str(err))


@pytest.mark.parametrize(("position", "euler", "mount"), POSES)
def test_the_rendered_image_is_the_field_under_each_pixel(field, position, euler, mount):
    p, rot = np.array(position), camera_rotation(euler, mount)
    with renderer(field, CAMERA) as r:
        image = r.render(p, rot)
    points, valid = pixel_ground(p, rot, CAMERA, SIZE)
    want = sample_grid(field.values, field.resolution_m, points)
    error = np.abs(image - want)[valid]
    print(f"{mount} {euler}: {valid.mean():.3f} of the pixels within the depth limit; |rendered "
          f"- field| mean {error.mean():.4f}, 99th percentile {np.percentile(error, 99):.4f}, "
          f"max {error.max():.3f} (grey levels, field max = 1)")  # fmt: skip
    # bilinear texture filtering against the cell value: off only across cell edges
    assert error.mean() < 0.01 and np.percentile(error, 99) < 0.05 and error.max() < 0.15
    assert image.std() > 0.05  # the image has structure (a blank one would fail above too)


@pytest.mark.parametrize(("position", "euler", "mount"), POSES)
def test_the_footprint_drawn_on_the_ground_fills_exactly_the_frustum(field, position, euler, mount):
    # Paint the footprint's cells white, look with a camera 30 % wider: the white region must be
    # the pixels whose rays lie in the real camera's frustum, except at its edges (cells are 1 m,
    # pixels ~0.4-0.6 m on the ground). The footprint of a drone 3 m away fails this by far.
    p, rot = np.array(position), camera_rotation(euler, mount)
    wide = dataclasses.replace(CAMERA, half_fov_tan=1.3 * CAMERA.half_fov_tan)
    t = CAMERA.half_fov_tan / wide.half_fov_tan
    centres = ((np.arange(SIZE) + 0.5) / SIZE * 2 - 1)
    inside = (np.abs(centres)[None, :] <= t) & (np.abs(centres)[:, None] <= t)
    _, within_depth = pixel_ground(p, rot, wide, SIZE)
    expected = inside & within_depth
    mismatch = {}
    for label, at in (("true pose", p), ("3 m off", p + np.array([3.0, 0.0, 0.0]))):
        mask = np.zeros(field.values.shape)
        for c, j in cells(*camera_footprints(at[None], rot[None], CAMERA, 1.0), 0):
            if 0 <= c < mask.shape[0] and 0 <= j < mask.shape[1]:
                mask[c, j] = 1.0
        with renderer(field, wide, grid=mask) as r:
            white = r.render(p, rot) > 0.5
        mismatch[label] = float((white != expected)[within_depth].mean())
    print(f"{mount} {euler}: pixels where the painted footprint and the frustum disagree "
          f"{mismatch}")  # fmt: skip
    assert mismatch["true pose"] < 0.03
    assert mismatch["3 m off"] > 3 * mismatch["true pose"]


def test_a_flying_drone_renders_what_it_senses(field):
    # a body-fixed camera on a drone speeding up (tilted), pose from the swarm: the cells it
    # senses, painted on the ground, fill its rendered view (an exact GPS, as footprints are
    # mapped at the GPS position)
    from lpac_physics.physics.gps import GpsParams
    from lpac_physics.physics.params import PhysicsConfig
    from lpac_physics.physics.swarm import MujocoSwarm

    exact = GpsParams(noise_sigma_m=0.0, bias_sigma_m=0.0)
    config = PhysicsConfig(camera=CameraParams(1.6, mount="body"), gps=exact)
    swarm = MujocoSwarm(np.array([[60.0, 60.0]]), field.size_m, 0.2, 5.0, config)
    swarm.takeoff()
    for _ in range(3):
        swarm.step(np.array([[5.0, 0.0]]))
    p, rot = swarm.camera_pose(0)
    tilt = np.degrees(np.arccos(rot[2, 2]))
    mask = np.zeros(field.values.shape)
    robots, cols, lo, hi = swarm.footprints(field.resolution_m)
    for c, a, b in zip(cols, lo, hi, strict=True):
        mask[c, max(a, 0) : max(b, 0)] = 1.0
    with renderer(field, config.camera, grid=mask) as r:
        white = r.render(p, rot) > 0.5
    _, valid = pixel_ground(p, rot, config.camera, SIZE)
    print(f"tilt {tilt:.1f} deg: {white[valid].mean():.4f} of the view within the depth limit "
          f"is sensed, {white[~valid].mean() if (~valid).any() else 0:.4f} beyond it")  # fmt: skip
    assert tilt > 5.0 and robots.tolist() == [0] * len(robots)
    assert white[valid].mean() > 0.98
    assert not (~valid).any() or white[~valid].mean() < 0.05
