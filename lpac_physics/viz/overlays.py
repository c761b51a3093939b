"""What the viewer draws over the ground, as plain arrays: images and line segments.

Images are (rows, cols, 4) uint8 RGBA with row 0 at the world's largest y (a texture's top);
grid cell [i, j] (x index i, y index j) is pixel [H - 1 - j, i]. Segments are (S, 2, 3) float32
world points (m). Everything is vectorised over robots; nothing here knows Meshcat.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import QhullError, Voronoi, cKDTree

from lpac_physics.world.field import ImportanceField

if TYPE_CHECKING:
    from lpac_physics.physics.camera import CameraParams

UNSENSED = -1


def grid_to_image(grid: np.ndarray) -> np.ndarray:
    """(W, H, ...) grid indexed [x, y] -> (H, W, ...) image with row 0 at the top (largest y)."""
    return np.ascontiguousarray(np.swapaxes(grid, 0, 1)[::-1])


def png_bytes(rgba: np.ndarray) -> bytes:
    """PNG of an RGBA image (fast compression: these are sent live)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def idf_image(field: ImportanceField, max_px: int = 1024) -> np.ndarray:
    """The importance field as an RGBA image, at most ``max_px`` pixels a side (block maxima, so
    narrow peaks survive the downsampling); pale (low) to dark orange-brown (high)."""
    from matplotlib import colormaps

    values = np.asarray(field.values, dtype=np.float64)
    stride = max(1, -(-max(values.shape) // max_px))
    w, h = (values.shape[0] // stride) * stride, (values.shape[1] // stride) * stride
    blocks = values[:w, :h].reshape(w // stride, stride, h // stride, stride).max(axis=(1, 3))
    top = blocks.max()
    scaled = blocks / top if top > 0 else blocks
    rgba = (colormaps["YlOrBr"](0.05 + 0.8 * scaled) * 255).astype(np.uint8)
    return grid_to_image(rgba)


def robot_palette(n: int, alpha: float = 1.0) -> np.ndarray:
    """(n, 4) uint8 distinct colours: hues spaced by the golden ratio, saturated and bright."""
    h = (np.arange(n) * 0.618033988749895) % 1.0
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0
    rgb = 0.95 - 0.75 * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)  # HSV, s = 0.8, v = 0.95
    out = np.empty((n, 4), dtype=np.uint8)
    out[:, :3] = np.round(rgb * 255)
    out[:, 3] = round(alpha * 255)
    return out


def rasterize_runs(runs: np.ndarray, counts: np.ndarray, rows: int) -> np.ndarray:
    """(W, R, 2) sorted [start, end) row runs per column, ``counts`` (W,) of them used ->
    (W, rows) boolean mask, through a difference array (no per-column loop)."""
    w, r = counts.shape[0], runs.shape[1]
    used = np.arange(r)[None, :] < counts[:, None]
    cols = np.broadcast_to(np.arange(w)[:, None], (w, r))[used]
    diff = np.zeros((w, rows + 1), dtype=np.int16)
    np.add.at(diff, (cols, np.clip(runs[:, :, 0][used], 0, rows)), 1)
    np.add.at(diff, (cols, np.clip(runs[:, :, 1][used], 0, rows)), -1)
    return np.cumsum(diff[:, :rows], axis=1) > 0


class SensedOverlay:
    """Which robot first sensed each pixel of the world, kept up to date incrementally.

    The overlay is a grid of pixels, one per ``stride`` x ``stride`` block of cells (sampled at
    the block's centre cell), split into square tiles of ``tile_px`` pixels so that an update
    re-sends only the tiles that changed. A newly sensed pixel is credited to the nearest active
    robot at the update: footprints are centred on the robots, so this is the robot that saw it
    unless two footprints overlapped or a robot moved far between two updates.
    """

    def __init__(
        self, shape_cells: tuple[int, int], resolution_m: float, num_robots: int,
        max_px: int = 1024, tile_px: int = 128, alpha: float = 0.45,
    ) -> None:  # fmt: skip
        self.shape_cells = (int(shape_cells[0]), int(shape_cells[1]))
        self.stride = max(1, -(-max(self.shape_cells) // max_px))
        self.resolution_m = float(resolution_m)
        px = (-(-self.shape_cells[0] // self.stride), -(-self.shape_cells[1] // self.stride))
        self.shape_px = px
        self.tile_px = int(tile_px)
        self.tiles = (-(-px[0] // self.tile_px), -(-px[1] // self.tile_px))
        self.owner = np.full(px, UNSENSED, dtype=np.int32)
        self._sample_cols = np.minimum(np.arange(px[0]) * self.stride + self.stride // 2,
                                       self.shape_cells[0] - 1)  # fmt: skip
        self._sample_rows = np.minimum(np.arange(px[1]) * self.stride + self.stride // 2,
                                       self.shape_cells[1] - 1)  # fmt: skip
        self._palette = np.vstack([np.zeros((1, 4), np.uint8), robot_palette(num_robots, alpha)])
        self._previous: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def pixel_m(self) -> float:
        return self.stride * self.resolution_m

    def update(
        self, runs: np.ndarray, counts: np.ndarray, positions_m: np.ndarray, active: np.ndarray
    ) -> list[tuple[int, int]]:
        """Credit pixels newly inside the union mask (runs (W, R, 2), counts (W,)) to the
        nearest active robot; returns the tiles (tx, ty) that changed."""
        # only pixel columns whose sampled grid column gained runs since the last update
        sampled_runs, sampled_counts = runs[self._sample_cols], counts[self._sample_cols]
        prev = self._previous
        if prev is None or prev[0].shape != sampled_runs.shape:
            changed = np.ones(len(sampled_counts), dtype=bool)
        else:
            changed = (sampled_counts != prev[1]) | (sampled_runs != prev[0]).any(axis=(1, 2))
        self._previous = (sampled_runs, sampled_counts)
        cols = np.flatnonzero(changed)
        idx = np.flatnonzero(active)
        if len(cols) == 0 or len(idx) == 0:
            return []
        mask = rasterize_runs(sampled_runs[cols], sampled_counts[cols], self.shape_cells[1])
        fresh = mask[:, self._sample_rows] & (self.owner[cols] == UNSENSED)
        pc, py = np.nonzero(fresh)
        if len(pc) == 0:
            return []
        px = cols[pc]
        centres = (np.stack([px, py], axis=1) + 0.5) * self.pixel_m
        _, nearest = cKDTree(positions_m[idx, :2]).query(centres)
        self.owner[px, py] = idx[nearest]
        hit = np.zeros(self.tiles, dtype=bool)
        hit[px // self.tile_px, py // self.tile_px] = True
        return [(int(tx), int(ty)) for tx, ty in np.argwhere(hit)]

    def tile_bounds_m(self, tx: int, ty: int) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of a tile in metres (edge tiles stop at the world's edge)."""
        t, w, h = self.tile_px, self.shape_px[0], self.shape_px[1]
        x0, y0 = tx * t, ty * t
        x1, y1 = min(x0 + t, w), min(y0 + t, h)
        p = self.pixel_m
        sx, sy = self.shape_cells[0] * self.resolution_m, self.shape_cells[1] * self.resolution_m
        return x0 * p, y0 * p, min(x1 * p, sx), min(y1 * p, sy)

    def tile_image(self, tx: int, ty: int) -> np.ndarray:
        t = self.tile_px
        block = self.owner[tx * t : (tx + 1) * t, ty * t : (ty + 1) * t]
        return grid_to_image(self._palette[block + 1])


def voronoi_segments(
    positions_m: np.ndarray, size_m: tuple[float, float], z_m: float
) -> np.ndarray:
    """Boundaries between the Voronoi cells of the points (N, 2) inside [0, W] x [0, H].

    The points are mirrored across the four edges, so every cell of an original point is
    bounded and the ridges between original points are exactly the clipped diagram's inner
    boundaries (the world's edge is drawn on its own)."""
    p = np.asarray(positions_m, dtype=np.float64)[:, :2]
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    w, h = size_m
    p = np.clip(p, 0.0, [w, h])
    mirrored = np.vstack([p, p * [-1, 1], p * [1, -1], [2 * w, 0] + p * [-1, 1],
                          [0, 2 * h] + p * [1, -1]])  # fmt: skip
    try:
        vor = Voronoi(mirrored)
    except QhullError:  # coincident or collinear robots: no diagram to draw this frame
        return np.zeros((0, 2, 3), np.float32)
    ridges = np.asarray(vor.ridge_points)
    verts = np.asarray(vor.ridge_vertices)
    keep = (ridges < len(p)).all(axis=1) & (verts >= 0).all(axis=1)
    ends = vor.vertices[verts[keep]]  # (S, 2, 2)
    out = np.empty((len(ends), 2, 3), np.float32)
    out[:, :, :2] = ends
    out[:, :, 2] = z_m
    return out


def link_segments(positions_m: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Segments (E, 2, 3) between the robots (N, 3) of each edge (E, 2)."""
    p = np.asarray(positions_m, dtype=np.float32)
    return p[np.asarray(edges, dtype=np.int64).reshape(-1, 2)]


def square_footprint_segments(positions_m: np.ndarray, side_m: float, z_m: float) -> np.ndarray:
    """Outlines (4N, 2, 3) of squares of side ``side_m`` centred under each robot."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * side_m / 2
    pts = np.asarray(positions_m, np.float64)[:, None, :2] + corners[None]  # (N, 4, 2)
    return _closed_outlines(pts, np.ones(pts.shape[:2], bool), z_m)


def camera_footprint_segments(
    positions_m: np.ndarray, quats_wxyz: np.ndarray, camera: CameraParams, z_m: float
) -> np.ndarray:
    """Outlines of each camera's ground footprint (the same mount and five half-planes the
    sensor uses: ``physics.camera``), its vertices ordered by angle about their mean."""
    from lpac_physics.physics.camera import (
        camera_rotations,
        footprint_vertices,
        ground_halfplanes,
        rotations_from_quaternions,
    )

    rot = camera_rotations(rotations_from_quaternions(quats_wxyz), camera)
    vertices, valid = footprint_vertices(*ground_halfplanes(positions_m, rot, camera))
    return _closed_outlines(vertices, valid, z_m)


def _closed_outlines(points: np.ndarray, valid: np.ndarray, z_m: float) -> np.ndarray:
    """Closed polygons from (N, K, 2) candidate vertices, the ``valid`` (N, K) ones used, sorted
    by angle about their mean (convex polygons); duplicates (within 1 mm) are dropped."""
    n, k = valid.shape
    if n == 0:
        return np.zeros((0, 2, 3), np.float32)
    count = np.maximum(valid.sum(axis=1, keepdims=True), 1)
    mean = np.where(valid[..., None], points, 0.0).sum(axis=1) / count
    angle = np.arctan2(points[..., 1] - mean[:, 1:2], points[..., 0] - mean[:, 0:1])
    order = np.argsort(np.where(valid, angle, np.inf), axis=1)
    pts = np.take_along_axis(points, order[..., None], axis=1)
    ok = np.take_along_axis(valid, order, axis=1)
    nxt = np.roll(pts, -1, axis=1)
    # the edge from vertex j to the next valid one: the last valid vertex closes to the first
    last = ok.sum(axis=1) - 1
    nxt[np.arange(n), np.maximum(last, 0)] = pts[:, 0]
    keep = ok & (np.arange(k)[None, :] <= last[:, None])
    keep &= np.linalg.norm(nxt - pts, axis=2) > 1e-3
    seg = np.stack([pts[keep], nxt[keep]], axis=1)
    out = np.empty((len(seg), 2, 3), np.float32)
    out[:, :, :2] = seg
    out[:, :, 2] = z_m
    return out
