"""Readers for world files: importance grids, Gaussian features, points of interest, robots.

Every reader checks its input before returning and raises :class:`WorldFileError` (a ``ValueError``)
whose message starts with the file path, says what is wrong and how to fix it. All coordinates
returned are local metres, x along the first grid index and y along the second (see ``field.py``).

Formats:
  grid       ``.npy`` (one 2-D array) or ``.npz`` (one array, or a key among ``GRID_KEYS``);
             (W, H) cells indexed ``[x, y]``, finite and non-negative.
  features   JSON: a list of ``{"mean": [x, y], "sigma": s, "scale": a}`` (metres), or an object
             whose ``"features"`` key holds such a list (other keys of the object are ignored).
  points     ``.csv``/``.txt``: one ``x,y`` / ``x y`` / ``x;y`` line per point in metres, an
             optional single header line, ``#`` comments and blank lines ignored; or
             ``.geojson``/``.json`` (RFC 7946, lon/lat degrees) Point and MultiPoint geometries,
             projected to metres.
  positions  the same text format as points, one robot per line (any file extension).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from lpac_physics.world.gaussian import GaussianFeatures

PathLike = str | os.PathLike[str]

GRID_SUFFIXES: tuple[str, ...] = (".npy", ".npz")
GRID_KEYS: tuple[str, ...] = ("world_map", "idf", "importance", "grid")
TEXT_POINT_SUFFIXES: tuple[str, ...] = (".csv", ".txt")
GEOJSON_SUFFIXES: tuple[str, ...] = (".geojson", ".json")
FEATURE_KEYS: tuple[str, ...] = ("mean", "scale", "sigma")
EARTH_RADIUS_M = 6371008.8
"""Mean Earth radius (IUGG), metres."""

_GEOMETRY_TYPES = frozenset(
    {
        "Point",
        "MultiPoint",
        "LineString",
        "MultiLineString",
        "Polygon",
        "MultiPolygon",
        "GeometryCollection",
    }
)
_FIELD_SEPARATOR = re.compile(r"\s*[,;]\s*")


class WorldFileError(ValueError):
    """A world file is missing or malformed; ``str(err)`` is ``"<path>: <problem and fix>"``."""

    def __init__(self, path: PathLike, problem: str) -> None:
        super().__init__(f"{os.fspath(path)}: {problem}")
        self.path = Path(path)
        self.problem = problem

    def __reduce__(self) -> tuple[type[WorldFileError], tuple[Path, str]]:
        return (type(self), (self.path, self.problem))


# --------------------------------------------------------------------------------------------------
# Shared helpers


def _existing_file(path: PathLike) -> Path:
    """``path`` as a Path, or raise if it does not name an existing regular file."""
    p = Path(path)
    if not p.exists():
        raise WorldFileError(
            p, f"file not found; check the path (relative paths start at {Path.cwd()})"
        )
    if not p.is_file():
        raise WorldFileError(p, "is not a regular file (a directory?); pass the path of a file")
    return p


def _check_suffix(path: Path, accepted: tuple[str, ...]) -> str:
    """The lower-case suffix of ``path``, or raise naming the accepted ones."""
    suffix = path.suffix.lower()
    if suffix not in accepted:
        raise WorldFileError(
            path,
            f"unsupported file extension {path.suffix or '(none)'!r}; "
            f"accepted extensions are {', '.join(accepted)}",
        )
    return suffix


def _read_text(path: Path) -> str:
    """The file decoded as UTF-8 (a leading byte-order mark is dropped)."""
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise WorldFileError(
            path, f"is not UTF-8 text ({exc}); save it as UTF-8 or check it is the right file"
        ) from exc
    except OSError as exc:
        raise WorldFileError(path, f"cannot be read ({exc})") from exc


def _read_json(path: Path) -> Any:
    """The parsed JSON document; syntax errors give json's line and column."""
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorldFileError(
            path, f"invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from exc
    except RecursionError:
        raise WorldFileError(path, "is nested too deeply to be a features or points file; "
                             "write a flat list of features") from None


def _finite_float(value: Any) -> float | None:
    """A JSON number (int or float, not bool) as a finite float, else None."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer too large for a float
        return None
    return number if math.isfinite(number) else None


def _world_size(world_size_m: tuple[float, float] | None) -> tuple[float, float] | None:
    """Validated ``(W, H)`` in metres, or None."""
    if world_size_m is None:
        return None
    size = tuple(float(v) for v in world_size_m)
    if len(size) != 2 or not all(math.isfinite(v) and v > 0 for v in size):
        raise ValueError(f"world_size_m must be two positive finite numbers, got {world_size_m!r}")
    return size  # type: ignore[return-value]


def _check_inside(
    path: Path,
    points: np.ndarray,
    labels: list[str],
    world_size_m: tuple[float, float] | None,
    what: str,
    fix: str,
) -> None:
    """Raise if a point of ``points`` (M, 2) is outside [0, W] x [0, H]; ``labels`` locate them."""
    if world_size_m is None or len(points) == 0:
        return
    width, height = world_size_m
    x, y = points[:, 0], points[:, 1]
    outside = (x < 0) | (x > width) | (y < 0) | (y > height)
    if outside.any():
        k = int(np.argmax(outside))
        raise WorldFileError(
            path,
            f"{int(outside.sum())} of {len(points)} {what} are outside the world "
            f"[0, {width:g}] x [0, {height:g}] m; the first is {labels[k]} at "
            f"({x[k]:.6g}, {y[k]:.6g}) m; {fix}",
        )


# --------------------------------------------------------------------------------------------------
# Grids


def _grid_key(path: Path, archive: Any) -> str:
    """The key of an ``.npz``'s one array, or of the first of ``GRID_KEYS`` present."""
    keys = list(archive.files)
    if not keys:
        raise WorldFileError(path, "the .npz archive holds no arrays; save the grid into it")
    if len(keys) == 1:
        return keys[0]
    for key in GRID_KEYS:
        if key in keys:
            return key
    raise WorldFileError(
        path,
        f"the .npz archive holds several arrays ({', '.join(keys)}) and none has a grid key; "
        f"store the grid under one of {', '.join(GRID_KEYS)} or save it alone",
    )


def _grid_from_npz(path: Path, archive: Any) -> np.ndarray:
    return archive[_grid_key(path, archive)]


def _header_shape(f: Any) -> tuple[int, ...]:
    version = np.lib.format.read_magic(f)
    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
            else np.lib.format.read_array_header_2_0)  # fmt: skip
    shape, _, _ = read(f)
    return tuple(int(n) for n in shape)


def grid_shape(path: PathLike) -> tuple[int, ...]:
    """The shape of the grid ``load_grid`` would read, from its header alone: a compressed
    ``.npz`` can inflate to far more memory than it takes on disk, so its size is checked
    before its data is read."""
    p = _existing_file(path)
    suffix = _check_suffix(p, GRID_SUFFIXES)
    try:
        if suffix == ".npy":
            with p.open("rb") as f:
                return _header_shape(f)
        with np.load(p, allow_pickle=False) as archive:
            key = _grid_key(p, archive)
            with archive.zip.open(f"{key}.npy") as f:
                return _header_shape(f)
    except WorldFileError:
        raise
    except Exception as exc:  # numpy and zipfile raise many types on a damaged header
        raise WorldFileError(
            p, f"cannot read the header of a {suffix} array file ({type(exc).__name__}: {exc})"
        ) from None


def _read_array(path: Path, suffix: str) -> np.ndarray:
    """The raw stored array; any numpy read failure becomes a WorldFileError keeping its text."""
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.ndarray):
            return loaded
        with loaded as archive:
            return np.asarray(_grid_from_npz(path, archive))
    except WorldFileError:
        raise
    # numpy raises many types here: ValueError, OSError, EOFError, BadZipFile, zlib.error, ...
    except Exception as exc:
        if "pickled" in str(exc):  # numpy's text would advise loading it unsafely
            raise WorldFileError(
                path, f"is not a {suffix} file of numbers (it is not NumPy's format, or it holds "
                "pickled objects, which are never loaded); save the grid with numpy.save(path, "
                "grid) or numpy.savez(path, grid=grid)"
            ) from None
        raise WorldFileError(
            path, f"cannot read as a {suffix} array file ({type(exc).__name__}: {exc})"
        ) from exc


def _check_grid(path: Path, array: np.ndarray) -> np.ndarray:
    """``array`` as float64 (W, H) after shape, dtype, finiteness and sign checks."""
    if array.ndim != 2:
        raise WorldFileError(
            path, f"expected a 2-D (W, H) grid, got an array of shape {array.shape}"
        )
    if array.size == 0:
        raise WorldFileError(path, f"the grid is empty (shape {array.shape}); it needs >= 1 cell")
    if array.dtype.kind not in "iuf":
        raise WorldFileError(
            path,
            f"the grid has non-numeric dtype {array.dtype}; store real numbers "
            "(e.g. array.astype(np.float64))",
        )
    values = np.asarray(array, dtype=np.float64)
    finite = np.isfinite(values)
    if not finite.all():
        bad = tuple(int(v) for v in np.argwhere(~finite)[0])
        raise WorldFileError(
            path,
            f"cell {bad} is {values[bad]}; replace NaN/inf cells (e.g. with 0) and save again",
        )
    negative = values < 0
    if negative.any():
        bad = tuple(int(v) for v in np.argwhere(negative)[0])
        raise WorldFileError(
            path,
            f"cell {bad} is negative ({values[bad]:.6g}); importance must be >= 0 "
            "(clip or shift the grid)",
        )
    return values


def load_grid(path: PathLike) -> np.ndarray:
    """An importance grid from ``.npy`` or ``.npz``: float64 (W, H), indexed ``[x, y]`` as stored.

    An ``.npz`` with several arrays must hold one under a key in ``GRID_KEYS``.
    """
    p = _existing_file(path)
    suffix = _check_suffix(p, GRID_SUFFIXES)
    return _check_grid(p, _read_array(p, suffix))


# --------------------------------------------------------------------------------------------------
# Gaussian features


def _feature_list(path: Path, document: Any) -> list[Any]:
    """The list of feature entries of a features document."""
    if isinstance(document, dict):
        if "features" not in document:
            found = ", ".join(map(str, document)) or "none"
            raise WorldFileError(
                path,
                f"the JSON object has no 'features' key (keys found: {found}); "
                "put the feature list under 'features' or make the file a bare list",
            )
        document = document["features"]
        where = "'features'"
    else:
        where = "the top level"
    if not isinstance(document, list):
        raise WorldFileError(
            path,
            f"{where} must be a JSON list of features, got {type(document).__name__}; "
            'write [{"mean": [x, y], "sigma": s, "scale": a}, ...]',
        )
    return document


def _feature_number(path: Path, k: int, key: str, value: Any) -> float:
    """A finite JSON number from feature k's ``key``."""
    number = _finite_float(value)
    if number is None:
        raise WorldFileError(path, f"feature {k}: {key!r} must be a finite number, got {value!r}")
    return number


def _parse_feature(path: Path, k: int, entry: Any) -> tuple[float, float, float, float]:
    """Feature k as (mean_x, mean_y, sigma, scale), all checked."""
    allowed = ", ".join(repr(key) for key in FEATURE_KEYS)
    if not isinstance(entry, dict):
        raise WorldFileError(
            path, f"feature {k} must be a JSON object with keys {allowed}, got {entry!r}"
        )
    for key in FEATURE_KEYS:
        if key not in entry:
            raise WorldFileError(
                path, f"feature {k} is missing key {key!r}; each feature needs keys {allowed}"
            )
    for key in entry:
        if key not in FEATURE_KEYS:
            raise WorldFileError(
                path, f"feature {k} has unknown key {key!r}; the allowed keys are {allowed}"
            )
    mean = entry["mean"]
    if not isinstance(mean, list) or len(mean) != 2:
        raise WorldFileError(
            path, f"feature {k}: 'mean' must be a list [x, y] of 2 numbers, got {mean!r}"
        )
    mx, my = (_feature_number(path, k, "mean", v) for v in mean)
    sigma = _feature_number(path, k, "sigma", entry["sigma"])
    scale = _feature_number(path, k, "scale", entry["scale"])
    if sigma <= 0:
        raise WorldFileError(path, f"feature {k}: 'sigma' must be > 0 metres, got {sigma:g}")
    if scale < 0:
        raise WorldFileError(path, f"feature {k}: 'scale' must be >= 0, got {scale:g}")
    return mx, my, sigma, scale


def load_features_json(path: PathLike) -> GaussianFeatures:
    """Gaussian features (means and sigmas in metres) from a JSON list or ``{"features": [...]}``.

    An empty list gives zero features.
    """
    p = _existing_file(path)
    entries = _feature_list(p, _read_json(p))
    rows = np.array([_parse_feature(p, k, e) for k, e in enumerate(entries)], dtype=np.float64)
    rows = rows.reshape(-1, 4)
    return GaussianFeatures(rows[:, :2], rows[:, 2], rows[:, 3])


# --------------------------------------------------------------------------------------------------
# Text point lists (points and robot positions)


def _to_float(text: str) -> float | None:
    """``text`` as a float, or None when it is not a number."""
    try:
        return float(text)
    except ValueError:
        return None


def _split_fields(content: str) -> list[str]:
    """Fields of a line: split on commas/semicolons when present, else on whitespace."""
    if "," in content or ";" in content:
        return _FIELD_SEPARATOR.split(content)
    return content.split()


def _read_xy_text(path: Path) -> tuple[np.ndarray, list[str]]:
    """(M, 2) float64 from ``x,y`` lines, and a ``"line N"`` label per point."""
    rows: list[tuple[float, float]] = []
    labels: list[str] = []
    first_content = True
    for number, raw in enumerate(_read_text(path).split("\n"), start=1):
        content = raw.split("#", 1)[0].strip()
        if not content:
            continue
        fields = _split_fields(content)
        values = [_to_float(f) for f in fields]
        if first_content and all(v is None for v in values):
            first_content = False  # a header such as "x,y"
            continue
        first_content = False
        where = f"line {number} ({raw.strip()!r})"
        if len(fields) != 2:
            raise WorldFileError(
                path,
                f"{where}: expected 2 values 'x, y' separated by a comma, semicolon or "
                f"whitespace, got {len(fields)}",
            )
        for field, value in zip(fields, values, strict=True):
            if value is None:
                raise WorldFileError(
                    path,
                    f"{where}: {field!r} is not a number (only the first line may be a header)",
                )
            if not math.isfinite(value):
                raise WorldFileError(path, f"{where}: {field!r} is not finite")
        rows.append((values[0], values[1]))  # type: ignore[arg-type]
        labels.append(f"line {number}")
    return np.array(rows, dtype=np.float64).reshape(-1, 2), labels


# --------------------------------------------------------------------------------------------------
# GeoJSON points


def _geometries(path: Path, document: Any) -> list[tuple[str, Any]]:
    """(label, geometry) pairs of a FeatureCollection, a Feature or a bare geometry."""
    if not isinstance(document, dict) or not isinstance(document.get("type"), str):
        raise WorldFileError(
            path,
            "is not GeoJSON: expected an object with a 'type' (FeatureCollection, Feature or a "
            "geometry such as Point)",
        )
    kind = document["type"]
    if kind == "FeatureCollection":
        features = document.get("features")
        if not isinstance(features, list):
            raise WorldFileError(path, "the FeatureCollection needs a 'features' list")
        return [_feature_geometry(path, f"feature {k}", f) for k, f in enumerate(features)]
    if kind == "Feature":
        return [_feature_geometry(path, "the feature", document)]
    if kind in _GEOMETRY_TYPES:
        return [("the geometry", document)]
    raise WorldFileError(path, f"unknown GeoJSON type {kind!r}")


def _feature_geometry(path: Path, label: str, feature: Any) -> tuple[str, Any]:
    """(label, geometry) of one Feature object."""
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise WorldFileError(path, f"{label} is not a GeoJSON Feature object")
    geometry = feature.get("geometry")
    if not isinstance(geometry, dict):
        raise WorldFileError(
            path, f"{label} has no geometry; give it a Point or MultiPoint, or remove it"
        )
    return label, geometry


def _geometry_positions(path: Path, label: str, geometry: dict[str, Any]) -> list[Any]:
    """The raw positions of a Point or MultiPoint geometry."""
    kind = geometry.get("type")
    coordinates = geometry.get("coordinates")
    if kind == "Point":
        return [coordinates]
    if kind == "MultiPoint":
        if not isinstance(coordinates, list):
            raise WorldFileError(path, f"{label}: MultiPoint 'coordinates' must be a list")
        return coordinates
    raise WorldFileError(
        path,
        f"{label} is a {kind} geometry; only Point and MultiPoint are supported "
        "(convert it to points, e.g. centroids, or remove it)",
    )


def _lon_lat(path: Path, label: str, position: Any) -> tuple[float, float]:
    """(lon, lat) degrees of one GeoJSON position ``[lon, lat]`` or ``[lon, lat, alt]``."""
    if (
        not isinstance(position, list)
        or len(position) not in (2, 3)
        or any(_finite_float(v) is None for v in position)
    ):
        raise WorldFileError(
            path, f"{label}: a position must be [lon, lat] or [lon, lat, alt], got {position!r}"
        )
    lon, lat = float(position[0]), float(position[1])
    if not -180 <= lon <= 180:
        raise WorldFileError(path, f"{label}: longitude {lon:g} is outside [-180, 180]")
    if not -90 <= lat <= 90:
        raise WorldFileError(
            path,
            f"{label}: latitude {lat:g} is outside [-90, 90] (GeoJSON order is [lon, lat])",
        )
    return lon, lat


def _read_geojson_lon_lat(path: Path) -> tuple[np.ndarray, list[str]]:
    """(M, 2) (lon, lat) degrees of all Point/MultiPoint positions, and a label per point."""
    rows: list[tuple[float, float]] = []
    labels: list[str] = []
    for label, geometry in _geometries(path, _read_json(path)):
        for j, position in enumerate(_geometry_positions(path, label, geometry)):
            point_label = f"{label}, point {j}"
            rows.append(_lon_lat(path, point_label, position))
            labels.append(point_label)
    return np.array(rows, dtype=np.float64).reshape(-1, 2), labels


def _project(lon_lat_deg: np.ndarray, origin_lat_lon: tuple[float, float]) -> np.ndarray:
    """Equirectangular tangent-plane metres (x east, y north) of (lon, lat) about the origin."""
    lat0, lon0 = origin_lat_lon
    dlon = (lon_lat_deg[:, 0] - lon0 + 180.0) % 360.0 - 180.0  # shortest way round
    dlat = lon_lat_deg[:, 1] - lat0
    x = EARTH_RADIUS_M * np.radians(dlon) * math.cos(math.radians(lat0))
    y = EARTH_RADIUS_M * np.radians(dlat)
    return np.column_stack((x, y))


def _check_origin(origin: tuple[float, float]) -> tuple[float, float]:
    """A validated (lat, lon) origin in degrees."""
    lat, lon = (float(v) for v in origin)
    if not (math.isfinite(lat) and -90 <= lat <= 90 and math.isfinite(lon) and -180 <= lon <= 180):
        raise ValueError(
            f"geo_origin_lat_lon must be (lat, lon) with lat in [-90, 90] and lon in "
            f"[-180, 180] degrees, got {origin!r}"
        )
    return lat, lon


def _geojson_points_m(
    path: Path,
    origin: tuple[float, float] | None,
    world_size_m: tuple[float, float] | None,
) -> tuple[np.ndarray, list[str]]:
    """GeoJSON points in local metres, corner at ``origin`` or bounding-box centre at the centre."""
    if origin is None and world_size_m is None:
        raise WorldFileError(
            path,
            "GeoJSON points need a placement: pass geo_origin_lat_lon=(lat, lon) of the "
            "world's corner (x = 0, y = 0), or world_size_m to centre the points in the world",
        )
    lon_lat, labels = _read_geojson_lon_lat(path)
    if len(lon_lat) == 0:
        return np.zeros((0, 2)), labels
    if origin is not None:
        return _project(lon_lat, origin), labels
    assert world_size_m is not None
    lon_c, lat_c = (lon_lat.min(axis=0) + lon_lat.max(axis=0)) / 2
    centre = np.array(world_size_m, dtype=np.float64) / 2
    return _project(lon_lat, (float(lat_c), float(lon_c))) + centre, labels


# --------------------------------------------------------------------------------------------------
# Public point readers


def load_points(
    path: PathLike,
    *,
    geo_origin_lat_lon: tuple[float, float] | None = None,
    world_size_m: tuple[float, float] | None = None,
) -> np.ndarray:
    """Points of interest as (M, 2) float64 metres from ``.csv``/``.txt`` or ``.geojson``/``.json``.

    Text files hold metres already. GeoJSON (lon, lat) degrees are projected onto an
    equirectangular tangent plane (R = ``EARTH_RADIUS_M``): ``geo_origin_lat_lon`` is the (lat, lon)
    of the world corner (0, 0); without it the centre of the points' bounding box goes to the centre
    of the world, which needs ``world_size_m``. With ``world_size_m`` = (W, H) metres every point
    must lie in [0, W] x [0, H]. M may be 0.
    """
    p = _existing_file(path)
    suffix = _check_suffix(p, TEXT_POINT_SUFFIXES + GEOJSON_SUFFIXES)
    size = _world_size(world_size_m)
    origin = None if geo_origin_lat_lon is None else _check_origin(geo_origin_lat_lon)
    if suffix in TEXT_POINT_SUFFIXES:
        points, labels = _read_xy_text(p)
    else:
        points, labels = _geojson_points_m(p, origin, size)
    fix = (
        "choose geo_origin_lat_lon or a larger world_size_m, or crop the file to the world"
        if suffix in GEOJSON_SUFFIXES
        else "use a larger world_size_m or crop the file to the world"
    )
    _check_inside(p, points, labels, size, "points", fix)
    return points


def load_positions(path: PathLike, world_size_m: tuple[float, float] | None = None) -> np.ndarray:
    """Robot initial positions as (N, 2) float64 metres, N >= 1, from an ``x y`` text file.

    Same line format as text points (comma, semicolon or whitespace separated; any extension).
    With ``world_size_m`` = (W, H) every position must lie in [0, W] x [0, H].
    """
    p = _existing_file(path)
    size = _world_size(world_size_m)
    positions, labels = _read_xy_text(p)
    if len(positions) == 0:
        raise WorldFileError(p, "holds no positions; write one 'x y' line per robot, in metres")
    _check_inside(
        p, positions, labels, size, "positions", "move the robots inside or enlarge the world"
    )
    return positions
