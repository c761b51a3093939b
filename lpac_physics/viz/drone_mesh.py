"""A drone's geoms as triangle meshes in the body frame, merged into one mesh per material.

A browser draws each mesh with a draw call of its own. Drawn geom by geom, 32 X500s are 416
draw calls, and on a machine without a GPU (WebGL on the CPU, SwiftShader) their per-call cost
made each redraw of the paper's world take 0.26 s of CPU, 0.09 s with the drones hidden
(headless Chromium at 900 x 600 on 2 cores). Merged by colour and
opacity they are 3 calls per drone.

``Triangles`` carry their own vertex normals (flat faces on boxes and caps, smooth sides on
cylinders and spheres), wound counter-clockwise seen from outside, as three.js culls the back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lpac_physics.viz.scene_geometry import GeomShape

ROUND_SEGMENTS = 8  # around a cylinder or sphere: drones are ~30 px wide in a world view
SPHERE_RINGS = 6  # from pole to pole


@dataclass(frozen=True)
class Triangles:
    """``vertices`` (V, 3) and unit ``normals`` (V, 3) float32, ``faces`` (F, 3) uint32."""

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray

    def transformed(self, matrix: np.ndarray) -> Triangles:
        """The same triangles moved by a rigid 4 x 4 transform."""
        r, t = matrix[:3, :3], matrix[:3, 3]
        return Triangles((self.vertices @ r.T + t).astype(np.float32),
                         (self.normals @ r.T).astype(np.float32), self.faces)  # fmt: skip


def merge(parts: Sequence[Triangles]) -> Triangles:
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Triangles(
        np.concatenate([p.vertices for p in parts]).astype(np.float32),
        np.concatenate([p.normals for p in parts]).astype(np.float32),
        np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=True)]).astype(
            np.uint32
        ),
    )


def box(half: Sequence[float]) -> Triangles:
    """An axis-aligned box of half extents ``half``, 4 vertices per face (flat normals)."""
    hx, hy, hz = half
    vertices, normals, faces = [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]  # u x v = +n
            if sign < 0:
                u, v = v, u  # keep u x v = n, so the quad is counter-clockwise from outside
            base = len(vertices)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                vertices.append((n + a * u + b * v) * (hx, hy, hz))
                normals.append(n)
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return Triangles(np.asarray(vertices, np.float32), np.asarray(normals, np.float32),
                     np.asarray(faces, np.uint32))  # fmt: skip


def cylinder(radius: float, half_length: float, segments: int = ROUND_SEGMENTS) -> Triangles:
    """A closed cylinder along z: smooth sides, flat caps."""
    a = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(segments)], axis=1)
    low, high = ring * radius - (0, 0, half_length), ring * radius + (0, 0, half_length)
    k, k1 = np.arange(segments), (np.arange(segments) + 1) % segments
    side = Triangles(np.concatenate([low, high]), np.concatenate([ring, ring]),
                     np.concatenate([np.stack([k, k1, segments + k1], 1),
                                     np.stack([k, segments + k1, segments + k], 1)]))  # fmt: skip
    caps = []
    for z, sign in ((half_length, 1.0), (-half_length, -1.0)):
        rim = ring * radius + (0, 0, z)
        centre = np.array([[0.0, 0.0, z]])
        tri = np.stack([np.zeros(segments, int), 1 + k, 1 + k1], 1)
        caps.append(Triangles(np.concatenate([centre, rim]),
                              np.tile((0.0, 0.0, sign), (segments + 1, 1)),
                              tri if sign > 0 else tri[:, [0, 2, 1]]))  # fmt: skip
    return merge([side, *caps])


def ellipsoid(radii: Sequence[float], segments: int = ROUND_SEGMENTS,
              rings: int = SPHERE_RINGS) -> Triangles:  # fmt: skip
    """A UV sphere scaled to semi-axes ``radii`` (normals of the scaled surface)."""
    theta = np.pi * np.arange(rings + 1) / rings  # from the north pole
    phi = 2 * np.pi * np.arange(segments) / segments
    t, p = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    r = np.asarray(radii, float)
    normals = unit / r
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = i * segments + j, i * segments + (j + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3),
                            np.stack([a, d, b], -1).reshape(-1, 3)])  # fmt: skip
    v = unit * r
    edges = v[faces[:, 1:]] - v[faces[:, :1]]
    area = np.linalg.norm(np.cross(edges[:, 0], edges[:, 1]), axis=1)
    return Triangles(v.astype(np.float32), normals.astype(np.float32),
                     faces[area > 1e-12].astype(np.uint32))  # the poles' empty triangles dropped


def mesh(vertices: np.ndarray, faces: np.ndarray) -> Triangles:
    """A given mesh with area-weighted vertex normals."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    face_normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, f[:, corner], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.tile((0.0, 0.0, 1.0), (len(v), 1)),
                        where=length > 0)  # fmt: skip
    return Triangles(v.astype(np.float32), normals.astype(np.float32), f.astype(np.uint32))


def shape_triangles(shape: GeomShape, segments: int = ROUND_SEGMENTS,
                    rings: int = SPHERE_RINGS) -> Triangles:  # fmt: skip
    """One geom in the body frame. Capsules are drawn as cylinders of their full length (the
    rounded ends are under a centimetre here)."""
    s = shape.size
    if shape.kind == "box":
        local = box(s)
    elif shape.kind in ("cylinder", "capsule"):
        local = cylinder(s[0], s[1] + (s[0] if shape.kind == "capsule" else 0.0), segments)
    elif shape.kind == "sphere":
        local = ellipsoid((s[0],) * 3, segments, rings)
    elif shape.kind == "ellipsoid":
        local = ellipsoid(s, segments, rings)
    elif shape.kind == "mesh":
        local = mesh(shape.vertices, shape.faces)
    else:
        raise ValueError(f"unknown shape kind {shape.kind!r}")
    return local.transformed(shape.transform())


def merged_by_material(
    shapes: Sequence[GeomShape],
) -> list[tuple[tuple[float, float, float, float], Triangles]]:
    """The shapes' triangles, one merged mesh per distinct rgba, in order of first use."""
    groups: dict[tuple[float, float, float, float], list[Triangles]] = {}
    for shape in shapes:
        groups.setdefault(tuple(shape.rgba), []).append(shape_triangles(shape))
    return [(rgba, merge(parts)) for rgba, parts in groups.items()]
