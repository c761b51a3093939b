"""The drone's geoms as triangles (``viz.drone_mesh``): closed, outward-wound surfaces of the
right size and volume, in the body frame, merged one mesh per material."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.viz.drone_mesh import (
    Triangles,
    box,
    cylinder,
    ellipsoid,
    merged_by_material,
    mesh,
    shape_triangles,
)
from lpac_physics.viz.scene_geometry import GeomShape, drone_shapes


def signed_volume(t: Triangles) -> float:
    """Divergence theorem: positive for a closed surface wound counter-clockwise outside."""
    v = t.vertices.astype(float)[t.faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def check_outward(t: Triangles, centre: np.ndarray) -> None:
    v = t.vertices.astype(float)
    f = t.faces
    face_normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert (np.linalg.norm(face_normal, axis=1) > 0).all(), "degenerate triangle"
    out = v[f].mean(axis=1) - centre
    assert (np.einsum("ij,ij->i", face_normal, out) > 0).all(), "a face is wound inward"
    assert (np.einsum("ij,ij->i", face_normal, t.normals[f].mean(axis=1)) > 0).all()
    np.testing.assert_allclose(np.linalg.norm(t.normals, axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize(
    ("tri", "extent", "volume", "rel"),
    [
        (box((0.1, 0.2, 0.3)), (0.1, 0.2, 0.3), 8 * 0.1 * 0.2 * 0.3, 1e-6),
        (cylinder(0.5, 0.25, 8), (0.5, 0.5, 0.25), 4 * np.sin(np.pi / 4) * 0.5**2 * 0.5, 1e-6),
        (ellipsoid((0.3, 0.2, 0.1), 32, 24), (0.3, 0.2, 0.1), 4 / 3 * np.pi * 0.006, 0.02),
    ],
    ids=["box", "cylinder", "ellipsoid"],
)
def test_primitives_are_closed_outward_surfaces_of_their_size(tri, extent, volume, rel) -> None:
    check_outward(tri, np.zeros(3))
    np.testing.assert_allclose(np.abs(tri.vertices).max(axis=0), extent, rtol=1e-6)
    assert signed_volume(tri) == pytest.approx(volume, rel=rel)  # an octagon's area x height


def test_a_given_mesh_gets_outward_vertex_normals() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    t = mesh(v, f)
    check_outward(t, v.mean(axis=0))
    assert signed_volume(t) == pytest.approx(1 / 6)


def test_a_shape_is_placed_by_its_pose_and_a_capsule_by_its_full_length() -> None:
    half = np.sqrt(0.5)
    capsule = GeomShape("arm", "capsule", (0.01, 0.1), (0.2, 0.0, 0.05),
                        (half, 0.0, half, 0.0), (1, 1, 1, 1))  # fmt: skip  # z axis along x
    t = shape_triangles(capsule)
    np.testing.assert_allclose(t.vertices.min(axis=0), [0.2 - 0.11, -0.01, 0.04], atol=1e-6)
    np.testing.assert_allclose(t.vertices.max(axis=0), [0.2 + 0.11, 0.01, 0.06], atol=1e-6)
    check_outward(t, np.array([0.2, 0.0, 0.05]))


def test_the_x500_is_three_meshes_one_per_material() -> None:
    shapes = drone_shapes()
    groups = merged_by_material(shapes)
    assert [rgba for rgba, _ in groups] == list(dict.fromkeys(s.rgba for s in shapes))
    assert len(groups) == 3 < len(shapes)
    for rgba, tri in groups:
        members = [shape_triangles(s) for s in shapes if s.rgba == rgba]
        assert len(tri.faces) == sum(len(m.faces) for m in members)
        np.testing.assert_array_equal(tri.vertices, np.concatenate([m.vertices for m in members]))
        assert tri.faces.max() == len(tri.vertices) - 1
        assert signed_volume(tri) == pytest.approx(sum(signed_volume(m) for m in members))
        assert signed_volume(tri) > 0
