"""Downward camera footprint: the ground cells inside the projection of a square frustum.

The camera sits at the body origin with the body's axes (a MuJoCo camera looks along its -z, so
it looks straight down when the drone is level): image right r = b1, image up u = b2, optical axis
a = -b3. With t = tan(half field of view), a ground point g = (x, y, 0) is seen iff it lies in the
frustum truncated at depth D along the axis:

    (+-r - t a) . (g - c) <= 0,   (+-u - t a) . (g - c) <= 0,   a . (g - c) <= D,

five linear inequalities in (x, y) whatever the pose, so the footprint is a convex polygon (a
quadrilateral unless the far limit cuts it) and each grid column meets it in one interval.

Cells follow ``lpac_physics.sensing``: cell (i, j) covers [i, i+1) x [j, j+1) * resolution and is
sensed when its centre is inside. Ties (a centre exactly on an edge, measure zero for a real pose)
go by a half-open rule, centre in (lo, hi] along x and along y, which makes a level drone's
footprint equal ``square_footprints`` (round half up) cell for cell.

Level at altitude h the footprint is the square of side 2 t h; the defaults (t = 1.6) give 64 m at
the 20 m cruise altitude, a field of view of 2 atan(1.6) = 115.99 degrees.

Mounts (``CameraParams.mount``): "gimbal" (the default) holds the camera nadir-pointing, its image
axes turning with the body's heading only (``gimbal_rotations``), so the footprint is the square
at the drone's altitude whatever its roll and pitch; "body" fixes it to the airframe, so tilting
moves and stretches the footprint. The default is the gimbal because mapping and survey builds
of PX4 multicopters carry a stabilised camera (PX4 user guide, "Gimbal Configuration",
docs.px4.io/main/en/advanced/gimbal_control: the mount driver, MNT_MODE_IN / MNT_MODE_OUT, over
MAVLink gimbal protocol v2), and because the paper's sensor is a square of fixed size: with the
body-fixed camera the px4-demo drones, tilted up to ~25 deg while accelerating and braking, saw
~10 % more of the world than the kinematic square (0.972 of it against 0.879), which put C-CVT
level with Clairvoyant instead of the paper's ~15 % above it (13.5 % with the gimbal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_EPS = 1e-12  # |normal_y| below this is a constraint on x alone
MOUNTS = ("gimbal", "body")
# where a drone maps its image: at its GPS fix, as a real vehicle georeferences it, or at its
# true position (an ideal map)
MAPPED_AT = ("gps", "true")
_VERTEX_TOL_M = 1e-7  # m; slack when testing polygon vertices against the five constraints


@dataclass(frozen=True)
class CameraParams:
    """Square-frustum camera looking along body -z (``for_footprint`` sizes it; the physics'
    default, ``PhysicsConfig().camera``, sees the paper's 64 m square from 20 m)."""

    half_fov_tan: float  # tan(half FOV); 32 m / 20 m = 1.6 for the paper's 64 m square at 20 m
    max_depth_m: float = 30.0  # m along the optical axis; farther ground is not sensed. 1.5 x
    # the 20 m cruise altitude: tilted by the 27 deg of a 5 m/s^2 acceleration, the 116 deg
    # frustum's far edge is 85 deg off vertical, and a 100 m limit let one 0.2 s period at
    # take-off "sense" 150 m long footprints (83 % of the px4-demo world against 44 % for the
    # kinematic square). With 30 m the footprint at 20 m stays within 1.29 x the level area at
    # any pitch (5278 cells at 11 deg, 2650 at 27 deg; 35876 at 26 deg with 100 m)
    mount: str = "gimbal"  # "gimbal": nadir-pointing, heading with the body; "body": fixed to
    # the airframe (module docstring)
    mapped_at: str = "gps"  # MAPPED_AT; "gps": the latest image is centred where the drone's
    # controller is told it is, as on a real vehicle

    def __post_init__(self) -> None:
        if self.mount not in MOUNTS:
            raise ValueError(
                f"CameraParams.mount must be one of {', '.join(MOUNTS)}, got {self.mount!r}"
            )
        if self.mapped_at not in MAPPED_AT:
            raise ValueError(f"CameraParams.mapped_at must be one of {', '.join(MAPPED_AT)}, "
                             f"got {self.mapped_at!r}")  # fmt: skip
        if not (math.isfinite(self.half_fov_tan) and self.half_fov_tan > 0):
            raise ValueError(f"CameraParams.half_fov_tan must be > 0, got {self.half_fov_tan}")
        if not self.max_depth_m > 0:
            raise ValueError(f"CameraParams.max_depth_m must be > 0, got {self.max_depth_m}")

    @classmethod
    def for_footprint(
        cls,
        side_m: float,
        altitude_m: float,
        max_depth_m: float | None = None,
        mount: str | None = None,
        mapped_at: str | None = None,
    ) -> CameraParams:
        """The camera that sees a square of ``side_m`` when level at ``altitude_m`` (depth limit
        ``max_depth_m``, ``mount`` and ``mapped_at``, default the class defaults)."""
        if not (side_m > 0 and altitude_m > 0):
            raise ValueError(f"need side_m > 0 and altitude_m > 0, got {side_m}, {altitude_m}")
        depth = cls.max_depth_m if max_depth_m is None else max_depth_m
        return cls(half_fov_tan=side_m / (2.0 * altitude_m), max_depth_m=depth,
                   mount=cls.mount if mount is None else mount,
                   mapped_at=cls.mapped_at if mapped_at is None else mapped_at)  # fmt: skip

    @property
    def fov_deg(self) -> float:
        """Full field of view (horizontal = vertical), degrees; MuJoCo's camera fovy."""
        return math.degrees(2.0 * math.atan(self.half_fov_tan))


def rotations_from_quaternions(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) w, x, y, z -> body-to-world rotation matrices (N, 3, 3)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def gimbal_rotations(rotations_wb: np.ndarray) -> np.ndarray:
    """Camera-to-world rotations (N, 3, 3) of a nadir gimbal on bodies ``rotations_wb``: a turn
    about world z by the body's heading, the angle of its x axis projected on the ground."""
    rot = np.asarray(rotations_wb, dtype=np.float64)
    heading = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    c, s = np.cos(heading), np.sin(heading)
    out = np.zeros_like(rot)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    out[:, 2, 2] = 1.0
    return out


def camera_rotations(rotations_wb: np.ndarray, camera: CameraParams) -> np.ndarray:
    """Camera-to-world rotations (N, 3, 3) for the body rotations and the camera's mount."""
    return gimbal_rotations(rotations_wb) if camera.mount == "gimbal" else rotations_wb


def ground_halfplanes(
    positions_m: np.ndarray, rotations_wb: np.ndarray, camera: CameraParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The footprint as {(x, y): nx x + ny y <= b}, five rows per camera: (nx, ny, b), (N, 5)."""
    c = np.asarray(positions_m, dtype=np.float64)
    rot = np.asarray(rotations_wb, dtype=np.float64)
    r, u, a = rot[:, :, 0], rot[:, :, 1], -rot[:, :, 2]
    t = camera.half_fov_tan
    normals = np.stack([r - t * a, -r - t * a, u - t * a, -u - t * a, a], axis=1)  # (N, 5, 3)
    b = np.einsum("nkj,nj->nk", normals, c)
    b[:, 4] += camera.max_depth_m
    return normals[:, :, 0], normals[:, :, 1], b


_PAIRS = np.array([(i, j) for i in range(5) for j in range(i + 1, 5)])


def footprint_vertices(
    nx: np.ndarray, ny: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate vertices (N, 10, 2) (pairwise line intersections) and which are polygon
    vertices (N, 10) bool (inside all five half-planes, up to 1e-7 m)."""
    i, j = _PAIRS[:, 0], _PAIRS[:, 1]
    det = nx[:, i] * ny[:, j] - nx[:, j] * ny[:, i]
    ok = np.abs(det) > _EPS
    safe = np.where(ok, det, 1.0)
    x = (b[:, i] * ny[:, j] - b[:, j] * ny[:, i]) / safe
    y = (nx[:, i] * b[:, j] - nx[:, j] * b[:, i]) / safe
    slack = nx[:, None, :] * x[:, :, None] + ny[:, None, :] * y[:, :, None] - b[:, None, :]
    valid = ok & (slack <= _VERTEX_TOL_M).all(axis=2)
    return np.stack([x, y], axis=-1), valid


def camera_footprints(
    positions_m: np.ndarray,
    rotations_wb: np.ndarray,
    camera: CameraParams,
    resolution_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-column row intervals of the cells each camera sees: (robots, cols, lo, hi), rows
    [lo, hi) of column ``col`` for camera ``robot``, the form ``SensedMaps.add_footprints`` takes.

    Args:
      positions_m: (N, 3) camera centres, world frame (m).
      rotations_wb: (N, 3, 3) camera-to-world rotations (the body's, MuJoCo ``xmat``).
      camera: field of view and depth limit.
      resolution_m: cell side (m).

    Columns and rows outside the grid are left for the caller (RunMasks clips them).
    """
    nx, ny, b = ground_halfplanes(positions_m, rotations_wb, camera)
    vertices, valid = footprint_vertices(nx, ny, b)
    xs = vertices[:, :, 0]
    has = valid.any(axis=1)
    xmin = np.where(valid, xs, np.inf).min(axis=1)
    xmax = np.where(valid, xs, -np.inf).max(axis=1)
    res = float(resolution_m)
    col_lo = np.where(has, np.floor(np.where(has, xmin, 0.0) / res - 0.5) + 1, 0).astype(np.int64)
    col_hi = np.where(has, np.floor(np.where(has, xmax, 0.0) / res - 0.5) + 1, 0).astype(np.int64)
    counts = np.maximum(col_hi - col_lo, 0)
    robots = np.repeat(np.arange(len(nx), dtype=np.int64), counts)
    starts = np.cumsum(counts) - counts
    cols = col_lo[robots] + np.arange(len(robots), dtype=np.int64) - starts[robots]
    x = (cols + 0.5) * res
    # Along column x, a constraint with ny > 0 bounds y from above by b/ny - (nx/ny) x, one with
    # ny < 0 from below; ny = 0 only bounds x, which the column range already respects.
    upper, lower = ny > _EPS, ny < -_EPS
    safe = np.where(upper | lower, ny, 1.0)
    slope, intercept = -nx / safe, b / safe
    up_s, up_c = np.where(upper, slope, 0.0).T.copy(), np.where(upper, intercept, np.inf).T.copy()
    lo_s, lo_c = np.where(lower, slope, 0.0).T.copy(), np.where(lower, intercept, -np.inf).T.copy()
    yhi = np.full(len(x), np.inf)
    ylo = np.full(len(x), -np.inf)
    for k in range(nx.shape[1]):
        np.minimum(yhi, up_c[k][robots] + up_s[k][robots] * x, out=yhi)
        np.maximum(ylo, lo_c[k][robots] + lo_s[k][robots] * x, out=ylo)
    keep = np.isfinite(ylo) & np.isfinite(yhi)
    lo = np.floor(np.where(keep, ylo, 0.0) / res - 0.5).astype(np.int64) + 1
    hi = np.floor(np.where(keep, yhi, 0.0) / res - 0.5).astype(np.int64) + 1
    keep &= hi > lo
    return robots[keep], cols[keep], lo[keep], hi[keep]
