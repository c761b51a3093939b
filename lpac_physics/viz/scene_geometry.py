"""The drone's look, read from its MJCF: each visual geom as a primitive shape in the body frame.

MuJoCo compiles the model (``fromto`` capsules become a centre, an orientation and a half
length), so the shapes are exactly what MuJoCo's own renderer draws. Collision geoms (group 3,
the one hull box) are left out when the model has visual geoms.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

COLLISION_GROUP = 3
SHAPE_KINDS = ("box", "cylinder", "capsule", "sphere", "ellipsoid", "mesh")


@dataclass(frozen=True)
class GeomShape:
    """One geom of the drone body, in the body frame (m).

    ``size`` is MuJoCo's: box half extents; cylinder/capsule (radius, half length along z);
    sphere (radius,); ellipsoid semi-axes. A mesh carries its ``vertices`` (V, 3) and ``faces``
    (F, 3) in the geom frame.
    """

    name: str
    kind: str
    size: tuple[float, ...]
    pos_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    rgba: tuple[float, float, float, float]
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    def transform(self) -> np.ndarray:
        """4x4 geom-to-body transform."""
        w, x, y, z = self.quat_wxyz
        m = np.eye(4)
        m[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
        m[:3, 3] = self.pos_m
        return m


def drone_shapes(xml_path: Path | None = None, body: str | None = None) -> tuple[GeomShape, ...]:
    """Visual geoms of the drone body in ``xml_path`` (default: the shipped X500 model)."""
    from lpac_physics.physics._mujoco import mujoco
    from lpac_physics.physics.scene import DRONE_BODY, QUADROTOR_XML

    path = Path(xml_path) if xml_path is not None else QUADROTOR_XML
    if not path.is_file():
        raise FileNotFoundError(
            f"drone model not found: {path}; pass the path of an MJCF drone model, or reinstall "
            "lpac-physics if the shipped one (lpac_physics/assets/quadrotor) is missing"
        )
    model = mujoco.MjModel.from_xml_path(str(path))
    body_name = body or DRONE_BODY
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body_id < 0:
        raise ValueError(f"{path} has no body {body_name!r}; pass the drone's body name")
    mine = np.flatnonzero(model.geom_bodyid == body_id)
    visual = mine[model.geom_group[mine] != COLLISION_GROUP]
    chosen = visual if len(visual) else mine
    kinds = {
        mujoco.mjtGeom.mjGEOM_BOX: "box",
        mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
        mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
        mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
        mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
        mujoco.mjtGeom.mjGEOM_MESH: "mesh",
    }
    sizes_used = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1, "ellipsoid": 3, "mesh": 3}
    shapes = []
    for g in chosen:
        kind = kinds.get(mujoco.mjtGeom(model.geom_type[g]))
        if kind is None:
            continue  # planes, height fields: nothing a drone is made of
        vertices = faces = None
        if kind == "mesh":
            m = model.geom_dataid[g]
            v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
            f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
            vertices = model.mesh_vert[v0 : v0 + nv].astype(np.float32)
            faces = model.mesh_face[f0 : f0 + nf].astype(np.uint32)
        shapes.append(
            GeomShape(
                name=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}",
                kind=kind,
                size=tuple(float(s) for s in model.geom_size[g][: sizes_used[kind]]),
                pos_m=tuple(float(v) for v in model.geom_pos[g]),
                quat_wxyz=tuple(float(v) for v in model.geom_quat[g]),
                rgba=tuple(float(v) for v in model.geom_rgba[g]),
                vertices=vertices,
                faces=faces,
            )
        )
    if not shapes:
        raise ValueError(f"body {body_name!r} in {path} has no box, cylinder, capsule, sphere, "
                         "ellipsoid or mesh geom to draw")  # fmt: skip
    return tuple(shapes)


def shapes_extent_m(shapes: tuple[GeomShape, ...]) -> float:
    """Horizontal span of the shapes (m): the largest |x| or |y| reach, doubled."""
    reach = 0.0
    for s in shapes:
        r = max(s.size) if s.kind != "mesh" else float(np.abs(s.vertices[:, :2]).max())
        reach = max(reach, abs(s.pos_m[0]) + r, abs(s.pos_m[1]) + r)
    return 2.0 * reach
