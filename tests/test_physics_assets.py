"""Every MJCF scene under lpac_physics/assets/ loads and steps without a MuJoCo warning; the
quadrotor asset agrees with VehicleParams (the numbers the controller and the rotor model use)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lpac_physics.physics.scene import ASSETS_DIR, build_swarm_spec, compile_swarm
from lpac_physics.physics.vehicle import VehicleParams

ASSETS = ASSETS_DIR
SCENES = sorted(ASSETS.glob("**/scene*.xml"))


def warnings_of(data: mujoco.MjData) -> dict[str, int]:
    return {
        mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number
    }


def test_there_is_a_scene():
    assert SCENES, f"no scene*.xml under {ASSETS}"


@pytest.mark.parametrize("path", SCENES, ids=lambda p: str(p.relative_to(ASSETS)))
def test_scene_steps_without_warnings_from_every_keyframe(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    for key in range(max(model.nkey, 1)):
        if model.nkey:
            mujoco.mj_resetDataKeyframe(model, data, key)
        mujoco.mj_step(model, data, nstep=1000)
        assert np.isfinite(data.qpos).all()
        assert warnings_of(data) == {}, f"{path.name} keyframe {key}: {warnings_of(data)}"


def test_hover_keyframe_holds_with_the_hover_thrust():
    model = mujoco.MjModel.from_xml_path(str(ASSETS / "quadrotor" / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    body = model.body("x500").id
    data.xfrc_applied[body, 2] = VehicleParams().hover_thrust_n
    z0 = data.qpos[2]
    mujoco.mj_step(model, data, nstep=500)
    assert abs(data.qpos[2] - z0) < 1e-6
    assert warnings_of(data) == {}


def test_quadrotor_asset_matches_vehicle_params():
    v = VehicleParams()
    model = mujoco.MjModel.from_xml_path(str(ASSETS / "quadrotor" / "quadrotor.xml"))
    body = model.body("x500")
    assert body.mass[0] == pytest.approx(v.mass_kg, rel=1e-6)
    np.testing.assert_allclose(body.inertia, v.inertia_kgm2, rtol=1e-6)
    np.testing.assert_allclose(model.geom("hull").size, v.hull_half_m)
    for i, (x, y) in enumerate(v.rotor_xy_m):
        np.testing.assert_allclose(model.site(f"rotor_{i}").pos[:2], (x, y))
    assert model.body_pos[body.id][2] == pytest.approx(v.rest_height_m)
    # standing on the skids: the hull's bottom face touches z = 0
    hull = model.geom("hull")
    assert v.rest_height_m + hull.pos[2] - hull.size[2] == pytest.approx(0.0, abs=1e-9)
    # IMU site, downward camera with the documented field of view
    assert model.site("imu").id >= 0 and model.site("camera").id >= 0
    assert model.cam("down").fovy[0] == pytest.approx(115.989, abs=1e-3)
    assert model.ngeom >= 2 and model.nu == 0  # rotor forces are not actuators


def test_built_swarm_scene_steps_without_warnings():
    v = VehicleParams()
    starts = np.array([[5.0 + 2.0 * i, 5.0 + 1.5 * (i % 3)] for i in range(12)])
    for visuals in (False, True):
        spec = build_swarm_spec(starts, (60.0, 40.0), 0.002, v.rest_height_m, visuals=visuals)
        model, layout = compile_swarm(spec, len(starts))
        data = mujoco.MjData(model)
        mujoco.mj_step(model, data, nstep=500)
        assert warnings_of(data) == {}
        assert layout.num_drones == 12
        # everyone still stands where it started (4 box-plane contacts each)
        np.testing.assert_allclose(data.qpos.reshape(12, 7)[:, :2], starts, atol=1e-6)
        assert data.ncon == 4 * 12
