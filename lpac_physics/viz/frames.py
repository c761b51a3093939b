"""From a run to what is drawn: a scene set up once per run, then one update per drawn frame.

``Snapshot`` is what the observer copies out of the run loop (cheap copies only). A
``FrameBuilder`` turns snapshots into ``FrameUpdate``s: drone poses, Voronoi boundaries,
communication links, sensor footprints, the trajectory since its previous update, and the
sensed-area tiles that changed. It keeps the incremental state (who sensed what, how far the
trajectories were drawn), so each consumer (the live viewer, a replay) has its own builder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lpac_physics.config import Scenario
from lpac_physics.viz.overlays import (
    SensedOverlay,
    camera_footprint_segments,
    idf_image,
    link_segments,
    png_bytes,
    robot_palette,
    square_footprint_segments,
    voronoi_segments,
)
from lpac_physics.viz.scene_geometry import GeomShape, drone_shapes, shapes_extent_m
from lpac_physics.world.field import ImportanceField

if TYPE_CHECKING:
    from lpac_physics.sim.runner import RunStart

# Heights (m) of the flat layers above the ground, so they never z-fight with it.
SENSED_Z_M = 0.3
LINES_Z_M = 0.6
DRONE_SPAN_OF_WORLD = 0.03  # drones are drawn this fraction of the world's side wide, at least 1x


@dataclass(frozen=True)
class ViewStyle:
    """How the scene is drawn.

    Attributes:
      drone_scale: drones' drawing scale; None: ``DRONE_SPAN_OF_WORLD`` of the world's side (a
        0.7 m X500 is invisible from above a 1 km world), never below 1.
      overlay_max_px: sensed-area texture resolution (pixels a side at most).
      tile_px: sensed-area tile side (pixels); only tiles that changed are re-sent.
      ground_max_px: importance texture resolution (pixels a side at most).
    """

    drone_scale: float | None = None
    overlay_max_px: int = 512
    tile_px: int = 64
    ground_max_px: int = 1024

    def __post_init__(self) -> None:
        if self.drone_scale is not None and not self.drone_scale > 0:
            raise ValueError(f"drone_scale must be > 0 or None (automatic), got {self.drone_scale}")
        for name in ("overlay_max_px", "tile_px", "ground_max_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class ViewRun:
    """What drawing a controller's run needs of its start: ``sim.runner.RunStart`` less the live
    backend, so it can be sent to a drawing process."""

    controller: str
    scenario: Scenario
    field: ImportanceField
    steps: int
    num_robots: int

    @classmethod
    def of(cls, run: RunStart) -> ViewRun:
        return cls(run.controller, run.scenario, run.field, run.steps, run.backend.num_robots)


@dataclass(frozen=True)
class Snapshot:
    """The run after ``step`` steps, copied out of the loop.

    ``history`` is the run's (steps + 1, N, 3) array of drawn positions, filled up to row
    ``step``; rows up to ``step`` are never written again, so a builder may read them later.
    """

    step: int
    time_s: float
    positions_m: np.ndarray  # (N, 3) true positions (kinematic: at the drawing altitude)
    quats_wxyz: np.ndarray  # (N, 4)
    active: np.ndarray  # (N,) bool
    union_runs: np.ndarray  # (W, R, 2) the team's sensed cells (RunMasks runs of the union)
    union_counts: np.ndarray  # (W,)
    edges: np.ndarray  # (E, 2) undirected communication links, i < j
    history: np.ndarray


@dataclass(frozen=True)
class Lines:
    """Line segments (S, 2, 3) float32 with per-vertex colours (S, 2, 3) float32 in [0, 1], or
    one colour for all (0xRRGGBB)."""

    segments: np.ndarray
    color: int = 0xFFFFFF
    vertex_colors: np.ndarray | None = None


@dataclass(frozen=True)
class Tile:
    """One sensed-area tile: its name, extent (x0, y0, x1, y1) in metres and its (rows, cols, 4)
    uint8 RGBA image, row 0 at the top."""

    name: str
    bounds_m: tuple[float, float, float, float]
    rgba: np.ndarray


@dataclass(frozen=True)
class FrameUpdate:
    step: int
    time_s: float
    drone_poses: np.ndarray  # (N, 4, 4) body-to-world
    voronoi: Lines
    links: Lines
    footprints: Lines
    trail: Lines  # trajectory segments drawn since the previous update
    tiles: tuple[Tile, ...]


@dataclass(frozen=True)
class SceneSetup:
    """What stays fixed during one controller's run."""

    title: str
    size_m: tuple[float, float]
    ground_png: bytes
    shapes: tuple[GeomShape, ...]
    drone_scale: float
    num_robots: int
    palette: np.ndarray  # (N, 4) uint8, the robots' colours (trajectories, sensed area)


def drone_poses(positions_m: np.ndarray, quats_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4, 4) homogeneous body-to-world transforms."""
    from lpac_physics.physics.camera import rotations_from_quaternions

    out = np.zeros((len(positions_m), 4, 4))
    out[:, :3, :3] = rotations_from_quaternions(quats_wxyz)
    out[:, :3, 3] = positions_m
    out[:, 3, 3] = 1.0
    return out


class FrameBuilder:
    """Builds one consumer's scene setup and frame updates for one controller's run."""

    def __init__(self, run: ViewRun, style: ViewStyle) -> None:
        field = run.field
        self.size_m = tuple(float(s) for s in field.size_m)
        self.num_robots = run.num_robots
        shapes = drone_shapes()
        scale = style.drone_scale
        if scale is None:
            scale = max(1.0, DRONE_SPAN_OF_WORLD * max(self.size_m) / shapes_extent_m(shapes))
        palette = robot_palette(self.num_robots)
        self.setup = SceneSetup(
            title=run.controller, size_m=self.size_m,
            ground_png=png_bytes(idf_image(field, style.ground_max_px)), shapes=shapes,
            drone_scale=scale, num_robots=self.num_robots, palette=palette,
        )  # fmt: skip
        self._colors = palette[:, :3].astype(np.float32) / 255.0
        self.overlay = SensedOverlay(field.shape, field.resolution_m, self.num_robots,
                                     style.overlay_max_px, style.tile_px)  # fmt: skip
        self._fov_m = run.scenario.sensor.fov_m
        self._camera = None
        if run.scenario.run.backend == "mujoco":
            from lpac_physics.config import physics_config

            self._camera = physics_config(run.scenario).camera
        self._trail_step = 0

    def update(self, snap: Snapshot) -> FrameUpdate:
        p, active = snap.positions_m, snap.active
        if self._camera is None:
            footprints = square_footprint_segments(p[active], self._fov_m, LINES_Z_M)
        else:
            footprints = camera_footprint_segments(p[active], snap.quats_wxyz[active],
                                                   self._camera, LINES_Z_M)  # fmt: skip
        ground = p.copy()
        ground[:, 2] = LINES_Z_M
        changed = self.overlay.update(snap.union_runs, snap.union_counts, p, active)
        tiles = tuple(
            Tile(f"t{tx}_{ty}", self.overlay.tile_bounds_m(tx, ty),
                 self.overlay.tile_image(tx, ty))
            for tx, ty in changed
        )  # fmt: skip
        return FrameUpdate(
            step=snap.step,
            time_s=snap.time_s,
            drone_poses=drone_poses(p, snap.quats_wxyz),
            voronoi=Lines(voronoi_segments(p[active], self.size_m, LINES_Z_M), 0x202020),
            links=Lines(link_segments(p, snap.edges), 0x1565C0),
            footprints=Lines(footprints, 0xFFFFFF),
            trail=self._trail(snap),
            tiles=tiles,
        )

    def _trail(self, snap: Snapshot) -> Lines:
        """Each robot's path from the previous update's step to this one."""
        lines = self.trail_between(snap.history, self._trail_step, snap.step)
        self._trail_step = snap.step
        return lines

    def trail_between(self, history: np.ndarray, start: int, stop: int) -> Lines:
        """Each robot's path from step ``start`` to step ``stop``, as coloured segments."""
        path = history[start : stop + 1]  # (T, N, 3)
        if len(path) < 2:
            return Lines(np.zeros((0, 2, 3), np.float32))
        seg = np.stack([path[:-1], path[1:]], axis=2)  # (T-1, N, 2, 3)
        colors = np.broadcast_to(self._colors[None, :, None, :], seg.shape)
        return Lines(seg.reshape(-1, 2, 3).astype(np.float32), 0xFFFFFF,
                     colors.reshape(-1, 2, 3).astype(np.float32))  # fmt: skip
