"""The street-grid city generator (world.street_points) and the traffic-light cities shipped
in experiments/traffic-lights (made by `lpac-physics points`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lpac_physics.cli import main
from lpac_physics.world.loaders import load_points
from lpac_physics.world.street_points import street_grid_points

SHIPPED = Path(__file__).resolve().parents[1] / "experiments" / "traffic-lights"


def test_points_are_distinct_inside_the_square_and_reproducible():
    a = street_grid_points(np.random.default_rng(5), 60, 1024.0)
    b = street_grid_points(np.random.default_rng(5), 60, 1024.0)
    assert a.shape == (60, 2) and np.array_equal(a, b)
    assert ((a >= 0) & (a <= 1024.0)).all()
    assert len(np.unique(a.round(6), axis=0)) == 60
    assert not np.array_equal(a, street_grid_points(np.random.default_rng(6), 60, 1024.0))
    assert street_grid_points(np.random.default_rng(0), 1, 1024.0).shape == (1, 2)


def test_without_jitter_every_point_is_an_intersection_of_one_turned_grid():
    p = street_grid_points(np.random.default_rng(2), 40, 1024.0, jitter_m=0.0)
    # the nearest other point along the grid: differences are integer combinations of 2 axes
    d = p[1:] - p[0]
    shortest = d[np.argsort(np.hypot(*d.T))[:6]]
    u = shortest[0] / np.linalg.norm(shortest[0])
    along = d @ u
    across = d @ np.array([-u[1], u[0]])
    steps_a = np.abs(along).min(where=np.abs(along) > 1e-6, initial=np.inf)
    steps_b = np.abs(across).min(where=np.abs(across) > 1e-6, initial=np.inf)
    assert np.allclose(along / steps_a, np.round(along / steps_a), atol=1e-6) or np.allclose(
        across / steps_b, np.round(across / steps_b), atol=1e-6)


def test_cities_are_clustered_downtown_not_uniform():
    """Counts in a 4 x 4 grid of quadrats: their variance over their mean is about 1 for
    uniform points and well above it when they gather downtown."""

    def dispersion(p: np.ndarray) -> float:
        counts = np.histogram2d(p[:, 0], p[:, 1], bins=4, range=[[0, 1024], [0, 1024]])[0]
        return counts.var() / counts.mean()

    rng = np.random.default_rng(0)
    city = [dispersion(street_grid_points(np.random.default_rng(s), 50, 1024.0)) for s in range(20)]
    uniform = [dispersion(rng.uniform(0, 1024, (50, 2))) for _ in range(20)]
    assert np.mean(uniform) < 1.3 < 2.0 < np.mean(city)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"count": 0}, "at least one"), ({"size_m": 0.0}, "size_m"),
     ({"block_m": (0.0, 10.0)}, "block_m"), ({"jitter_m": -1.0}, "jitter_m")],
)  # fmt: skip
def test_bad_parameters_name_themselves(kwargs, message):
    args = {"count": 10, "size_m": 1024.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        street_grid_points(np.random.default_rng(0), **args)


def test_the_shipped_cities_are_what_their_command_makes(tmp_path, capsys):
    assert main(["points", "--out", str(tmp_path), "--cities", "50", "--seed", "0"]) == 0
    shipped = sorted(SHIPPED.glob("city-*.csv"))
    assert len(shipped) == 50
    for path in shipped:
        assert path.read_bytes() == (tmp_path / path.name).read_bytes(), path.name
    counts = [len(load_points(p, world_size_m=(1024.0, 1024.0))) for p in shipped]
    assert min(counts) >= 8 and max(counts) <= 100
    assert main(["points", "--out", str(tmp_path), "--cities", "2"]) == 2  # never overwrites
    assert "exists; delete the files" in capsys.readouterr().err
