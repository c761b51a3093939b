"""Opt-in rendered downward camera images: MuJoCo draws the importance field as the ground
texture and renders it from a drone's camera pose, headless.

Not on the hot path: sensing uses the geometric footprint (``camera.camera_footprints``); this
module exists to check that footprint against what a rendering camera with the same pose and
field of view sees, and to look at. It makes its own OpenGL context without a display, EGL
(Mesa's, software-rendered by llvmpipe on a machine without a GPU: Debian packages libegl1,
libgl1-mesa-dri) or OSMesa (libosmesa6), whatever ``MUJOCO_GL`` said when MuJoCo was imported,
and raises with those package names when it cannot.

The scene is one plane spanning the world with the field as a 2D texture, one texel per cell,
grey level Phi / max Phi. The material is emissive with every light and the headlight off, so a
pixel's grey level is the texture's (bilinear filtering between texels), not a shading of it.
The camera follows the conventions of ``camera``: its frame's columns are image right, image up
and minus the optical axis, which is MuJoCo's camera frame, and its vertical field of view is
``CameraParams.fov_deg`` (the image is square). MuJoCo renders no ground beyond the plane and
knows no depth limit: ``pixel_ground`` says which pixels lie within ``max_depth_m``.
"""

from __future__ import annotations

import importlib

import numpy as np

from lpac_physics.physics._mujoco import mujoco
from lpac_physics.physics.camera import CameraParams
from lpac_physics.world.field import ImportanceField

_NEAR_M = 0.05  # m; MuJoCo's near clip is this fraction of the extent, kept small
GL_BACKENDS = ("egl", "osmesa")  # headless OpenGL contexts of the mujoco package


def ground_texture(grid: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 image of a field.values[i, j] (x cells i, y cells j): row 0 is the top
    (largest y), as MuJoCo lays a 2D texture on a plane; grey = round(255 grid / max)."""
    g = np.asarray(grid, dtype=np.float64)
    peak = float(g.max())
    level = np.round(255.0 * g / peak) if peak > 0 else np.zeros_like(g)
    return np.repeat(level.T[::-1, :, None], 3, axis=2).astype(np.uint8)


def pixel_ground(
    position_m: np.ndarray, rotation_wc: np.ndarray, camera: CameraParams, size_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """Where each pixel centre's ray meets the ground (pinhole model): points (S, S, 2) m, row 0
    at the image top, and (S, S) bool, the ray goes down and meets the ground within the
    camera's depth limit (``max_depth_m`` along the optical axis)."""
    t = camera.half_fov_tan
    centres = (np.arange(size_px) + 0.5) / size_px * 2.0 - 1.0
    x_n, y_n = np.meshgrid(centres * t, -centres * t)  # image right, image up (row 0 on top)
    rays_c = np.stack([x_n, y_n, -np.ones_like(x_n)], axis=-1)  # axis component 1 (depth)
    rays = rays_c @ np.asarray(rotation_wc, dtype=np.float64).T
    c = np.asarray(position_m, dtype=np.float64)
    down = rays[..., 2] < 0
    depth = np.where(down, -c[2] / np.where(down, rays[..., 2], -1.0), np.inf)
    points = c[:2] + depth[..., None] * rays[..., :2]
    return points, down & (depth <= camera.max_depth_m)


def sample_grid(grid: np.ndarray, resolution_m: float, points_m: np.ndarray) -> np.ndarray:
    """grid / max at the cells under ``points_m`` (..., 2); 0 outside the world."""
    g = np.asarray(grid, dtype=np.float64)
    peak = float(g.max()) or 1.0
    p = np.asarray(points_m, dtype=np.float64)
    finite = np.isfinite(p).all(axis=-1, keepdims=True)
    ij = np.floor(np.where(finite, p, -1.0) / resolution_m).astype(np.int64)
    inside = (ij >= 0).all(axis=-1) & (ij[..., 0] < g.shape[0]) & (ij[..., 1] < g.shape[1])
    i, j = np.where(inside, ij[..., 0], 0), np.where(inside, ij[..., 1], 0)
    return np.where(inside, g[i, j] / peak, 0.0)


class GroundRenderer:
    """Renders ``grid`` (a field's, by default ``field.values``) as seen by ``camera`` from given
    poses, ``size_px`` x ``size_px`` grey images in [0, 1]. Build once, render many poses."""

    def __init__(
        self,
        field: ImportanceField,
        camera: CameraParams,
        size_px: int = 128,
        grid: np.ndarray | None = None,
        gl: str = "egl",
    ) -> None:
        if size_px < 1:
            raise ValueError(f"size_px must be >= 1, got {size_px}")
        if gl not in GL_BACKENDS:
            raise ValueError(f"gl must be one of {', '.join(GL_BACKENDS)}, got {gl!r}")
        g = field.values if grid is None else np.asarray(grid)
        if g.shape != field.values.shape:
            raise ValueError(f"grid must have the field's shape {field.values.shape}, got "
                             f"{g.shape}")  # fmt: skip
        self.camera, self.size_px = camera, int(size_px)
        sx, sy = field.size_m
        spec = mujoco.MjSpec()
        spec.stat.extent = max(sx, sy)
        spec.visual.map.znear = _NEAR_M / spec.stat.extent
        spec.visual.headlight.active = 0
        spec.visual.headlight.ambient = [0.0, 0.0, 0.0]
        spec.visual.headlight.diffuse = [0.0, 0.0, 0.0]
        spec.visual.global_.offwidth = spec.visual.global_.offheight = self.size_px
        texture = ground_texture(g)
        tex = spec.add_texture(name="idf", type=mujoco.mjtTexture.mjTEXTURE_2D, width=g.shape[0],
                               height=g.shape[1], nchannel=3)  # fmt: skip
        tex.data = texture.tobytes()
        material = spec.add_material(name="idf", emission=1.0, specular=0.0, shininess=0.0,
                                     reflectance=0.0, rgba=[1.0, 1.0, 1.0, 1.0])  # fmt: skip
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "idf"
        material.texrepeat = [1.0, 1.0]
        material.texuniform = False
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[sx / 2, sy / 2, 1.0],
                                pos=[sx / 2, sy / 2, 0.0], material="idf")  # fmt: skip
        rig = spec.worldbody.add_body(name="camera", mocap=True)
        rig.add_camera(name="down", fovy=camera.fov_deg)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        try:
            self._gl = importlib.import_module(f"mujoco.{gl}").GLContext(self.size_px,
                                                                         self.size_px)
            self._gl.make_current()
        except Exception as err:  # ImportError, RuntimeError, OpenGL errors: no context
            raise RuntimeError(
                f"no headless OpenGL context ({gl}: {err}); install Mesa's EGL (Debian: "
                "apt-get install libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6, gl='osmesa')"
            ) from err
        self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(self.model, maxgeom=10)
        self._option = mujoco.MjvOption()
        self._view = mujoco.MjvCamera()
        self._view.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._view.fixedcamid = 0
        self._rect = mujoco.MjrRect(0, 0, self.size_px, self.size_px)
        self._rgb = np.empty((self.size_px, self.size_px, 3), dtype=np.uint8)

    def render(self, position_m: np.ndarray, rotation_wc: np.ndarray) -> np.ndarray:
        """(S, S) grey levels in [0, 1] (row 0 at the image top) seen from the camera at
        ``position_m`` (3,) with camera-to-world rotation ``rotation_wc`` (3, 3)."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.asarray(rotation_wc, dtype=np.float64).ravel())
        self.data.mocap_pos[0] = position_m
        self.data.mocap_quat[0] = quat
        mujoco.mj_forward(self.model, self.data)
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._view,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)  # fmt: skip
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        return self._rgb[::-1, :, 0] / 255.0  # OpenGL's row 0 is the bottom

    def close(self) -> None:
        self._context.free()
        self._gl.free()

    def __enter__(self) -> GroundRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
