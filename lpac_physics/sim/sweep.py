"""Sweeps: one evaluation per cell of a grid of scenario keys (the paper's experiments).

A sweep file has a ``[sweep]`` table (``SWEEP_KEYS``: an optional base scenario, the
controllers, worlds, steps, seed, an optional ``paired_against`` and ``zip``) and a ``[grid]``
table of scenario keys, each with a list of values. The cells are the Cartesian product of the
grid's axes; the keys of one ``zip`` group vary together (one axis), so their lists must have
the same length. Every cell is validated as a scenario before anything runs. An optional
``[paper]`` table (``PaperClaim``) says what the paper reports for the experiment, for the results
page; it does not change what runs.

Each cell is an evaluation (``sim.evaluation.EvalJob``) in ``DIR/cells/cell-NNNN/``, on the same
worlds (``world_seed(seed, w)``) for every cell. All cells' worlds go through one parallel map,
and every world is written when done, so an interrupted sweep resumes with the worlds missing
and a finished one is not rerun. ``DIR/sweep.json`` is ``SweepReport.to_json``.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lpac_physics.atomic import strict_json, write_text_atomic
from lpac_physics.config import ConfigError, Scenario, load_scenario, read_toml, resolve_paths
from lpac_physics.job_folder import JobFolder, JobFolderError
from lpac_physics.parallel import ParallelMap, SerialMap
from lpac_physics.progress import Progress
from lpac_physics.sim.eval_report import EvalReport
from lpac_physics.sim.evaluation import EvalJob, check_controllers, evaluate_world

SWEEP_FILE = "sweep.json"
SETTINGS = "settings.json"
CELL_DIR = "cells/cell-{:04d}"
# [sweep] keys: (type, default); None = required
SWEEP_KEYS: dict[str, tuple[type, Any]] = {
    "scenario": (str, ""),
    "controllers": (list, None),
    "worlds": (int, None),
    "steps": (int, None),
    "seed": (int, 1000),
    "paired_against": (str, ""),
    "zip": (list, []),
}
# scenario keys a sweep sets itself, from [sweep]
_SET_BY_SWEEP = {"seed": "seed", "run.steps": "steps", "run.controllers": "controllers"}
MAX_CELLS = 10_000


class SweepError(ConfigError):
    """A sweep file or folder that cannot be run as asked; the message says what to fix."""


class SweepFolderError(SweepError, JobFolderError):
    """A sweep folder holding another sweep."""


@dataclass(frozen=True)
class PaperClaim:
    """What the paper reports for a sweep's experiment (its ``[paper]`` table).

    Attributes:
      reference: which figure or table of the paper.
      finding: its result, in words.
      worlds, steps: the paper's evaluation, where the sweep's differs (0: not stated).
      differs: other settings that differ from the paper's (training size, ...), in words.
      ratio_to_clairvoyant: the paper's final cost over Clairvoyant's per controller, where it
        gives one number for every cell (controller names as in ``[sweep] controllers``).
    """

    reference: str
    finding: str
    worlds: int = 0
    steps: int = 0
    differs: str = ""
    ratio_to_clairvoyant: tuple[tuple[str, float], ...] = ()


PAPER_KEYS: dict[str, type] = {"reference": str, "finding": str, "worlds": int, "steps": int,
                               "differs": str, "ratio_to_clairvoyant": dict}  # fmt: skip


def paper_claim(table: Any, controllers: Sequence[str]) -> PaperClaim:
    """The ``[paper]`` table, checked; a ``SweepError`` names the key and the fix."""
    if not isinstance(table, Mapping):
        raise SweepError("[paper] must be a table (reference, finding, ...)")
    unknown = sorted(set(table) - set(PAPER_KEYS))
    if unknown:
        raise SweepError(f"unknown key paper.{unknown[0]} (valid: {', '.join(PAPER_KEYS)})")
    for key in ("reference", "finding"):
        if key not in table:
            raise SweepError(f"paper.{key} is missing; it is required in a [paper] table")
    for key, kind in PAPER_KEYS.items():
        value = table.get(key)
        if value is not None and (not isinstance(value, kind) or isinstance(value, bool)):
            raise SweepError(f"paper.{key} = {value!r}: expected {kind.__name__}")
    ratios = table.get("ratio_to_clairvoyant", {})
    for name, ratio in ratios.items():
        if name not in controllers:
            raise SweepError(f"paper.ratio_to_clairvoyant.{name}: not one of sweep.controllers "
                             f"({', '.join(controllers)})")  # fmt: skip
        if not isinstance(ratio, int | float) or isinstance(ratio, bool) or not ratio > 0:
            raise SweepError(f"paper.ratio_to_clairvoyant.{name} = {ratio!r}: expected a "
                             "number > 0")  # fmt: skip
    return PaperClaim(table["reference"], table["finding"], table.get("worlds", 0),
                      table.get("steps", 0), table.get("differs", ""),
                      tuple((n, float(r)) for n, r in ratios.items()))  # fmt: skip


@dataclass(frozen=True)
class Axis:
    """One dimension of the grid: ``keys`` that vary together and their ``values``, one tuple
    (a value per key) per point."""

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]

    @property
    def label(self) -> str:
        return " / ".join(self.keys)


@dataclass(frozen=True)
class SweepCell:
    """One point of the grid: its scenario keys and values, and the scenario they make."""

    index: int
    params: tuple[tuple[str, Any], ...]
    scenario: Scenario

    @property
    def folder(self) -> str:
        return CELL_DIR.format(self.index)


@dataclass(frozen=True)
class SweepSpec:
    """A sweep file, checked: the base scenario, what every cell evaluates, and the grid.

    Attributes:
      base: the base scenario (the paper's setting if the file names none).
      controllers: evaluated in every cell.
      worlds, steps, seed: every cell's evaluation (the same worlds in every cell).
      paired_against: a controller every other one is paired with (``eval --paired-against``).
      axes: the grid's dimensions, in file order.
      cells: every cell's scenario, validated.
      paper: what the paper reports for this experiment (``[paper]``), or None.
    """

    base: Scenario
    controllers: tuple[str, ...]
    worlds: int
    steps: int
    seed: int
    paired_against: str | None
    axes: tuple[Axis, ...]
    cells: tuple[SweepCell, ...]
    paper: PaperClaim | None = None

    def settings(self) -> dict[str, Any]:
        """What identifies the sweep's results (stored in its folder to resume it)."""
        return {
            "controllers": list(self.controllers),
            "worlds": self.worlds,
            "steps": self.steps,
            "seed": self.seed,
            "paired_against": self.paired_against,
            "axes": [
                {"keys": list(a.keys), "values": [list(v) for v in a.values]} for a in self.axes
            ],
        }


def load_sweep(path: str | Path) -> SweepSpec:
    """The sweep in a TOML file, every cell validated; a ``SweepError`` names the file, the
    key and the fix."""
    path = Path(path)
    data = read_toml(path, "sweep", "a sweep file holds [sweep] and [grid] tables of short "
                     "lists", SweepError)  # fmt: skip
    try:
        return _spec(data, path.parent)
    except ConfigError as err:
        raise SweepError(f"{path}: {err}") from None


def _spec(data: Mapping[str, Any], base_dir: Path) -> SweepSpec:
    unknown = sorted(set(data) - {"sweep", "grid", "paper"})
    if unknown:
        raise SweepError(f"unknown table [{unknown[0]}]; a sweep file has [sweep], [grid] and "
                         "optionally [paper]")  # fmt: skip
    table = data.get("sweep")
    if not isinstance(table, Mapping):
        raise SweepError("no [sweep] table; it names the controllers, worlds and steps")
    options = _options(table)
    base = load_scenario(base_dir / options["scenario"]) if options["scenario"] else Scenario()
    controllers = tuple(options["controllers"])
    if not controllers or not all(isinstance(c, str) for c in controllers):
        raise SweepError("sweep.controllers must be a non-empty list of controller names")
    grid = data.get("grid", {})
    if not isinstance(grid, Mapping):
        raise SweepError("[grid] must be a table of scenario keys, each with a list of values")
    axes = _axes(grid, options["zip"])
    base = base.replace(**{"run.controllers": controllers, "run.steps": options["steps"]})
    paired = options["paired_against"] or None
    if paired is not None and paired not in controllers:
        raise SweepError(f"sweep.paired_against = {paired!r} is not one of sweep.controllers "
                         f"({', '.join(controllers)}); add it there")  # fmt: skip
    try:
        check_controllers(base, paired)
    except (ValueError, OSError) as err:
        raise SweepError(f"sweep.controllers: {err}") from None
    count = math.prod(len(a.values) for a in axes)
    if count > MAX_CELLS:
        raise SweepError(f"the grid has {count:,} cells; at most {MAX_CELLS:,}")
    cells = []
    for index, point in enumerate(itertools.product(*(a.values for a in axes))):
        params = tuple((k, v) for axis, values in zip(axes, point, strict=True)
                       for k, v in zip(axis.keys, values, strict=True))  # fmt: skip
        try:
            scenario = resolve_paths(base.replace(**dict(params)), base_dir)
        except ConfigError as err:
            shown = ", ".join(f"{k} = {v!r}" for k, v in params)
            raise SweepError(f"grid cell {shown}: {err}") from None
        cells.append(SweepCell(index, params, scenario))
    if options["worlds"] < 1:
        raise SweepError(f"sweep.worlds = {options['worlds']}: must be >= 1")
    paper = paper_claim(data["paper"], controllers) if "paper" in data else None
    return SweepSpec(base, controllers, options["worlds"], options["steps"], options["seed"],
                     paired, axes, tuple(cells), paper)  # fmt: skip


def _options(table: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(table) - set(SWEEP_KEYS))
    if unknown:
        raise SweepError(f"unknown key sweep.{unknown[0]} (valid: {', '.join(SWEEP_KEYS)})")
    out = {}
    for key, (kind, default) in SWEEP_KEYS.items():
        if key not in table:
            if default is None:
                raise SweepError(f"sweep.{key} is missing; it is required")
            out[key] = default
            continue
        value = table[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise SweepError(f"sweep.{key} = {value!r}: expected {kind.__name__}")
        out[key] = value
    return out


def _axes(grid: Mapping[str, Any], zip_groups: Sequence[Any]) -> tuple[Axis, ...]:
    for key, values in grid.items():
        if key in _SET_BY_SWEEP:
            raise SweepError(f"grid key {key!r} is set by sweep.{_SET_BY_SWEEP[key]}; "
                             "remove it from [grid]")  # fmt: skip
        if not isinstance(values, list) or not values:
            raise SweepError(f"grid.{key!r} must be a non-empty list of values")
    zipped: dict[str, int] = {}
    for g, group in enumerate(zip_groups):
        if not isinstance(group, list) or len(group) < 2 or not all(
            isinstance(k, str) for k in group
        ):
            raise SweepError(f"sweep.zip[{g}] must list two or more [grid] keys")
        for key in group:
            if key not in grid:
                raise SweepError(f"sweep.zip[{g}] names {key!r}, which is not a [grid] key")
            if key in zipped:
                raise SweepError(f"{key!r} is in two sweep.zip groups")
            zipped[key] = g
        lengths = {k: len(grid[k]) for k in group}
        if len(set(lengths.values())) > 1:
            shown = ", ".join(f"{k} has {n}" for k, n in lengths.items())
            raise SweepError(f"sweep.zip[{g}]: its keys need lists of one length ({shown})")
    axes = []
    done: set[int] = set()
    for key in grid:
        if key not in zipped:
            axes.append(Axis((key,), tuple((v,) for v in grid[key])))
        elif zipped[key] not in done:
            group = zip_groups[zipped[key]]
            done.add(zipped[key])
            axes.append(Axis(tuple(group), tuple(zip(*(grid[k] for k in group), strict=True))))
    return tuple(axes)


@dataclass(frozen=True)
class SweepReport:
    """What ``run_sweep`` returns and writes as ``sweep.json``: each cell's parameters and its
    evaluation's report."""

    spec: SweepSpec
    reports: tuple[EvalReport, ...]
    wall_time_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "lpac-physics/sweep",
            "version": 1,
            **self.spec.settings(),
            "cells": [
                {
                    "params": dict(cell.params),
                    "folder": cell.folder,
                    "controllers": report.to_json()["controllers"],
                }
                for cell, report in zip(self.spec.cells, self.reports, strict=True)
            ],
            "wall_time_s": self.wall_time_s,
        }

    def csv_text(self) -> str:
        """One row per cell and controller: the parameters, then the final-cost figures."""
        keys = [k for axis in self.spec.axes for k in axis.keys]
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow([*keys, "controller", "final_mean", "final_std", "ratio_to_clairvoyant",
                         "paired_against", "paired_mean", "paired_standard_error",
                         "paired_upper_95", "paired_wins"])  # fmt: skip
        for cell, report in zip(self.spec.cells, self.reports, strict=True):
            values = [json.dumps(v) if isinstance(v, list | tuple | dict) else v
                      for _, v in cell.params]  # a list ([[faults]]) as JSON  # fmt: skip
            for c in report.controllers:
                p = c.paired
                writer.writerow([
                    *values, c.name, f"{c.final_mean:.8g}", f"{c.final_std:.8g}",
                    "" if c.ratio_to_clairvoyant is None else f"{c.ratio_to_clairvoyant:.8g}",
                    "" if p is None else p.against, "" if p is None else f"{p.mean:.8g}",
                    "" if p is None or p.standard_error is None else f"{p.standard_error:.8g}",
                    "" if p is None or p.upper_95 is None else f"{p.upper_95:.8g}",
                    "" if p is None else p.wins,
                ])  # fmt: skip
        return out.getvalue()


def run_sweep(
    root: str | Path,
    spec: SweepSpec,
    parallel_map: ParallelMap | None = None,
    progress: bool | None = None,
) -> SweepReport:
    """Runs (or resumes) every cell of ``spec`` into ``root``; writes ``sweep.json`` and
    ``sweep.csv`` and returns the report."""
    root = Path(root)
    folder = JobFolder(root, SETTINGS, CELL_DIR + "/eval.json", SweepFolderError)
    settings = spec.settings()
    folder.start(
        settings, lambda stored: _same_but_worlds(stored, settings),
        f"{root} holds a sweep with other settings; use a new --out folder, or the same sweep "
        "file (with any --worlds) to resume it",
        record_new=True,
    )  # fmt: skip
    jobs = [EvalJob(root / cell.folder, cell.scenario, spec.worlds, spec.seed,
                    spec.paired_against) for cell in spec.cells]  # fmt: skip
    owners = [j for j, job in enumerate(jobs) for _ in job.tasks]
    tasks = [task for job in jobs for task in job.tasks]
    reports: dict[int, EvalReport] = {j: job.finish() for j, job in enumerate(jobs)
                                      if job.complete}  # fmt: skip
    start = time.perf_counter()
    run = parallel_map or SerialMap()
    with Progress(len(tasks), "sweep", unit="world", enabled=progress) as bar:
        for i, result in run(evaluate_world, tasks):
            job = jobs[owners[i]]
            job.add(result)
            if job.complete:
                reports[owners[i]] = job.finish()
            bar.advance()
    report = SweepReport(spec, tuple(reports[j] for j in range(len(jobs))),
                         time.perf_counter() - start)  # fmt: skip
    write_text_atomic(root / SWEEP_FILE, strict_json(report.to_json(), indent=1) + "\n")
    write_text_atomic(root / "sweep.csv", report.csv_text())
    return report


def _same_but_worlds(stored: Any, settings: dict[str, Any]) -> bool:
    """The same sweep, perhaps with another number of worlds a cell (its cells' folders grow
    or shrink as an ``eval``'s do)."""
    new = json.loads(strict_json(settings))
    return {**stored, "worlds": None} == {**new, "worlds": None}
