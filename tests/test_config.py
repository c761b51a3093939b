"""Tests for lpac_physics.config: paper defaults, TOML round trip, validation messages, schema."""

from __future__ import annotations

import dataclasses
import re
import tomllib
import typing
from pathlib import Path
from typing import Any

import pytest

from lpac_physics.config import (
    BASELINE_NAMES,
    CONTROLLER_NAMES,
    ConfigError,
    FaultConfig,
    Scenario,
    from_dict,
    load_scenario,
    schema_rows,
    to_dict,
    to_toml,
)


def config_error(data: dict[str, Any]) -> str:
    """The message of the ConfigError that ``from_dict(data)`` raises."""
    with pytest.raises(ConfigError) as info:
        from_dict(data)
    return str(info.value)


def leaf_keys(cls: type = Scenario, prefix: str = "") -> list[str]:
    """Every dotted leaf key of the scenario dataclasses."""
    keys = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        args = typing.get_args(hints[f.name])
        if dataclasses.is_dataclass(hints[f.name]):
            keys += leaf_keys(hints[f.name], f"{prefix}{f.name}.")
        elif args and dataclasses.is_dataclass(args[0]):  # an array of tables, [[faults]]
            keys += leaf_keys(args[0], f"{prefix}{f.name}[].")
        else:
            keys.append(prefix + f.name)
    return keys


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- defaults


def test_defaults_are_the_paper_setting() -> None:
    s = Scenario()
    assert s.world.size_m == 1024.0
    assert s.world.resolution_m == 1.0
    assert s.world.num_features == 32
    assert s.world.sigma_range_m == (40.0, 60.0)
    assert s.world.scale_range == (6.0, 10.0)
    assert s.world.truncation_sigmas == 2.0
    assert s.world.idf_file == s.world.features_file == s.world.points_file == ""
    assert s.world.geo_origin_lat_lon == ()
    assert s.robots.count == 32
    assert s.robots.positions_file == ""
    assert s.sensor.fov_m == 64.0
    assert s.comm.range_m == 128.0
    assert s.control.dt_s == 0.2
    assert s.control.max_speed_mps == 5.0
    assert s.control.local_window_m == 256.0
    assert s.run.steps == 900
    assert s.run.controllers == ("clairvoyant", "centralized-cvt", "decentralized-cvt")
    assert BASELINE_NAMES == s.run.controllers
    assert load_scenario() == s
    assert from_dict({}) == s


# --------------------------------------------------------------------------- round trip


def small_scenario() -> Scenario:
    return Scenario().replace(
        **{
            "name": "small-1.0_b",
            "robots.positions_file": '/data/odd "name" \\ with é.csv',
            "seed": 12345,
            "world.size_m": 96.0,
            "world.resolution_m": 0.5,
            "world.num_features": 3,
            "world.sigma_range_m": (5.0, 7.5),
            "world.scale_range": (0.0, 2.0),
            "world.truncation_sigmas": 3.0,
            "robots.count": 5,
            "sensor.fov_m": 12.0,
            "comm.range_m": 40.0,
            "control.dt_s": 0.1,
            "control.max_speed_mps": 2.5,
            "control.local_window_m": 48.0,
            "control.freeze_oscillating": False,
            "run.steps": 1,
            "run.controllers": ("decentralized-cvt", "clairvoyant"),
        }
    )


@pytest.mark.parametrize("scenario", [Scenario(), small_scenario()], ids=["paper", "small"])
def test_to_toml_round_trip(scenario: Scenario) -> None:
    text = to_toml(scenario)
    data = tomllib.loads(text)
    assert data == to_dict(scenario)
    back = from_dict(data)
    assert back == scenario
    assert to_toml(back) == text


@pytest.mark.parametrize(
    "changes",
    [
        {"world.idf_file": "/data/grid.npy"},
        {"world.features_file": "/data/features.json"},
        {"world.points_file": "/data/points.geojson", "world.geo_origin_lat_lon": (45.0, 7.0)},
    ],
    ids=["idf_file", "features_file", "points_file"],
)
def test_to_toml_round_trip_with_a_file_source(changes: dict[str, Any]) -> None:
    # to_toml writes every key; what it writes for a file-sourced world must load back equal
    scenario = Scenario().replace(**changes)
    assert from_dict(tomllib.loads(to_toml(scenario))) == scenario


def test_to_toml_round_trip_with_control_characters_in_a_string() -> None:
    scenario = Scenario().replace(**{"robots.positions_file": "line one\nline two\x01"})
    assert from_dict(tomllib.loads(to_toml(scenario))) == scenario


@pytest.mark.parametrize("name", ["", "../../x", "/abs/dir", "a b", "$\\alpha$", "x" * 65,
                                  ".hidden", "n" * 100])  # fmt: skip
def test_a_name_that_cannot_name_a_folder_is_refused_up_front(name: str) -> None:
    with pytest.raises(ConfigError, match=r"name = .*: use 1-64 letters") as caught:
        Scenario().replace(name=name)
    assert len(str(caught.value)) < 200


def test_load_scenario_resolves_relative_paths_against_the_files_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "scenarios"
    folder.mkdir()
    write(
        folder / "s.toml",
        'name = "rel"\n[world]\nidf_file = "maps/grid.npy"\n'
        '[robots]\ncount = 2\npositions_file = "../starts.csv"\n',
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    s = load_scenario(Path("..") / "scenarios" / "s.toml")
    assert s.name == "rel"
    assert s.robots.count == 2
    assert Path(s.world.idf_file) == (folder / "maps" / "grid.npy").resolve()
    assert Path(s.robots.positions_file) == (tmp_path / "starts.csv").resolve()
    assert Path(s.world.idf_file).is_absolute()


def test_load_scenario_keeps_absolute_paths(tmp_path: Path) -> None:
    target = (tmp_path / "other" / "f.json").resolve()
    write(tmp_path / "s.toml", f"[world]\nfeatures_file = {str(target)!r}\n")
    assert load_scenario(tmp_path / "s.toml").world.features_file == str(target)


def test_load_scenario_of_written_toml_equals(tmp_path: Path) -> None:
    s = small_scenario()
    path = write(tmp_path / "s.toml", to_toml(s))
    assert load_scenario(path) == s
    assert load_scenario(str(path)) == s


# --------------------------------------------------------------------------- unknown keys


@pytest.mark.parametrize(
    ("data", "key", "suggestion", "valid"),
    [
        ({"wrold": {}}, "wrold", "world", ["name", "seed", "world", "robots", "run"]),
        ({"sede": 3}, "sede", "seed", ["name", "seed", "world", "control"]),
        (
            {"world": {"size": 10.0}},
            "world.size",
            "world.size_m",
            ["size_m", "resolution_m", "num_features", "geo_origin_lat_lon"],
        ),
        ({"robots": {"cout": 3}}, "robots.cout", "robots.count", ["count", "positions_file"]),
        (
            {"control": {"max_speed": 3.0}},
            "control.max_speed",
            "control.max_speed_mps",
            ["dt_s", "max_speed_mps", "local_window_m", "freeze_oscillating"],
        ),
        ({"run": {"step": 3}}, "run.step", "run.steps", ["steps", "controllers"]),
    ],
)
def test_unknown_key_names_the_dotted_key_and_suggests(
    data: dict[str, Any], key: str, suggestion: str, valid: list[str]
) -> None:
    msg = config_error(data)
    assert f"'{key}'" in msg
    assert "did you mean" in msg
    assert f"'{suggestion}'" in msg
    for v in valid:
        assert re.search(rf"\b{v}\b", msg.split("did you mean", 1)[1]), (v, msg)


def test_unknown_key_without_a_close_match_still_lists_valid_keys() -> None:
    msg = config_error({"sensor": {"zzzzzzzz": 1}})
    assert "'sensor.zzzzzzzz'" in msg
    assert "did you mean" not in msg
    assert "fov_m" in msg


def test_section_must_be_a_table() -> None:
    msg = config_error({"world": 3})
    assert "world" in msg and "table" in msg


# --------------------------------------------------------------------------- types and ranges


@pytest.mark.parametrize(
    ("data", "key", "bad", "allowed"),
    [
        ({"world": {"size_m": "big"}}, "world.size_m", "'big'", "a number"),
        ({"world": {"size_m": True}}, "world.size_m", "True", "a number"),
        ({"robots": {"count": 3.0}}, "robots.count", "3.0", "an integer"),
        ({"robots": {"count": "3"}}, "robots.count", "'3'", "an integer"),
        ({"robots": {"count": True}}, "robots.count", "True", "an integer"),
        ({"seed": False}, "seed", "False", "an integer"),
        ({"run": {"steps": True}}, "run.steps", "True", "an integer"),
        ({"control": {"freeze_oscillating": 1}}, "control.freeze_oscillating", "1", "true or"),
        (
            {"control": {"freeze_oscillating": "yes"}},
            "control.freeze_oscillating",
            "'yes'",
            "true or false",
        ),
        ({"name": 3}, "name", "3", "a string"),
        ({"world": {"sigma_range_m": 40}}, "world.sigma_range_m", "40", "a list of 2"),
        ({"world": {"sigma_range_m": [40]}}, "world.sigma_range_m", "[40]", "a list of 2"),
        (
            {"world": {"scale_range": [1, 2, 3]}},
            "world.scale_range",
            "[1, 2, 3]",
            "a list of 2",
        ),
        ({"world": {"sigma_range_m": [40, "x"]}}, "world.sigma_range_m[1]", "'x'", "a number"),
        ({"run": {"controllers": "clairvoyant"}}, "run.controllers", "'clairvoyant'", "a list"),
        ({"run": {"controllers": [1]}}, "run.controllers[0]", "1", "a string"),
        ({"world": {"geo_origin_lat_lon": 45.0}}, "world.geo_origin_lat_lon", "45.0", "a list"),
    ],
)
def test_wrong_type_names_key_value_and_allowed(
    data: dict[str, Any], key: str, bad: str, allowed: str
) -> None:
    msg = config_error(data)
    assert msg.startswith(f"{key} = {bad}"), msg
    assert allowed in msg


@pytest.mark.parametrize(
    ("data", "key", "bad", "allowed"),
    [
        ({"world": {"size_m": -1}}, "world.size_m", "-1", "[1, 1e+06]"),
        ({"world": {"size_m": 0.5}}, "world.size_m", "0.5", "[1, 1e+06]"),
        ({"world": {"resolution_m": 0}}, "world.resolution_m", "0", "(0, 10000]"),
        ({"world": {"num_features": -2}}, "world.num_features", "-2", "[0, 100000]"),
        ({"world": {"sigma_range_m": [0, 10]}}, "world.sigma_range_m[0]", "0", "(0, inf]"),
        ({"world": {"scale_range": [-1, 10]}}, "world.scale_range[0]", "-1", "[0, inf]"),
        ({"world": {"truncation_sigmas": 0}}, "world.truncation_sigmas", "0", "(0, 100]"),
        ({"robots": {"count": 0}}, "robots.count", "0", "[1, 100000]"),
        ({"sensor": {"fov_m": 0}}, "sensor.fov_m", "0", "(0, inf]"),
        ({"comm": {"range_m": -5}}, "comm.range_m", "-5", "[0, inf]"),
        ({"control": {"dt_s": 0}}, "control.dt_s", "0", "(0, 10]"),
        ({"control": {"max_speed_mps": -1.0}}, "control.max_speed_mps", "-1", "(0, inf]"),
        ({"control": {"local_window_m": 0.0}}, "control.local_window_m", "0", "(0, inf]"),
        ({"run": {"steps": -1}}, "run.steps", "-1", "[1, 1e+07]"),
        ({"seed": -1}, "seed", "-1", "[0, "),
    ],
)
def test_out_of_range_names_key_value_and_allowed(
    data: dict[str, Any], key: str, bad: str, allowed: str
) -> None:
    msg = config_error(data)
    assert msg.startswith(f"{key} = {bad}"), msg
    assert "out of range" in msg
    assert allowed in msg


def test_non_finite_number_rejected() -> None:
    msg = config_error({"comm": {"range_m": float("inf")}})
    assert msg.startswith("comm.range_m = inf") and "finite" in msg
    msg = config_error({"world": {"size_m": float("nan")}})
    assert msg.startswith("world.size_m = nan") and "finite" in msg


def test_int_accepted_for_float_and_bounds_inclusive() -> None:
    s = from_dict({"world": {"size_m": 128}, "comm": {"range_m": 0}, "run": {"steps": 1}})
    assert s.world.size_m == 128.0 and isinstance(s.world.size_m, float)
    assert s.comm.range_m == 0.0
    assert s.run.steps == 1
    assert isinstance(from_dict({"world": {"sigma_range_m": [1, 2]}}).world.sigma_range_m[0], float)


# --------------------------------------------------------------------------- controllers


def test_unknown_controller_suggests_the_closest() -> None:
    msg = config_error({"run": {"controllers": ["clairvoyant", "centralised-cvt"]}})
    assert "run.controllers[1]" in msg
    assert "'centralised-cvt'" in msg
    assert "did you mean 'centralized-cvt'" in msg
    for name in CONTROLLER_NAMES:
        assert name in msg


def test_duplicate_controller_rejected() -> None:
    msg = config_error(
        {"run": {"controllers": ["clairvoyant", "decentralized-cvt", "clairvoyant"]}}
    )
    assert "run.controllers" in msg and "twice" in msg


def test_empty_controllers_rejected() -> None:
    msg = config_error({"run": {"controllers": []}})
    assert "run.controllers" in msg and "empty" in msg


def test_controller_subset_and_order_kept() -> None:
    s = from_dict({"run": {"controllers": ["decentralized-cvt", "clairvoyant"]}})
    assert s.run.controllers == ("decentralized-cvt", "clairvoyant")


# --------------------------------------------------------------------------- cross-field checks


@pytest.mark.parametrize("key", ["sigma_range_m", "scale_range"])
def test_range_lower_above_upper(key: str) -> None:
    msg = config_error({"world": {key: [60, 40]}})
    assert f"world.{key}" in msg and "60" in msg and "40" in msg and "exceeds" in msg
    assert getattr(from_dict({"world": {key: [50, 50]}}).world, key) == (50.0, 50.0)


@pytest.mark.parametrize(
    "files",
    [
        {"idf_file": "a.npy", "points_file": "b.csv"},
        {"idf_file": "a.npy", "features_file": "b.json"},
        {"features_file": "a.json", "points_file": "b.csv"},
    ],
)
def test_two_field_sources_rejected(files: dict[str, str]) -> None:
    msg = config_error({"world": files})
    for k in files:
        assert k in msg
    assert "at most one" in msg


@pytest.mark.parametrize("origin", [[45.0], [45.0, 7.0, 1.0]])
def test_geo_origin_wrong_length(origin: list[float]) -> None:
    msg = config_error({"world": {"points_file": "p.geojson", "geo_origin_lat_lon": origin}})
    assert "world.geo_origin_lat_lon" in msg and "[lat, lon]" in msg


@pytest.mark.parametrize("origin", [[91.0, 0.0], [-90.5, 0.0], [0.0, 180.5], [0.0, -181.0]])
def test_geo_origin_out_of_range(origin: list[float]) -> None:
    msg = config_error({"world": {"points_file": "p.geojson", "geo_origin_lat_lon": origin}})
    assert "world.geo_origin_lat_lon" in msg and "[-90, 90]" in msg and "[-180, 180]" in msg


def test_geo_origin_needs_points_file() -> None:
    msg = config_error({"world": {"geo_origin_lat_lon": [45.0, 7.0]}})
    assert "world.geo_origin_lat_lon" in msg and "world.points_file" in msg


def test_geo_origin_with_points_file_accepted() -> None:
    s = from_dict({"world": {"points_file": "p.geojson", "geo_origin_lat_lon": [45, 7]}})
    assert s.world.geo_origin_lat_lon == (45.0, 7.0)
    assert from_dict({"world": {"geo_origin_lat_lon": []}}).world.geo_origin_lat_lon == ()


def test_size_not_a_whole_number_of_cells() -> None:
    msg = config_error({"world": {"size_m": 100.0, "resolution_m": 3.0}})
    assert "world.size_m" in msg and "100" in msg and "whole number" in msg
    msg = config_error({"world": {"size_m": 100.5}})
    assert "world.size_m = 100.5" in msg
    assert from_dict({"world": {"size_m": 100.0, "resolution_m": 2.5}}).world.size_m == 100.0


def test_too_many_cells_rejected() -> None:
    msg = config_error({"world": {"size_m": 100000.0, "resolution_m": 1.0}})
    assert "65536" in msg


def test_fov_smaller_than_a_cell_rejected() -> None:
    msg = config_error({"world": {"resolution_m": 4.0}, "sensor": {"fov_m": 2.0}})
    assert "sensor.fov_m" in msg and "world.resolution_m" in msg


@pytest.mark.parametrize(
    ("source", "key", "value"),
    [
        ("idf_file", "num_features", 4),
        ("idf_file", "size_m", 128.0),
        ("idf_file", "sigma_range_m", [1.0, 2.0]),
        ("idf_file", "scale_range", [1.0, 2.0]),
        ("idf_file", "truncation_sigmas", 3.0),
        ("features_file", "num_features", 4),
        ("features_file", "sigma_range_m", [1.0, 2.0]),
        ("features_file", "scale_range", [1.0, 2.0]),
        ("points_file", "num_features", 4),
    ],
)
def test_keys_without_effect_with_a_file_rejected(source: str, key: str, value: Any) -> None:
    msg = config_error({"world": {source: "some.file", key: value}})
    assert f"world.{key}" in msg and f"world.{source}" in msg and "no effect" in msg


def test_keys_with_effect_alongside_a_file_accepted() -> None:
    s = from_dict({"world": {"points_file": "p.csv", "sigma_range_m": [1.0, 2.0]}})
    assert s.world.sigma_range_m == (1.0, 2.0)
    s = from_dict({"world": {"idf_file": "g.npy", "resolution_m": 2.0}})
    assert s.world.resolution_m == 2.0


# --------------------------------------------------------------------------- files


def test_invalid_toml_names_the_path(tmp_path: Path) -> None:
    path = write(tmp_path / "broken.toml", "[world\nsize_m = 1\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "TOML" in str(info.value)


def test_missing_scenario_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "not found" in str(info.value)


def test_error_in_file_names_path_and_key(tmp_path: Path) -> None:
    path = write(tmp_path / "typo.toml", "[robots]\ncout = 3\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg and "'robots.cout'" in msg and "'robots.count'" in msg


def test_non_utf8_file_rejected(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)


# --------------------------------------------------------------------------- replace / frozen


def test_replace_with_dotted_keys() -> None:
    s = Scenario()
    r = s.replace(**{"run.steps": 10, "world.size_m": 256, "seed": 7, "robots.count": 4})
    assert (r.run.steps, r.world.size_m, r.seed, r.robots.count) == (10, 256.0, 7, 4)
    assert isinstance(r.world.size_m, float)
    assert r.world.num_features == s.world.num_features
    assert s.run.steps == 900  # the original is untouched
    assert (
        r.replace(**{"run.steps": 900, "world.size_m": 1024.0, "seed": 0, "robots.count": 32}) == s
    )
    assert s.replace() == s


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"run.steps": -1}, "run.steps = -1"),
        ({"robots.count": 2.5}, "robots.count = 2.5"),
        ({"run.controllers": ("nope",)}, "run.controllers[0] = 'nope'"),
        ({"run.controllers": ()}, "run.controllers"),
        ({"world.sigma_range_m": (60.0, 40.0)}, "world.sigma_range_m"),
        ({"seed": True}, "seed = True"),
    ],
)
def test_replace_validates(changes: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        Scenario().replace(**changes)
    assert fragment in str(info.value)


def test_replace_unknown_leaf_key() -> None:
    with pytest.raises(ConfigError) as info:
        Scenario().replace(**{"world.sise_m": 3.0})
    assert "world.sise_m" in str(info.value)


def test_replace_unknown_section_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        Scenario().replace(**{"wrold.size_m": 3.0})
    assert "wrold" in str(info.value)


def test_frozen() -> None:
    s = Scenario()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 1  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.world.size_m = 2.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.run.steps = 3  # type: ignore[misc]
    assert isinstance(s.run.controllers, tuple)
    assert isinstance(s.world.sigma_range_m, tuple)
    assert hash(s) == hash(Scenario())


# --------------------------------------------------------------------------- schema


def test_schema_rows_cover_every_leaf_exactly_once() -> None:
    rows = schema_rows()
    keys = [r[0] for r in rows]
    assert len(keys) == len(set(keys))
    assert sorted(keys) == sorted(leaf_keys())
    one_default_fault = Scenario().replace(faults=[dataclasses.asdict(FaultConfig())])
    assert set(keys) == set(_flatten(to_dict(one_default_fault)))
    defaults = _flatten(to_dict(one_default_fault))
    for key, kind, default, _unit, doc in rows:
        assert kind and doc, key
        assert tomllib.loads(f"v = {default}")["v"] == defaults[key], key


def test_schema_rows_units_and_bounds() -> None:
    rows = {r[0]: r for r in schema_rows()}
    assert rows["world.size_m"][3] == "m [1, 1e+06]"
    assert rows["world.resolution_m"][3].startswith("m (0,")
    assert rows["run.controllers"][3] == " | ".join(CONTROLLER_NAMES)
    assert rows["robots.count"][1] == "an integer"
    assert rows["control.freeze_oscillating"][1] == "true or false"


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        elif isinstance(v, list) and v and isinstance(v[0], dict):  # [[faults]]: its first
            out.update(_flatten(v[0], f"{prefix}{k}[]."))
        else:
            out[prefix + k] = v
    return out


def test_strict_json_writes_non_finite_numbers_as_null() -> None:
    import json

    from lpac_physics.atomic import strict_json

    text = strict_json({"a": [1.0, float("nan"), float("inf")], "b": (2, -float("inf")), "c": "x"})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in strict JSON")) == {
        "a": [1.0, None, None], "b": [2, None], "c": "x"}


def test_a_run_that_cannot_fit_is_refused_before_anything_is_allocated(monkeypatch) -> None:
    from lpac_physics import config

    monkeypatch.setattr(config, "memory_limit_bytes", lambda: 1 << 30)
    Scenario()  # the paper's: about 45 MB
    with pytest.raises(ConfigError, match=r"needs about 10\.0 GiB \(world\.size_m / "
                       r"world\.resolution_m: 10\.0 GiB\), more than the 1\.0 GiB"):  # fmt: skip
        Scenario().replace(**{"world.size_m": 16384.0})
    with pytest.raises(ConfigError, match=r"robots\.count with comm\.range_m"):
        Scenario().replace(**{"robots.count": 20000, "comm.range_m": 1024.0})
    e = config.memory_estimate(1024, 32, 0.125)
    assert e.field == 40 * 1024**2 and e.sensed == 36 * 33 * 1024 and e.graph > 0


@pytest.mark.parametrize("key", ["sensor.fov_m", "control.local_window_m"])
def test_a_view_larger_than_the_world_is_refused(key: str) -> None:
    with pytest.raises(ConfigError, match=rf"{re.escape(key)} = 1e\+300 is more than 4 x "):
        Scenario().replace(**{key: 1e300})


@pytest.mark.parametrize("toml", [
    'name = "x"\nseed = ' + "[" * 100_000 + "]" * 100_000,
    '[robots]\npositions_file = "' + "p" * 5_000_000 + '"',
    '[run]\nbackend = "' + "b" * 5_000_000 + '"',
    "k" * 5_000_000 + " = 1",
    "[run]\ncontrollers = [" + '"lpac",' * 100_000 + "]",
])  # fmt: skip
def test_a_hostile_scenario_file_ends_in_one_short_line(toml: str, tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as caught:
        load_scenario(path)
    assert len(str(caught.value)) < 300 and "\n" not in str(caught.value)
