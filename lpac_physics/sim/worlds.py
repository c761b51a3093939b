"""Build a scenario's field and initial positions (generated or loaded)."""

from __future__ import annotations

import numpy as np

from lpac_physics.config import MAX_CELLS_PER_SIDE, Scenario, check_memory, memory_estimate
from lpac_physics.world import loaders
from lpac_physics.world.field import ImportanceField
from lpac_physics.world.gaussian import (
    GaussianFeatures,
    features_at,
    random_features,
    rasterize,
)


def scenario_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the world and the robots, so changing one leaves the other."""
    world_seq, robots_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(world_seq), np.random.default_rng(robots_seq)


def physics_rng(seed: int) -> np.random.Generator:
    """The physics backend's stream (GPS noise): the third child of the scenario's SeedSequence.

    ``SeedSequence.spawn`` numbers its children, so the first two children (``scenario_rngs``'
    world and robot streams) are the same whether two or three are spawned: adding this stream
    changes no world and no start.
    """
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])


def comm_rng(seed: int) -> np.random.Generator:
    """The channel's stream (lost messages): the fourth child of the scenario's SeedSequence
    (the first three are the same however many are spawned, ``physics_rng``). Every
    controller's run starts it afresh."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])


def world_seed(base_seed: int, index: int) -> int:
    """The scenario seed of world ``index`` of a family of random worlds (datasets, evaluations):
    independent streams for different (base_seed, index) pairs."""
    if base_seed < 0 or index < 0:
        raise ValueError(f"seeds and world indices must be >= 0, got {base_seed}, {index}")
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1, np.uint32)[0])


def scenario_features(scenario: Scenario, rng: np.random.Generator) -> GaussianFeatures | None:
    """The Gaussian features of the scenario, or None when the field comes from a grid file."""
    w = scenario.world
    size = (w.size_m, w.size_m)
    if w.idf_file:
        return None
    if w.features_file:
        return loaders.load_features_json(w.features_file)
    if w.points_file:
        origin = tuple(w.geo_origin_lat_lon) if w.geo_origin_lat_lon else None
        points = loaders.load_points(w.points_file, geo_origin_lat_lon=origin, world_size_m=size)
        return features_at(rng, points, w.sigma_range_m, w.scale_range)
    return random_features(rng, w.num_features, size, w.sigma_range_m, w.scale_range)


def build_field(scenario: Scenario, rng: np.random.Generator) -> ImportanceField:
    """The scenario's importance field; a ValueError if there is nothing to cover or its cost
    would overflow."""
    w = scenario.world
    if w.idf_file:
        _check_grid_fits(scenario)
        field = ImportanceField(loaders.load_grid(w.idf_file), w.resolution_m)
        return _coverable(field, w.idf_file, "scale the grid down", "give it positive cells")
    features = scenario_features(scenario, rng)
    assert features is not None
    cells = round(w.size_m / w.resolution_m)
    values = rasterize(features, (cells, cells), w.resolution_m, w.truncation_sigmas)
    return _coverable(ImportanceField(values, w.resolution_m),
                      w.features_file or w.points_file or "the random features",
                      "lower the features' scale",
                      "put features inside the world, with a positive scale")  # fmt: skip


def _check_grid_fits(scenario: Scenario) -> None:
    """The grid file's size, from its header, against the cell and memory limits."""
    w = scenario.world
    shape = loaders.grid_shape(w.idf_file)
    if len(shape) == 2 and max(shape) > MAX_CELLS_PER_SIDE:
        raise ValueError(f"{w.idf_file}: a grid of {shape[0]} x {shape[1]} cells; at most "
                         f"{MAX_CELLS_PER_SIDE} a side (coarsen it)")  # fmt: skip
    if len(shape) == 2:
        fraction = scenario.comm.range_m / (max(shape) * w.resolution_m)
        need = memory_estimate((shape[0], shape[1]), scenario.robots.count, fraction)
        check_memory(need, f"{w.idf_file}: ")


def _coverable(field: ImportanceField, source: str, if_large: str,
               if_zero: str) -> ImportanceField:  # fmt: skip
    """``field`` if its coverage cost is a finite positive number for any robot positions."""
    with np.errstate(over="ignore"):
        total = float(field.values.sum(dtype=np.float64)) * field.resolution_m**2
        worst = total * float(np.sum(np.square(field.size_m))) * 1e3
    if not np.isfinite(worst):
        raise ValueError(f"{source}: the importance values are too large (their total "
                         f"{total:g} overflows the coverage cost); {if_large}")  # fmt: skip
    if total <= 0:
        raise ValueError(f"{source}: the importance field is zero everywhere, so there is nothing "
                         f"to cover; {if_zero}")  # fmt: skip
    return field


def initial_positions(
    scenario: Scenario, field: ImportanceField, rng: np.random.Generator
) -> np.ndarray:
    """From ``robots.positions_file`` (its count must equal ``robots.count``) or uniform."""
    r = scenario.robots
    if r.positions_file:
        p = loaders.load_positions(r.positions_file, world_size_m=field.size_m)
        if len(p) != r.count:
            raise ValueError(
                f"{r.positions_file}: has {len(p)} positions but robots.count = {r.count}; "
                f"set robots.count = {len(p)}"
            )
        return p
    return rng.uniform((0.0, 0.0), field.size_m, size=(r.count, 2))
