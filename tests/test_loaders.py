"""Tests for lpac_physics.world.loaders: grids, features, points (text, GeoJSON), positions."""

from __future__ import annotations

import json
import math
import pickle
import re
import zipfile
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from golden import REFERENCE_SEED0

from lpac_physics.world.gaussian import GaussianFeatures, features_at
from lpac_physics.world.loaders import (
    EARTH_RADIUS_M,
    WorldFileError,
    grid_shape,
    load_features_json,
    load_grid,
    load_points,
    load_positions,
)

REFERENCE = REFERENCE_SEED0

M_PER_DEG = EARTH_RADIUS_M * math.pi / 180.0  # ~111195.08 m


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def write_json(path: Path, document: Any) -> Path:
    return write(path, json.dumps(document))


def raises_for(path: Path, problem: str) -> AbstractContextManager[Any]:
    """pytest.raises for a WorldFileError starting with ``path`` and matching ``problem``."""
    return pytest.raises(WorldFileError, match=re.escape(str(path)) + r": .*" + problem)


def feature(mean: Any = (1.0, 2.0), sigma: Any = 3.0, scale: Any = 4.0) -> dict[str, Any]:
    return {"mean": list(mean), "sigma": sigma, "scale": scale}


def point(lon: float, lat: float, *extra: float) -> dict[str, Any]:
    return {"type": "Point", "coordinates": [lon, lat, *extra]}


def collection(*geometries: Any) -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": {}, "geometry": g} for g in geometries],
    }


# --------------------------------------------------------------------------------------------------
# WorldFileError


def test_error_is_value_error_and_pickles() -> None:
    err = WorldFileError("a/b.npy", "broken")
    assert isinstance(err, ValueError)
    assert str(err) == "a/b.npy: broken"
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.path == Path("a/b.npy")


# --------------------------------------------------------------------------------------------------
# Grids


def test_npy_round_trip_keeps_xy_indexing_and_gives_float64(tmp_path: Path) -> None:
    grid = np.arange(12, dtype=np.int32).reshape(3, 4)
    path = tmp_path / "g.npy"
    np.save(path, grid)
    out = load_grid(path)
    assert out.dtype == np.float64 and out.shape == (3, 4)
    np.testing.assert_array_equal(out, grid)


def test_npz_single_array_any_key(tmp_path: Path) -> None:
    grid = np.random.default_rng(0).uniform(size=(5, 7))
    path = tmp_path / "g.npz"
    np.savez(path, whatever=grid)
    np.testing.assert_array_equal(load_grid(path), grid)


def test_npz_multi_key_uses_world_map(tmp_path: Path) -> None:
    grid = np.full((4, 2), 0.5)
    path = tmp_path / "g.npz"
    np.savez_compressed(path, meta=np.zeros(3), grid=np.ones((4, 2)), world_map=grid)
    np.testing.assert_array_equal(load_grid(path), grid)


def test_npz_multi_key_uses_idf(tmp_path: Path) -> None:
    path = tmp_path / "g.npz"
    np.savez(path, a=np.zeros((2, 2)), idf=np.ones((2, 2)))
    np.testing.assert_array_equal(load_grid(path), np.ones((2, 2)))


def test_npz_multi_key_without_grid_key_lists_keys(tmp_path: Path) -> None:
    path = tmp_path / "g.npz"
    np.savez(path, alpha=np.zeros((2, 2)), beta=np.ones((2, 2)))
    with raises_for(path, r"alpha, beta.*world_map, idf, importance, grid"):
        load_grid(path)


def test_npz_with_no_arrays(tmp_path: Path) -> None:
    path = tmp_path / "g.npz"
    np.savez(path)
    with raises_for(path, "holds no arrays"):
        load_grid(path)


def test_reference_world_map() -> None:
    grid = load_grid(REFERENCE / "world_map.npz")
    assert grid.shape == (1024, 1024) and grid.dtype == np.float64
    assert grid.max() == 1.0 and grid.min() >= 0.0


def test_grid_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.npy"
    with raises_for(path, "file not found"):
        load_grid(path)


def test_grid_directory(tmp_path: Path) -> None:
    path = tmp_path / "dir.npy"
    path.mkdir()
    with raises_for(path, "not a regular file"):
        load_grid(path)


def test_grid_wrong_extension(tmp_path: Path) -> None:
    path = write(tmp_path / "g.csv", "1,2\n")
    with raises_for(path, r"unsupported file extension '\.csv'.*\.npy, \.npz"):
        load_grid(path)


@pytest.mark.parametrize("shape", [(6,), (2, 3, 1)])
def test_grid_not_2d(tmp_path: Path, shape: tuple[int, ...]) -> None:
    path = tmp_path / "g.npy"
    np.save(path, np.zeros(shape))
    with raises_for(path, re.escape(f"expected a 2-D (W, H) grid, got an array of shape {shape}")):
        load_grid(path)


def test_grid_empty(tmp_path: Path) -> None:
    path = tmp_path / "g.npy"
    np.save(path, np.zeros((0, 3)))
    with raises_for(path, r"grid is empty \(shape \(0, 3\)\)"):
        load_grid(path)


@pytest.mark.parametrize(
    "array",
    [np.array([["a", "b"]]), np.ones((2, 2), dtype=complex), np.ones((2, 2), dtype=bool)],
)
def test_grid_non_numeric_dtype(tmp_path: Path, array: np.ndarray) -> None:
    path = tmp_path / "g.npy"
    np.save(path, array)
    with raises_for(path, f"non-numeric dtype {array.dtype}"):
        load_grid(path)


def test_grid_non_finite_gives_first_index(tmp_path: Path) -> None:
    grid = np.zeros((3, 4))
    grid[1, 2] = np.nan
    grid[2, 0] = np.inf
    path = tmp_path / "g.npy"
    np.save(path, grid)
    with raises_for(path, r"cell \(1, 2\) is nan"):
        load_grid(path)


def test_grid_negative_gives_first_index_and_value(tmp_path: Path) -> None:
    grid = np.ones((3, 4))
    grid[2, 1] = -0.25
    grid[2, 3] = -5.0
    path = tmp_path / "g.npz"
    np.savez(path, grid=grid)
    with raises_for(path, r"cell \(2, 1\) is negative \(-0\.25\)"):
        load_grid(path)


def test_grid_corrupt_npy_says_what_it_is_not_and_never_to_load_it_unsafely(tmp_path: Path):
    path = tmp_path / "g.npy"
    path.write_bytes(b"this is not a numpy file at all")
    with raises_for(path, r"is not a \.npy file of numbers .*numpy\.save") as err:
        load_grid(path)
    assert "allow_pickle" not in str(err.value)


def test_grid_truncated_npz(tmp_path: Path) -> None:
    good = tmp_path / "good.npz"
    np.savez(good, world_map=np.ones((50, 50)))
    path = tmp_path / "g.npz"
    path.write_bytes(good.read_bytes()[:200])
    with raises_for(path, r"cannot read as a \.npz array file"):
        load_grid(path)


# --------------------------------------------------------------------------------------------------
# Features JSON


def test_features_bare_list(tmp_path: Path) -> None:
    path = write_json(tmp_path / "f.json", [feature((1, 2), 3, 4), feature((5.5, 6), 0.5, 0)])
    got = load_features_json(path)
    assert isinstance(got, GaussianFeatures) and len(got) == 2
    np.testing.assert_array_equal(got.means_m, [[1, 2], [5.5, 6]])
    np.testing.assert_array_equal(got.sigmas_m, [3, 0.5])
    np.testing.assert_array_equal(got.scales, [4, 0])


def test_features_object_form_ignores_other_keys(tmp_path: Path) -> None:
    path = write_json(tmp_path / "f.json", {"seed": 3, "features": [feature()]})
    got = load_features_json(path)
    np.testing.assert_array_equal(got.means_m, [[1, 2]])


@pytest.mark.parametrize("document", [[], {"features": []}])
def test_features_empty_list(tmp_path: Path, document: Any) -> None:
    got = load_features_json(write_json(tmp_path / "f.json", document))
    assert len(got) == 0 and got.means_m.shape == (0, 2)


def test_reference_instance_features() -> None:
    path = REFERENCE / "instance.json"
    raw = json.loads(path.read_text())["features"]
    got = load_features_json(path)
    assert len(got) == 32
    np.testing.assert_array_equal(got.means_m, [f["mean"] for f in raw])
    np.testing.assert_array_equal(got.sigmas_m, [f["sigma"] for f in raw])
    np.testing.assert_array_equal(got.scales, [f["scale"] for f in raw])


def test_features_invalid_json_gives_line_and_column(tmp_path: Path) -> None:
    path = write(tmp_path / "f.json", '[\n  {"mean": [1, 2],\n   "sigma": }\n]')
    with raises_for(path, r"invalid JSON at line 3, column 13"):
        load_features_json(path)


@pytest.mark.parametrize(
    ("document", "problem"),
    [
        ("features", r"the top level must be a JSON list of features, got str"),
        ({"feats": []}, r"no 'features' key \(keys found: feats\)"),
        ({"features": {"a": 1}}, r"'features' must be a JSON list of features, got dict"),
        ([feature(), 3], r"feature 1 must be a JSON object"),
    ],
)
def test_features_wrong_structure(tmp_path: Path, document: Any, problem: str) -> None:
    path = write_json(tmp_path / "f.json", document)
    with raises_for(path, problem):
        load_features_json(path)


def test_features_missing_key(tmp_path: Path) -> None:
    bad = feature()
    del bad["sigma"]
    path = write_json(tmp_path / "f.json", [feature(), bad])
    with raises_for(path, r"feature 1 is missing key 'sigma'.*'mean', 'scale', 'sigma'"):
        load_features_json(path)


def test_features_unknown_key(tmp_path: Path) -> None:
    path = write_json(tmp_path / "f.json", {"features": [{**feature(), "weight": 2}]})
    with raises_for(path, r"feature 0 has unknown key 'weight'.*'mean', 'scale', 'sigma'"):
        load_features_json(path)


@pytest.mark.parametrize(
    ("entry", "problem"),
    [
        (feature(sigma="3"), r"feature 0: 'sigma' must be a finite number, got '3'"),
        (feature(scale=True), r"feature 0: 'scale' must be a finite number, got True"),
        (feature(sigma=float("nan")), r"feature 0: 'sigma' must be a finite number, got nan"),
        (feature(scale=float("inf")), r"feature 0: 'scale' must be a finite number, got inf"),
        (feature(mean=(1, None)), r"feature 0: 'mean' must be a finite number, got None"),
        (feature(sigma=10**400), r"feature 0: 'sigma' must be a finite number"),
        (feature(mean=(1, 2, 3)), r"feature 0: 'mean' must be a list \[x, y\] of 2 numbers"),
        ({**feature(), "mean": 5}, r"feature 0: 'mean' must be a list \[x, y\]"),
        (feature(sigma=0), r"feature 0: 'sigma' must be > 0 metres, got 0"),
        (feature(sigma=-1.5), r"feature 0: 'sigma' must be > 0 metres, got -1.5"),
        (feature(scale=-0.1), r"feature 0: 'scale' must be >= 0, got -0.1"),
    ],
)
def test_features_bad_values(tmp_path: Path, entry: dict[str, Any], problem: str) -> None:
    path = write_json(tmp_path / "f.json", [entry])
    with raises_for(path, problem):
        load_features_json(path)


def test_features_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "missing.json"
    with raises_for(path, "file not found"):
        load_features_json(path)


# --------------------------------------------------------------------------------------------------
# Text points and positions


def test_csv_points_with_header_comments_and_separators(tmp_path: Path) -> None:
    text = "# traffic lights, metres\nx,y\n\n1.5,2\n3 ; 4.25\n  5\t6   # trailing comment\n7, 8\r\n"
    got = load_points(write(tmp_path / "p.csv", text))
    np.testing.assert_array_equal(got, [[1.5, 2], [3, 4.25], [5, 6], [7, 8]])
    assert got.dtype == np.float64


def test_txt_points_no_header(tmp_path: Path) -> None:
    got = load_points(write(tmp_path / "p.txt", "1 2\n3 4\n"))
    np.testing.assert_array_equal(got, [[1, 2], [3, 4]])


def test_empty_points_file_gives_zero_points(tmp_path: Path) -> None:
    got = load_points(write(tmp_path / "p.csv", "x,y\n# nothing yet\n"))
    assert got.shape == (0, 2)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("x,y\n1,2\n3,abc\n", r"line 3 \('3,abc'\): 'abc' is not a number"),
        ("1,2\nx,y\n", r"line 2 \('x,y'\): 'x' is not a number \(only the first line"),
        ("1,2,3\n", r"line 1 \('1,2,3'\): expected 2 values 'x, y'.*got 3"),
        ("# c\n\n5\n", r"line 3 \('5'\): expected 2 values.*got 1"),
        ("1,,2\n", r"line 1 \('1,,2'\): expected 2 values.*got 3"),
        ("1,2\n3,nan\n", r"line 2 \('3,nan'\): 'nan' is not finite"),
    ],
)
def test_text_points_malformed(tmp_path: Path, text: str, problem: str) -> None:
    path = write(tmp_path / "p.csv", text)
    with raises_for(path, problem):
        load_points(path)


def test_points_wrong_extension(tmp_path: Path) -> None:
    path = write(tmp_path / "p.pts", "1 2\n")
    with raises_for(path, r"'\.pts'.*\.csv, \.txt, \.geojson, \.json"):
        load_points(path)


def test_text_points_outside_world(tmp_path: Path) -> None:
    edges = write(tmp_path / "edges.csv", "0,0\n10,12\n")  # the boundary is inside
    np.testing.assert_array_equal(load_points(edges, world_size_m=(10, 12)), [[0, 0], [10, 12]])
    path = write(tmp_path / "p.csv", "x,y\n1,1\n-1,5\n20,5\n10,10\n")
    with raises_for(
        path, r"2 of 4 points are outside the world \[0, 10\] x \[0, 12\] m.*line 3 at \(-1, 5\)"
    ):
        load_points(path, world_size_m=(10, 12))


def test_bad_world_size_argument(tmp_path: Path) -> None:
    path = write(tmp_path / "p.csv", "1,1\n")
    with pytest.raises(ValueError, match="world_size_m must be two positive"):
        load_points(path, world_size_m=(0, 10))


def test_reference_positions() -> None:
    path = REFERENCE / "instance.pos"
    got = load_positions(path, world_size_m=(1024, 1024))
    assert got.shape == (32, 2) and got.dtype == np.float64
    np.testing.assert_allclose(got[0], [127.54409386438914, 295.2507375096080295])


def test_positions_any_extension_and_csv_form(tmp_path: Path) -> None:
    got = load_positions(write(tmp_path / "robots.pos", "x;y\n1;2\n3;4\n"))
    np.testing.assert_array_equal(got, [[1, 2], [3, 4]])


def test_positions_empty(tmp_path: Path) -> None:
    path = write(tmp_path / "r.pos", "# none\n\n")
    with raises_for(path, "holds no positions"):
        load_positions(path)


def test_positions_outside_world_names_line(tmp_path: Path) -> None:
    path = write(tmp_path / "r.pos", "1 1\n2 2\n3 300\n")
    with raises_for(path, r"1 of 3 positions are outside.*line 3 at \(3, 300\) m"):
        load_positions(path, world_size_m=(100, 100))


def test_positions_malformed_names_line(tmp_path: Path) -> None:
    path = write(tmp_path / "r.pos", "1 1\n2 two\n")
    with raises_for(path, r"line 2 \('2 two'\): 'two' is not a number"):
        load_positions(path)


# --------------------------------------------------------------------------------------------------
# GeoJSON points


def test_geojson_collection_point_and_multipoint_with_origin(tmp_path: Path) -> None:
    lat0, lon0 = 37.0, -122.0
    document = collection(
        point(lon0, lat0),  # the origin itself
        {"type": "MultiPoint", "coordinates": [[lon0, lat0 + 0.001], [lon0 + 0.001, lat0, 12.0]]},
    )
    path = write_json(tmp_path / "lights.geojson", document)
    got = load_points(path, geo_origin_lat_lon=(lat0, lon0))
    assert got.shape == (3, 2)
    np.testing.assert_allclose(got[0], [0, 0], atol=1e-9)
    np.testing.assert_allclose(got[1], [0, 111.195], atol=1e-3)  # 0.001 deg of latitude
    np.testing.assert_allclose(got[2], [111.195 * math.cos(math.radians(lat0)), 0], atol=1e-3)


def test_geojson_centred_in_world_without_origin(tmp_path: Path) -> None:
    document = collection(point(10.0, 50.0), point(10.002, 50.002))
    path = write_json(tmp_path / "p.json", document)
    got = load_points(path, world_size_m=(1000, 800))
    np.testing.assert_allclose(got.mean(axis=0), [500, 400], atol=1e-9)
    dy = 0.002 * M_PER_DEG
    dx = 0.002 * M_PER_DEG * math.cos(math.radians(50.001))
    np.testing.assert_allclose(got[1] - got[0], [dx, dy], rtol=1e-9)


def test_geojson_single_feature_and_bare_geometry(tmp_path: Path) -> None:
    origin = (0.0, 0.0)
    feature_doc = {"type": "Feature", "geometry": point(0.0, 0.001), "properties": None}
    got = load_points(write_json(tmp_path / "f.geojson", feature_doc), geo_origin_lat_lon=origin)
    np.testing.assert_allclose(got, [[0, 0.001 * M_PER_DEG]])
    bare = {"type": "MultiPoint", "coordinates": [[0.001, 0.0]]}
    got = load_points(write_json(tmp_path / "g.geojson", bare), geo_origin_lat_lon=origin)
    np.testing.assert_allclose(got, [[0.001 * M_PER_DEG, 0]], atol=1e-9)


def test_geojson_across_antimeridian_with_origin(tmp_path: Path) -> None:
    path = write_json(tmp_path / "p.geojson", point(-179.999, 0.0))
    got = load_points(path, geo_origin_lat_lon=(0.0, 179.999))
    np.testing.assert_allclose(got, [[0.002 * M_PER_DEG, 0]], rtol=1e-6)


def test_geojson_needs_origin_or_world_size(tmp_path: Path) -> None:
    path = write_json(tmp_path / "p.geojson", point(1, 2))
    with raises_for(path, r"pass geo_origin_lat_lon=\(lat, lon\).*or world_size_m"):
        load_points(path)


def test_geojson_outside_world_suggests_fix(tmp_path: Path) -> None:
    document = collection(point(0, 0), point(0, 0.001), point(0, 0.02))
    path = write_json(tmp_path / "p.geojson", document)
    with raises_for(
        path, r"1 of 3 points are outside.*feature 2, point 0 at .*choose geo_origin_lat_lon"
    ):
        load_points(path, geo_origin_lat_lon=(0, 0), world_size_m=(1000, 1000))


@pytest.mark.parametrize(
    ("document", "problem"),
    [
        (collection(point(0, 0), {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}),
         r"feature 1 is a LineString geometry; only Point and MultiPoint"),
        (collection({"type": "Polygon", "coordinates": []}), r"feature 0 is a Polygon geometry"),
        ({"type": "Polygon", "coordinates": []}, r"the geometry is a Polygon geometry"),
        (collection(None), r"feature 0 has no geometry"),
        (collection(point(200, 0)), r"feature 0, point 0: longitude 200 is outside \[-180, 180\]"),
        (collection(point(0, 0), point(45, 95)), r"feature 1, point 0: latitude 95 is outside"),
        (collection({"type": "Point", "coordinates": [1]}), r"feature 0, point 0: a position"),
        (collection(point(1, 2, 3, 4)), r"must be \[lon, lat\] or \[lon, lat, alt\]"),
        (collection({"type": "Point", "coordinates": [1, "2"]}), r"a position must be"),
        ({"type": "MultiPoint", "coordinates": [[0, 0], [1, float("nan")]]},
         r"the geometry, point 1: a position must be"),
        ({"type": "MultiPoint", "coordinates": 5}, r"MultiPoint 'coordinates' must be a list"),
        ({"type": "FeatureCollection"}, r"needs a 'features' list"),
        ({"type": "FeatureCollection", "features": [point(0, 0)]},
         r"feature 0 is not a GeoJSON Feature object"),
        ({"type": "Topology"}, r"unknown GeoJSON type 'Topology'"),
        ({"features": []}, r"is not GeoJSON"),
        ([1, 2], r"is not GeoJSON"),
    ],
)  # fmt: skip
def test_geojson_malformed(tmp_path: Path, document: Any, problem: str) -> None:
    path = write_json(tmp_path / "p.geojson", document)
    with raises_for(path, problem):
        load_points(path, geo_origin_lat_lon=(0.0, 0.0))


def test_geojson_invalid_json(tmp_path: Path) -> None:
    path = write(tmp_path / "p.geojson", '{"type": "Point",\n "coordinates": [1, 2}')
    with raises_for(path, r"invalid JSON at line 2"):
        load_points(path, geo_origin_lat_lon=(0.0, 0.0))


def test_geojson_bad_origin_argument(tmp_path: Path) -> None:
    path = write_json(tmp_path / "p.geojson", point(0, 0))
    with pytest.raises(ValueError, match="geo_origin_lat_lon must be"):
        load_points(path, geo_origin_lat_lon=(91.0, 0.0))


# --------------------------------------------------------------------------------------------------
# features_at (gaussian.py): the points of a points file become features


def test_features_from_points_samples_in_ranges() -> None:
    points = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    got = features_at(np.random.default_rng(7), points, (2.0, 5.0), (0.5, 1.5))
    np.testing.assert_array_equal(got.means_m, points)
    assert np.all((got.sigmas_m >= 2.0) & (got.sigmas_m <= 5.0))
    assert np.all((got.scales >= 0.5) & (got.scales <= 1.5))
    again = features_at(np.random.default_rng(7), points, (2.0, 5.0), (0.5, 1.5))
    np.testing.assert_array_equal(got.sigmas_m, again.sigmas_m)


def test_features_from_points_rejects_bad_input() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"shape \(M, 2\)"):
        features_at(rng, np.zeros((3, 3)), (1, 2), (1, 2))
    with pytest.raises(ValueError, match="sigma_range_m"):
        features_at(rng, np.zeros((3, 2)), (0, 2), (1, 2))
    with pytest.raises(ValueError, match="scale_range"):
        features_at(rng, np.zeros((3, 2)), (1, 2), (2, 1))


def test_grid_shape_reads_the_header_alone(tmp_path: Path) -> None:
    np.save(tmp_path / "g.npy", np.ones((3, 5)))
    np.savez_compressed(tmp_path / "g.npz", grid=np.ones((4, 6)), other=np.ones(2))
    assert grid_shape(tmp_path / "g.npy") == (3, 5)
    assert grid_shape(tmp_path / "g.npz") == (4, 6)
    bomb = tmp_path / "bomb.npz"  # a 40000 x 40000 header over 8 bytes of data
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z, z.open("grid.npy", "w") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f8", "fortran_order": False, "shape": (40000, 40000)})
        f.write(bytes(8))
    assert grid_shape(bomb) == (40000, 40000)
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with raises_for(tmp_path / "bad.npy", "cannot read the header"):
        grid_shape(tmp_path / "bad.npy")
