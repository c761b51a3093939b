"""Expert data: the Clairvoyant CVT drives random worlds; every few steps the robots' local
importance maps, positions, communication graph and the expert's velocities are stored.

Two episode shapes (``GenerationSpec.episode``):
  "until-converged" (default, the reference implementation's): a sample every ``every`` steps
      until the expert has converged; the converged state (all labels 0) is the episode's last
      sample, stored once. No state is stored twice, and converged samples are about 1-2 % of
      the data (one per world of 50-100 samples).
  "fixed": a sample every ``every`` steps up to ``run.steps``, then ``converged_samples`` copies
      of the state at which the expert has converged after ``run.steps``. Robots frozen at
      their goals repeat one state, so this shape stores many identical converged samples.
``until_converged_dataset`` turns a "fixed" dataset into the first shape.
``at_comm_range_dataset`` makes Clairvoyant data at another communication range (the expert
is centralised, so only the graphs change).

On disk (``DIR``): ``manifest.json`` (the settings; a resumed run must match them) and one
``world-NNNNNN.npz`` chunk per world, written to a temporary name and renamed, so a chunk is
either complete or absent. An interrupted generation resumes by generating the missing worlds.
Arrays of a chunk (S samples, N robots):
  importance (S, N, P, P) float16      channel 0 of the CNN maps (``policy.maps``); channels 1-3
                                      are functions of positions and edges, rebuilt on loading
  positions  (S, N, 2) float32         measured positions, metres
  actions    (S, N, 2) float32         expert velocities, m/s
  edge_ptr   (S + 1,) int64            sample s owns edges[edge_ptr[s]:edge_ptr[s + 1]]
  edges      (E, 2) int32              directed (i, j) pairs, both directions
  steps      (S,) int32                control step of each sample (converged samples repeat)
  driver_actions (S, N, 2) float32     with a driver other than the expert (DAgger): what it
                                      commanded at the sample's state, m/s
  grid_cells (2,) int64                 (W, H) of the grid
  world_size, resolution_m, comm_range_m (scalars, float64; world_size = the longer side)
"""

from __future__ import annotations

import json
import math
import time
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from lpac_physics.atomic import atomic_file, strict_json, write_text_atomic
from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import (
    CONTROLLER_NAMES,
    POLICY_PREFIX,
    Scenario,
    from_toml,
    same_scenario,
    to_toml,
)
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.cvt import ClairvoyantCVT
from lpac_physics.control.mixing import ExpertMix
from lpac_physics.control.observation import Observation
from lpac_physics.job_folder import JobFolder, JobFolderError
from lpac_physics.parallel import ParallelMap, SerialMap
from lpac_physics.policy.maps import MapBuilder, MapSpec
from lpac_physics.progress import Progress
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import ControllerResult, RunStart, StepState, run_controller
from lpac_physics.sim.swarms import make_backend
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs, world_seed
from lpac_physics.world.field import ImportanceField

MANIFEST = "manifest.json"
CHUNK_FILE = "world-{:06d}.npz"
WORLD_ID_STRIDE = 1_000_000
FORMAT = "lpac-physics/expert-data"
UNTIL_CONVERGED = "until-converged"
FIXED = "fixed"
EPISODES = (UNTIL_CONVERGED, FIXED)
# manifest key of a dataset made from another one (``until_converged_dataset``,
# ``at_comm_range_dataset``)
FILTERED_FROM = "filtered_from"
Episode = Literal["until-converged", "fixed"]
POINT_BACKENDS = ("kinematic", "kinematic-gps")


class DatasetError(JobFolderError):
    """A dataset folder that cannot be used as asked; the message says why and what to do."""


@dataclass(frozen=True)
class GenerationSpec:
    """What to generate.

    Attributes:
      worlds: number of random worlds (one chunk each).
      seed: base seed; world w uses ``world_seed(seed, w)`` as its scenario seed.
      every: store a sample every this many control steps (paper: 5).
      episode: "until-converged" or "fixed" (module docstring). With a driver other than the
        expert, every episode runs ``run.steps`` steps (the learner's states are the point).
      converged_samples: copies of the converged state stored at the episode's end, so the
        policy learns to stop (1: no state twice; the old "fixed" data used 4).
      max_extra_steps: how long past ``run.steps`` to wait for convergence; an expert that has
        not converged by then ends its episode there.
      window_cells, map_px: CNN map geometry (paper: 256 -> 32).
      driver: the controller that moves the robots ("clairvoyant": plain imitation data, the
        paper's; "lpac:PATH": the learner, for DAgger-style data whose states the learner visits).
        The labels are always the Clairvoyant expert's actions at the visited states (without the
        expert's oscillation freeze when another controller drives, so no label is a stale 0).
      expert_mix: with another driver, probability per step that the expert's action is executed
        instead (DAgger's beta).
    """

    worlds: int
    seed: int = 0
    every: int = 5
    episode: Episode = UNTIL_CONVERGED
    converged_samples: int = 1
    max_extra_steps: int = 600
    window_cells: int = MapSpec.window_cells
    map_px: int = MapSpec.size_px
    driver: str = "clairvoyant"
    expert_mix: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.expert_mix <= 1.0:
            raise ValueError(f"expert_mix must be in [0, 1], got {self.expert_mix}")
        if self.worlds < 1:
            raise ValueError(f"worlds must be >= 1, got {self.worlds}")
        if self.every < 1:
            raise ValueError(f"every must be >= 1, got {self.every}")
        if self.episode not in EPISODES:
            raise ValueError(f"episode must be one of {', '.join(EPISODES)}, got {self.episode!r}")
        if self.seed < 0 or self.converged_samples < 0 or self.max_extra_steps < 0:
            raise ValueError("seed, converged_samples and max_extra_steps must be >= 0")
        if self.driver not in CONTROLLER_NAMES and not self.driver.startswith(POLICY_PREFIX):
            raise ValueError(
                f"driver {self.driver!r} is not a controller; use clairvoyant or lpac:PATH"
            )


@dataclass(frozen=True)
class WorldTask:
    index: int
    scenario: Scenario
    spec: GenerationSpec
    path: str


def _folder(root: Path) -> JobFolder:
    return JobFolder(root, MANIFEST, CHUNK_FILE, DatasetError)


def chunk_path(root: Path, index: int) -> Path:
    return _folder(root).item(index)


class _EpisodeRecorder:
    """Stores samples of an ``ExpertMix`` run (a ``StepObserver``) and says when the episode
    (``GenerationSpec.episode``) is over (``finished``)."""

    def __init__(self, mix: ExpertMix, builder: MapBuilder, scenario: Scenario,
                 spec: GenerationSpec) -> None:  # fmt: skip
        self.mix, self.builder, self.spec = mix, builder, spec
        self.expert_drives = mix.learner is None
        self.run_steps = scenario.run.steps
        self.last = self.run_steps + (spec.max_extra_steps if self.expert_drives else 0)
        self.until_converged = self.expert_drives and spec.episode == UNTIL_CONVERGED
        self.sample_until = self.last if self.until_converged else self.run_steps
        self.finished = False
        self.importance: list[np.ndarray] = []
        self.positions: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.edges: list[np.ndarray] = []
        self.steps: list[int] = []
        self.driver_actions: list[np.ndarray] = []

    def on_start(self, run: RunStart) -> None:
        pass

    def on_end(self, result: ControllerResult) -> None:
        pass

    def on_step(self, state: StepState) -> None:
        if state.commands is None:
            return
        t, spec = state.step, self.spec
        expert = self.mix.expert
        if self.until_converged and expert.converged:
            self._record(state, spec.converged_samples)
            self.finished = True
            return
        if t <= self.sample_until and t % spec.every == 0:
            self._record(state)
        if not self.until_converged and t >= self.run_steps and (expert.converged
                                                                 or t == self.last):
            if spec.converged_samples and self.expert_drives:
                self._record(state, spec.converged_samples)
            self.finished = True

    def _record(self, state: StepState, copies: int = 1) -> None:
        obs = state.observation
        assert self.mix.expert_actions is not None
        importance = self.builder.importance(state.sensed, obs.positions_m).astype(np.float16)
        driver = self.mix.learner_actions
        for _ in range(copies):
            self.importance.append(importance)
            self.positions.append(obs.positions_m.astype(np.float32))
            self.actions.append(self.mix.expert_actions.astype(np.float32))
            self.edges.append(obs.graph.edges().astype(np.int32))
            self.steps.append(state.step)
            if driver is not None:
                self.driver_actions.append(driver.astype(np.float32))


def expert_episode(scenario: Scenario, spec: GenerationSpec) -> dict[str, np.ndarray]:
    """Runs the Clairvoyant expert (or ``spec.driver`` mixed with it) on the scenario's world
    on the kinematic points (``run.backend`` kinematic or kinematic-gps); returns one chunk's
    arrays. The expert is shown the true positions; positions, maps and the driver get the
    measured ones (equal on exact points)."""
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    c = scenario.control
    expert_drives = spec.driver == "clairvoyant"
    freeze = c.freeze_oscillating and expert_drives
    law = GoalSeekingLaw(c.max_speed_mps, c.dt_s, freeze, reference_history=c.reference_compat)
    expert = ClairvoyantCVT(field, law, c.reference_compat)
    learner = None if expert_drives else make_controller(spec.driver, scenario, field)
    points = make_backend(scenario, field, starts)  # exact, or measured by a GPS (kinematic-gps)

    def at_true_positions(obs: Observation) -> Observation:
        return replace(obs, positions_m=points.true_positions_m)

    mix = ExpertMix(expert, learner, spec.expert_mix, np.random.default_rng([scenario.seed, 7]),
                    expert_view=at_true_positions)  # fmt: skip
    builder = MapBuilder(
        MapSpec(spec.window_cells, spec.map_px, comm_range_m=scenario.comm.range_m), field.shape,
        field.resolution_m,
    )  # fmt: skip
    recorder = _EpisodeRecorder(mix, builder, scenario, spec)
    run_controller(mix, scenario, field, None, recorder.last + 1, observers=(recorder,),
                   backend=points, stop_when=lambda _: recorder.finished,
                   scored=False)  # fmt: skip
    driven = {} if learner is None else {"driver_actions": np.stack(recorder.driver_actions)}
    return {
        **driven,
        "importance": np.stack(recorder.importance),
        "positions": np.stack(recorder.positions),
        "actions": np.stack(recorder.actions),
        **edge_arrays(recorder.edges),
        "steps": np.asarray(recorder.steps, dtype=np.int32),
        "world_size": np.float64(max(field.size_m)),
        "resolution_m": np.float64(field.resolution_m),
        "grid_cells": np.asarray(field.shape, dtype=np.int64),
        "comm_range_m": np.float64(scenario.comm.range_m),
    }


def edge_arrays(edges: Sequence[np.ndarray], dtype: type = np.int32) -> dict[str, np.ndarray]:
    """A chunk's ``edges`` and ``edge_ptr`` from each sample's (E_s, 2) directed edges."""
    return {
        "edges": np.concatenate(edges).reshape(-1, 2).astype(dtype),
        "edge_ptr": np.concatenate([[0], np.cumsum([len(e) for e in edges])]).astype(np.int64),
    }


def _write_atomic_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_file(path, durable=True) as f:
        np.savez_compressed(f, **arrays)


def generate_world(task: WorldTask) -> int:
    """Generates and writes one world's chunk; returns its number of samples."""
    arrays = expert_episode(task.scenario, task.spec)
    _write_atomic_npz(Path(task.path), arrays)
    return len(arrays["steps"])


def _manifest(scenario: Scenario, spec: GenerationSpec) -> dict:
    return {"format": FORMAT, "version": 1, "spec": asdict(spec), "scenario": to_toml(scenario)}


def _resumable(existing: dict, root: Path, scenario: Scenario, spec: GenerationSpec) -> bool:
    """Whether ``root``'s manifest ``existing`` was generated with these settings (compared as
    resolved settings, so keys added to the schema later do not break resuming)."""
    if FILTERED_FROM in existing:
        raise DatasetError(
            f"{root} was made from {existing[FILTERED_FROM]}, not generated; generate into "
            "a new folder"
        )
    # manifests written before ``episode`` existed describe "fixed" episodes
    saved = {"episode": FIXED, **existing.get("spec", {})}
    if saved != json.loads(json.dumps(asdict(spec))):
        return False
    return same_scenario(existing.get("scenario"), scenario)


def missing_worlds(root: str | Path) -> list[int]:
    """The worlds of ``root``'s manifest that have no chunk yet (an unfinished generation)."""
    root = Path(root)
    total = int(_read_manifest(root)["spec"]["worlds"])
    return [w for w in range(total) if not chunk_path(root, w).exists()]


@dataclass(frozen=True)
class GenerationReport:
    """What one ``generate`` call did.

    Attributes:
      worlds: the dataset's worlds (``GenerationSpec.worlds``).
      generated: worlds made by this call (the others were there: a resumed run).
      samples: samples in the chunks made by this call.
      seconds: its wall time.
    """

    worlds: int
    generated: int
    samples: int
    seconds: float

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0


def generate(
    root: str | Path,
    scenario: Scenario,
    spec: GenerationSpec,
    parallel_map: ParallelMap | None = None,
    progress: bool | None = None,
) -> GenerationReport:
    """Generates the missing worlds of a dataset in ``root`` (resuming what is there). Raises
    DatasetError if ``root`` holds a dataset made with other settings.
    """
    root = Path(root)
    if scenario.run.backend not in POINT_BACKENDS:
        raise DatasetError(
            f'expert data is generated on points, not on run.backend = "{scenario.run.backend}"'
            f"; set it to {' or '.join(POINT_BACKENDS)} (kinematic-gps: GPS-measured points, "
            "the [physics] GPS model)"
        )
    if scenario.run.backend == "kinematic-gps" and scenario.physics.camera_mapped_at != "gps":
        raise DatasetError(
            'expert data on kinematic-gps maps each image at the fix (the positions it stores, '
            'from which the boundary maps are rebuilt); set physics.camera_mapped_at = "gps", '
            'or use run.backend = "kinematic" for exact positions'
        )
    if not scenario.comm.channel().perfect or scenario.faults:
        raise DatasetError(
            "expert data records the perfect channel and every robot: set comm.packet_loss, "
            "comm.latency_steps and comm.bandwidth_floats to 0 and remove [[faults]]"
        )
    if spec.driver != "clairvoyant":  # fail here, not in every worker
        make_controller(spec.driver, scenario, ImportanceField(np.zeros((1, 1))))
    folder = _folder(root)
    folder.start(
        _manifest(scenario, spec), lambda stored: _resumable(stored, root, scenario, spec),
        f"{root} holds a dataset generated with other settings; use a new folder, or the same "
        f"settings to resume (see {folder.settings_path})",
    )
    tasks = [WorldTask(w, scenario.replace(seed=world_seed(spec.seed, w)), spec,
                       str(folder.item(w))) for w in folder.missing(spec.worlds)]  # fmt: skip
    run = parallel_map or SerialMap()
    samples = 0
    start = time.perf_counter()
    with Progress(len(tasks), "generate", unit="world", enabled=progress) as bar:
        for _, count in run(generate_world, tasks):
            samples += count
            bar.advance()
    return GenerationReport(spec.worlds, len(tasks), samples, time.perf_counter() - start)


def _read_manifest(root: Path) -> dict:
    folder = _folder(root)
    data = folder.settings("regenerate the dataset")
    if data is None:
        raise DatasetError(
            f"{root} is not a dataset: {MANIFEST} is missing; pass a folder written by "
            "`lpac-physics generate --out DIR`"
        )
    path = folder.settings_path
    if data.get("format") != FORMAT:
        raise DatasetError(f"{path} is not an lpac-physics expert-data manifest")
    return data


@dataclass
class ExpertData:
    """A dataset in memory: samples of possibly several worlds, all with N robots on worlds of the
    same grid. ``importance`` stays float16; ``maps`` rebuilds the full float32 CNN input."""

    importance: np.ndarray
    positions: np.ndarray
    actions: np.ndarray
    edge_ptr: np.ndarray
    edges: np.ndarray
    world_size: np.ndarray
    world: np.ndarray
    builder: MapBuilder

    def __len__(self) -> int:
        return len(self.importance)

    @property
    def num_robots(self) -> int:
        return self.importance.shape[1]

    def sample_edges(self, s: int) -> np.ndarray:
        return self.edges[self.edge_ptr[s] : self.edge_ptr[s + 1]]

    def batch_edges(self, samples: np.ndarray) -> np.ndarray:
        """Directed pairs of the samples as one graph: sample b's robots are b N .. b N + N-1."""
        n = self.num_robots
        pairs = [self.sample_edges(s).astype(np.int64) + b * n for b, s in enumerate(samples)]
        return np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=np.int64)

    def maps(self, samples: np.ndarray) -> np.ndarray:
        """(B, N, 4, P, P) float32 CNN maps of the samples."""
        samples = np.asarray(samples)
        b, n, size = len(samples), self.num_robots, self.importance.shape[-1]
        maps = np.zeros((b * n, 4, size, size), dtype=np.float32)
        maps[:, 0] = self.importance[samples].reshape(b * n, size, size)
        positions = self.positions[samples].reshape(b * n, 2).astype(np.float64)
        self.builder.add_context(maps, positions, self.batch_edges(samples))
        return maps.reshape(b, n, 4, size, size)


# what numpy raises reading a truncated or damaged .npz
CORRUPT_CHUNK = (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error)


def _corrupted(path: Path, exc: Exception) -> DatasetError:
    return DatasetError(
        f"{path} is corrupted ({exc}); delete it and rerun `lpac-physics generate` with the "
        "same settings to regenerate it"
    )


def load_chunk(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
    except CORRUPT_CHUNK as exc:
        raise _corrupted(path, exc) from None
    need = {"importance", "positions", "actions", "edge_ptr", "edges", "steps", "world_size",
            "resolution_m", "comm_range_m", "grid_cells"}  # fmt: skip
    if need - set(arrays):
        raise DatasetError(f"{path} lacks {sorted(need - set(arrays))}; regenerate it")
    for name in ("importance", "positions", "actions"):
        bad = int(np.size(arrays[name]) - np.count_nonzero(np.isfinite(arrays[name])))
        if bad:
            raise DatasetError(
                f"{path}: {name} holds NaN or infinite values ({bad:,} of "
                f"{np.size(arrays[name]):,}); delete the file "
                "and rerun `lpac-physics generate` with the same settings to remake that world"
            )
    return arrays


def _chunk_header(path: Path) -> tuple[tuple, tuple[int, int]]:
    """((grid cells, resolution, comm range), (samples, edges)) of a chunk, reading only its
    small arrays."""
    try:
        with np.load(path) as z:
            grid = (tuple(z["grid_cells"].tolist()), float(z["resolution_m"]),
                    float(z["comm_range_m"]))  # fmt: skip
            return grid, (len(z["steps"]), int(z["edge_ptr"][-1]))
    except KeyError as exc:
        raise DatasetError(f"{path} lacks {exc}; regenerate it") from None
    except CORRUPT_CHUNK as exc:
        raise _corrupted(path, exc) from None


def load_dataset(root: str | Path, worlds: Sequence[int] | None = None) -> ExpertData:
    """Loads the complete chunks of ``root`` (all, or the listed world indices)."""
    return _load([(Path(root), worlds)])


def load_datasets(roots: Sequence[str | Path]) -> ExpertData:
    """Several datasets as one (as ``concat_datasets`` of each loaded alone, without holding
    each in memory twice): world ids of dataset k are offset by k * WORLD_ID_STRIDE."""
    if not roots:
        raise DatasetError("no datasets given")
    return _load([(Path(r), None) for r in roots])


def _load(sources: Sequence[tuple[Path, Sequence[int] | None]]) -> ExpertData:
    """The chunks of each (root, worlds) into arrays allocated once: a first pass reads each
    chunk's sizes, a second copies its arrays in place and lets them go."""
    chunks: list[tuple[int, Path]] = []  # (world id, path)
    builders: list[MapBuilder] = []
    sizes: list[tuple[int, int]] = []  # (samples, edges)
    for k, (root, worlds) in enumerate(sources):
        manifest = _read_manifest(root)
        total = int(manifest["spec"]["worlds"])
        indices = list(range(total)) if worlds is None else list(worlds)
        found = [(w, chunk_path(root, w)) for w in indices if chunk_path(root, w).exists()]
        if not found:
            raise DatasetError(f"{root} has no generated worlds yet; run `lpac-physics generate`")
        grids = set()
        for w, path in found:
            grid, size = _chunk_header(path)
            grids.add(grid)
            sizes.append(size)
            chunks.append((w + k * WORLD_ID_STRIDE, path))
        if len(grids) > 1:
            raise DatasetError(f"{root} mixes worlds of different sizes or ranges: {sorted(grids)}")
        (cells, resolution, comm_range), spec = grids.pop(), manifest["spec"]
        builders.append(MapBuilder(
            MapSpec(int(spec["window_cells"]), int(spec["map_px"]), comm_range_m=comm_range),
            cells, resolution,
        ))  # fmt: skip
    with np.load(chunks[0][1]) as z:  # the small array: the maps are read once, in pass 2
        robots = z["positions"].shape[1]
    px = builders[0].spec.size_px
    for (root, _), builder in zip(sources, builders, strict=True):
        if (builder.spec, builder.world_cells) != (builders[0].spec, builders[0].world_cells):
            raise DatasetError(
                "datasets differ in map geometry, grid or robot count and cannot be combined: "
                f"{builders[0]} vs {builder} ({root})"
            )
    s_total, e_total = (sum(c) for c in zip(*sizes, strict=True))
    data = ExpertData(
        importance=np.empty((s_total, robots, px, px), np.float16),
        positions=np.empty((s_total, robots, 2), np.float32),
        actions=np.empty((s_total, robots, 2), np.float32),
        edge_ptr=np.zeros(s_total + 1, np.int64),
        edges=np.empty((e_total, 2), np.int32),
        world_size=np.empty(s_total),
        world=np.empty(s_total, np.int64),
        builder=builders[0],
    )
    s0 = e0 = 0
    for (world, path), (count, edges) in zip(chunks, sizes, strict=True):
        a = load_chunk(path)
        if a["importance"].shape[1:] != (robots, px, px):
            raise DatasetError(
                f"{path} has {a['importance'].shape[1]} robots or maps of another size than "
                f"{chunks[0][1]}; datasets with different robot counts cannot be combined"
            )
        rows = slice(s0, s0 + count)
        for name in ("importance", "positions", "actions"):
            getattr(data, name)[rows] = a[name]
        data.edges[e0 : e0 + edges] = a["edges"]
        data.edge_ptr[s0 + 1 : s0 + count + 1] = a["edge_ptr"][1:] + e0
        data.world_size[rows] = float(a["world_size"])
        data.world[rows] = world
        s0, e0 = s0 + count, e0 + edges
    return data


def concat_datasets(parts: Sequence[ExpertData]) -> ExpertData:
    """One dataset of several (e.g. expert data plus DAgger rounds); world ids of part k are
    offset by k * WORLD_ID_STRIDE so that splits by world stay disjoint."""
    if not parts:
        raise DatasetError("no datasets given")
    first = parts[0]
    for p in parts[1:]:
        if (p.builder.spec, p.builder.world_cells, p.num_robots) != (
            first.builder.spec, first.builder.world_cells, first.num_robots
        ):
            raise DatasetError(
                "datasets differ in map geometry, grid or robot count and cannot be combined: "
                f"{first.builder} with {first.num_robots} robots vs {p.builder} with "
                f"{p.num_robots}"
            )
    if len(parts) == 1:
        return first
    edge_ptr, offset = [np.zeros(1, dtype=np.int64)], 0
    for p in parts:
        edge_ptr.append(p.edge_ptr[1:] + offset)
        offset += int(p.edge_ptr[-1])
    return ExpertData(
        importance=np.concatenate([p.importance for p in parts]),
        positions=np.concatenate([p.positions for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        edge_ptr=np.concatenate(edge_ptr),
        edges=np.concatenate([p.edges for p in parts]),
        world_size=np.concatenate([p.world_size for p in parts]),
        world=np.concatenate([p.world + k * WORLD_ID_STRIDE for k, p in enumerate(parts)]),
        builder=first.builder,
    )


# --------------------------------------------------------------------------- shape of a dataset
def until_converged_chunk(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A "fixed" chunk cut to the "until-converged" shape: its samples up to the first whose
    labels are all 0 (the expert has converged), and of those no state twice (positions equal
    to an earlier kept sample's).
    """
    actions = arrays["actions"]
    still = np.flatnonzero(~np.any(actions.reshape(len(actions), -1), axis=1))
    end = int(still[0]) + 1 if len(still) else len(actions)
    keep: list[int] = []
    seen: set[bytes] = set()
    for s in range(end):
        key = arrays["positions"][s].tobytes()
        if key not in seen:
            seen.add(key)
            keep.append(s)
    ptr = arrays["edge_ptr"]
    edges = [arrays["edges"][ptr[s] : ptr[s + 1]] for s in keep]
    out = dict(arrays)
    for name in ("importance", "positions", "actions", "steps", "driver_actions"):
        if name in arrays:
            out[name] = arrays[name][keep]
    out.update(edge_arrays(edges, arrays["edges"].dtype))
    return out


def until_converged_dataset(src: str | Path, dst: str | Path) -> DatasetStats:
    """Writes the chunks of dataset ``src`` cut by ``until_converged_chunk`` to a new folder
    ``dst`` (its manifest names ``src``); returns the new dataset's statistics."""
    src = Path(src)
    manifest = _read_manifest(src)
    spec = {**manifest["spec"], "episode": UNTIL_CONVERGED, "converged_samples": 1}
    return _write_copy(src, Path(dst), until_converged_chunk, {**manifest, "spec": spec})


def _write_copy(
    src: Path, dst: Path, chunk: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]],
    manifest: dict,
) -> DatasetStats:
    """Writes ``chunk`` of each of ``src``'s chunks to the new folder ``dst``, with
    ``manifest`` (naming ``src``); returns the copy's statistics."""
    if dst.exists() and any(dst.iterdir()):
        raise DatasetError(f"{dst} is not empty; give a new folder for the copy")
    dst.mkdir(parents=True, exist_ok=True)
    for w in range(int(manifest["spec"]["worlds"])):
        path = chunk_path(src, w)
        if path.exists():
            _write_atomic_npz(chunk_path(dst, w), chunk(load_chunk(path)))
    write_text_atomic(dst / MANIFEST,
                      strict_json({**manifest, FILTERED_FROM: str(src)}, indent=2))  # fmt: skip
    return dataset_stats(load_dataset(dst))


def at_comm_range_chunk(arrays: dict[str, np.ndarray], range_m: float) -> dict[str, np.ndarray]:
    """A chunk's samples with the communication graph of range ``range_m``: each sample's
    edges rebuilt from its stored positions as the run loop builds them (``disk_graph``)."""
    edges = [disk_graph(p, range_m).edges() for p in arrays["positions"]]
    return {**arrays, **edge_arrays(edges), "comm_range_m": np.float64(range_m)}


def at_comm_range_dataset(src: str | Path, dst: str | Path, range_m: float) -> DatasetStats:
    """Writes dataset ``src`` as if generated with ``comm.range_m = range_m`` to a new folder
    ``dst``: the Clairvoyant expert is centralised, so its episodes, states and labels do not
    depend on the range; only the graphs, and the neighbour maps drawn from them on loading,
    do. Equal, array for array, to generating at that range. Data driven by another controller
    (DAgger) visited states that depend on the range, and is refused."""
    src = Path(src)
    manifest = _read_manifest(src)
    driver = manifest["spec"].get("driver", "clairvoyant")
    if driver != "clairvoyant":
        raise DatasetError(
            f"{src} was driven by {driver}, whose states depend on the communication range; "
            "generate that data again with comm.range_m set"
        )
    if not (math.isfinite(range_m) and range_m > 0):
        raise DatasetError(f"range_m must be a positive number of metres, got {range_m}")
    scenario = from_toml(manifest["scenario"]).replace(**{"comm.range_m": float(range_m)})
    return _write_copy(src, Path(dst), lambda arrays: at_comm_range_chunk(arrays, range_m),
                       {**manifest, "scenario": to_toml(scenario)})  # fmt: skip


@dataclass(frozen=True)
class DatasetStats:
    """What a dataset holds, to compare its distribution with the reference's.

    Attributes:
      samples, worlds: counts.
      converged_share: share of samples whose labels are all 0 (the expert at rest).
      zero_label_share: share of robot labels (one robot in one sample) that are 0.
      label_rms_mps: root mean square of the labels' speed.
      duplicate_samples: samples whose positions equal another sample's of the same world.
    """

    samples: int
    worlds: int
    converged_share: float
    zero_label_share: float
    label_rms_mps: float
    duplicate_samples: int


def dataset_stats(data: ExpertData) -> DatasetStats:
    moving = np.any(data.actions != 0, axis=2)  # (S, N)
    keys = {(int(w), p.tobytes()) for w, p in zip(data.world, data.positions, strict=True)}
    return DatasetStats(
        samples=len(data),
        worlds=len(np.unique(data.world)),
        converged_share=float(np.mean(~moving.any(axis=1))),
        zero_label_share=float(np.mean(~moving)),
        label_rms_mps=float(np.sqrt(np.mean(np.sum(data.actions.astype(np.float64) ** 2, 2)))),
        duplicate_samples=len(data) - len(keys),
    )


# The step bands over which a learner's agreement with the expert is reported.
STEP_BANDS = ((0, 50), (50, 150), (150, 300), (300, 600), (600, 901))


@dataclass(frozen=True)
class Agreement:
    """How a driver's commands agree with the expert's labels at the states it visited, over
    control steps [first, last).

    Attributes:
      cosine: mean cosine between the driver's and the expert's velocity, over the robots of
        the band's samples where both are non-zero.
      moving_at_rest: share of robots the expert would hold still (label 0) that the driver
        moves faster than 0.5 m/s.
      robots: robot-samples in the band.
    """

    first: int
    last: int
    cosine: float
    moving_at_rest: float
    robots: int


def agreement_by_step(root: str | Path) -> list[Agreement]:
    """``Agreement`` per ``STEP_BANDS`` band of a dataset generated with another driver (DAgger
    data stores the driver's commands); [] for expert-driven data."""
    root = Path(root)
    manifest = _read_manifest(root)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for w in range(int(manifest["spec"]["worlds"])):
        path = chunk_path(root, w)
        if path.exists():
            with np.load(path) as z:
                if "driver_actions" not in z.files:
                    return []
                parts.append((z["steps"], z["actions"], z["driver_actions"]))
    if not parts:
        return []
    steps = np.concatenate([np.repeat(p[0], p[1].shape[1]) for p in parts])
    expert = np.concatenate([p[1].reshape(-1, 2) for p in parts]).astype(np.float64)
    driver = np.concatenate([p[2].reshape(-1, 2) for p in parts]).astype(np.float64)
    e, d = np.linalg.norm(expert, axis=1), np.linalg.norm(driver, axis=1)
    both = (e > 0) & (d > 0)
    cos = np.zeros(len(e))
    cos[both] = np.sum(expert[both] * driver[both], axis=1) / (e[both] * d[both])
    out = []
    for first, last in STEP_BANDS:
        band = (steps >= first) & (steps < last)
        if band.any():
            rest, scored = band & (e == 0), band & both
            cosine = float(cos[scored].mean()) if scored.any() else float("nan")
            moving = float((d[rest] > 0.5).mean()) if rest.any() else 0.0
            out.append(Agreement(first, last, cosine, moving, int(band.sum())))
    return out
