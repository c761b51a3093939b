"""Meshcat commands for a ``SceneSetup`` and a ``FrameUpdate`` (shared by the live viewer and
the replay). Scene paths:

  /meshcat/ground                 the importance field as a texture on a plane
  /meshcat/border                 the world's edge
  /meshcat/sensed/<tile>          the sensed area (each robot's colour), tile by tile
  /meshcat/drones/d<i>            drone i's pose; ./body its drawing scale; ./body/m<k> its
                                  geoms of material k, as one mesh
  /meshcat/voronoi, links, footprints, trajectories
  /meshcat/warmup/tile, trail      specks drawn with the materials of a live frame (live only)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from meshcat import commands as mc
from meshcat import geometry as mg
from meshcat.path import Path

from lpac_physics.viz.drone_mesh import Triangles, merged_by_material
from lpac_physics.viz.frames import SENSED_Z_M, FrameUpdate, Lines, SceneSetup, Tile
from lpac_physics.viz.scene_geometry import GeomShape

ROOT = ("meshcat",)
NEAREST_FILTER = 1003  # three.js NearestFilter: sensed pixels stay crisp when zoomed in


def path(*parts: str) -> Path:
    return Path(ROOT + tuple(parts))


def _as_ext(obj: object) -> object:
    import msgpack
    import umsgpack

    if isinstance(obj, umsgpack.Ext):  # meshcat's packed numpy arrays
        return msgpack.ExtType(obj.type, obj.data)
    raise TypeError(f"cannot pack {type(obj).__name__} for Meshcat")


def pack(lowered: dict[str, Any]) -> bytes:
    """A lowered Meshcat command (``command.lower()``) as msgpack bytes, by the C ``msgpack``:
    the same bytes as meshcat's pure-Python ``umsgpack``, ~30x faster (packing was most of a
    live frame's cost)."""
    import msgpack

    return msgpack.packb(lowered, default=_as_ext)


def command_frames(command: Any) -> list[bytes]:
    """A Meshcat command as the three frames of meshcat's request: type, path, packed data."""
    data = command.lower()
    return [data["type"].encode(), data["path"].encode(), pack(data)]


class _Placed(mg.Geometry):
    """A three.js geometry given as a dict, placed by a fixed matrix (meshcat puts a geometry's
    intrinsic transform in its object's matrix)."""

    def __init__(self, data: dict[str, Any], matrix: np.ndarray) -> None:
        super().__init__()
        self.data, self.matrix = data, matrix

    def intrinsic_transform(self) -> np.ndarray:
        return self.matrix.T  # meshcat flattens it row by row; three.js reads columns

    def lower(self, object_data: Any) -> dict[str, Any]:
        return {"uuid": self.uuid, **self.data}


def _rgb_hex(rgba: tuple[float, ...]) -> int:
    r, g, b = (min(255, max(0, round(c * 255))) for c in rgba[:3])
    return (r << 16) | (g << 8) | b


def triangle_mesh(tri: Triangles, rgba: tuple[float, ...]) -> mg.Mesh:
    """Triangles with their own normals as a Meshcat mesh of one colour and opacity."""
    geom = _Placed({"type": "BufferGeometry", "data": {
        "attributes": {"position": mg.pack_numpy_array(tri.vertices.T),
                       "normal": mg.pack_numpy_array(tri.normals.T)},
        "index": mg.pack_numpy_array(tri.faces.T)}}, np.eye(4))  # fmt: skip
    return mg.Mesh(geom, mg.MeshLambertMaterial(color=_rgb_hex(rgba), opacity=float(rgba[3])))


def drone_objects(shapes: tuple[GeomShape, ...]) -> list[tuple[str, mg.Mesh]]:
    """The drone's geoms as Meshcat meshes in the body frame, one per material (``drone_mesh``:
    a browser draws each mesh with a call of its own), named ``m0``, ``m1``, ..."""
    return [(f"m{k}", triangle_mesh(tri, rgba))
            for k, (rgba, tri) in enumerate(merged_by_material(shapes))]  # fmt: skip


def _plane(x0: float, y0: float, x1: float, y1: float, z: float) -> _Placed:
    m = np.eye(4)
    m[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, z]
    return _Placed({"type": "PlaneGeometry", "width": x1 - x0, "height": y1 - y0,
                    "widthSegments": 1, "heightSegments": 1}, m)  # fmt: skip


class _PixelsImage(mg.Image):
    """An RGBA image (rows, cols, 4) uint8, row 0 at the top, sent as its raw pixels: three.js
    makes a DataTexture of it at once. A PNG is decoded asynchronously, so a page would draw
    the frame once before its images are ready and once after."""

    def __init__(self, rgba: np.ndarray) -> None:
        super().__init__()
        self.rgba = rgba

    def lower(self, object_data: Any) -> dict[str, Any]:
        rows_up = np.ascontiguousarray(self.rgba[::-1], np.uint8)  # a DataTexture: bottom first
        h, w = rows_up.shape[:2]
        data = mg.pack_numpy_array(rows_up.reshape(-1))["array"]
        return {"uuid": self.uuid, "url": {"data": data, "type": "Uint8Array", "width": w,
                                           "height": h}}  # fmt: skip


def _texture(image: mg.Image, nearest: bool) -> mg.ImageTexture:
    extra = {"magFilter": NEAREST_FILTER} if nearest else {}
    return mg.ImageTexture(image=image, wrap=[1001, 1001], **extra)


def lines_object(lines: Lines) -> mg.LineSegments:
    pts = np.ascontiguousarray(lines.segments.reshape(-1, 3).T, dtype=np.float32)
    if lines.vertex_colors is not None:
        colors = np.ascontiguousarray(lines.vertex_colors.reshape(-1, 3).T, dtype=np.float32)
        return mg.LineSegments(mg.PointsGeometry(pts, colors),
                               mg.LineBasicMaterial(vertexColors=True))  # fmt: skip
    return mg.LineSegments(mg.PointsGeometry(pts), mg.LineBasicMaterial(color=lines.color))


def tile_object(tile: Tile, as_png: bool = False) -> mg.Mesh:
    """A sensed tile: its pixels sent raw (the live view), or as a PNG (``as_png``: smaller, for
    the replay's file)."""
    from lpac_physics.viz.overlays import png_bytes

    image = mg.PngImage(png_bytes(tile.rgba)) if as_png else _PixelsImage(tile.rgba)
    material = mg.MeshBasicMaterial(map=_texture(image, nearest=True), transparent=True)
    material.properties["depthWrite"] = False
    return mg.Mesh(_plane(*tile.bounds_m, SENSED_Z_M), material)


def camera_commands(size_m: tuple[float, float]) -> list[Any]:
    """Centre the world on the viewer's origin (the orbit controls turn about the origin) and
    look at it from the south, above: the whole world in view."""
    w, h = size_m
    span = max(w, h)
    shift = np.eye(4)
    shift[:3, 3] = [-w / 2, -h / 2, 0.0]
    cam = Path(("Cameras", "default", "rotated", "<object>"))
    # the camera's parent frame is y-up (three.js): [0, up, back] is above and south of centre
    return [
        mc.SetTransform(shift, Path(ROOT)),
        mc.SetProperty("position", [0.0, 0.62 * span, 0.55 * span], cam),
        mc.SetProperty("near", span * 1e-3, cam),
        mc.SetProperty("far", span * 10.0, cam),
    ]


def setup_commands(setup: SceneSetup) -> list[Any]:
    """Commands that (re)build the scene for one run: drones at the origin until posed."""
    w, h = setup.size_m
    ground = mg.MeshBasicMaterial(map=_texture(mg.PngImage(setup.ground_png), nearest=False))
    out: list[Any] = [
        mc.Delete(Path(ROOT)),
        *camera_commands(setup.size_m),
        mc.SetProperty("visible", False, Path(("Grid",))),
        mc.SetProperty("visible", False, Path(("Axes",))),
        mc.SetObject(mg.Mesh(_plane(0.0, 0.0, w, h, 0.0), ground), path=path("ground")),
    ]
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    border = np.zeros((4, 2, 3), np.float32)
    border[:, 0, :2], border[:, 1, :2] = corners, np.roll(corners, -1, axis=0)
    out.append(mc.SetObject(lines_object(Lines(border, 0x000000)), path=path("border")))
    scale = np.diag([setup.drone_scale] * 3 + [1.0])
    objects = drone_objects(setup.shapes)
    for i in range(setup.num_robots):
        out.append(mc.SetTransform(scale, path("drones", f"d{i}", "body")))
        for name, obj in objects:
            out.append(mc.SetObject(obj, path=path("drones", f"d{i}", "body", name)))
    return out


def warm_up_commands(tile_px: int) -> list[Any]:
    """Two specks at the world's corner, too small to cover a pixel: a sensed tile
    (``tile_px`` pixels a side, transparent) and a trajectory segment (vertex colours). The
    live view sends them with the scene, which the setup and start frame lack: a page that
    renders on the CPU compiles a material's program (and SwiftShader its pipelines) the
    first time it draws with it, so it does that before the loop, not in its first frame
    (0.05 to 0.08 s of Chromium's CPU on the quick start's: BENCHMARKS.md, 2026-12-17)."""
    speck = 1e-3  # m
    tile = Tile("warmup", (0.0, 0.0, speck, speck), np.zeros((tile_px, tile_px, 4), np.uint8))
    segment = np.zeros((1, 2, 3), np.float32)
    segment[0, 1, 0] = speck
    trail = Lines(segment, 0xFFFFFF, np.ones((1, 2, 3), np.float32))
    return [mc.SetObject(tile_object(tile), path=path("warmup", "tile")),
            mc.SetObject(lines_object(trail), path=path("warmup", "trail"))]


def pose_commands(poses: np.ndarray) -> list[Any]:
    return [mc.SetTransform(m, path("drones", f"d{i}")) for i, m in enumerate(poses)]


def frame_commands(update: FrameUpdate, trail_name: str | None) -> list[Any]:
    """The live view's commands for one update: layers replaced in place, the new trajectory
    piece added as ``trajectories/<trail_name>`` (not at all for None: the caller draws the
    trajectories), changed tiles replaced."""
    out = pose_commands(update.drone_poses)
    for name in ("voronoi", "links", "footprints"):
        out.append(mc.SetObject(lines_object(getattr(update, name)), path=path(name)))
    if trail_name is not None and len(update.trail.segments):
        out.append(mc.SetObject(lines_object(update.trail), path=path("trajectories",
                                                                        trail_name)))
    out.extend(mc.SetObject(tile_object(t), path=path("sensed", t.name)) for t in update.tiles)
    return out
