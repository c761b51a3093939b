"""The report of an evaluation (``sim.evaluation.evaluate``) as dataclasses, and its JSON form.

``EvalReport.to_json`` is ``eval.json``; ``EvalReport.from_json`` reads one back, checked, and
``load_eval`` reads it from an evaluation folder. Every problem is an ``EvalOutputError`` naming
the file, the field and the fix.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

EVAL_FILE = "eval.json"
_FIX = "rerun `lpac-physics eval` with the same settings and --out (it resumes from worlds/)"


class EvalOutputError(ValueError):
    """An evaluation folder or report that cannot be read."""


@dataclass(frozen=True)
class Paired:
    """A controller's final cost minus another's on the same worlds.

    Attributes:
      against: the other controller.
      mean: mean difference over the worlds (negative: this controller ends lower).
      standard_error: std of the differences (ddof 1) / sqrt(worlds); None for one world.
      upper_95: one-sided 95 % upper confidence bound on the mean difference (Student's t,
        worlds - 1 degrees of freedom); below 0 means lower with 95 % confidence. None for one
        world.
      wins: worlds where this controller ends strictly lower.
      worlds: number of worlds.
      per_world: the differences, world by world.
    """

    against: str
    mean: float
    standard_error: float | None
    upper_95: float | None
    wins: int
    worlds: int
    per_world: list[float]


@dataclass(frozen=True)
class ControllerStats:
    """One controller over the evaluation's worlds; curves have one value per step, step 0
    included.

    Attributes:
      name: the controller ("clairvoyant", "lpac:PATH", ...).
      ratio_to_clairvoyant: final_mean / Clairvoyant's final_mean (None without Clairvoyant).
      final_mean, final_std: of the final normalised cost J_T / J_0 over the worlds.
      mean_curve, std_curve: of J_t / J_0 over the worlds.
      best_count_curve: worlds where it has the lowest cost at step t among the
        non-clairvoyant controllers (ties count for each); None for Clairvoyant.
      observed_mean_curve, observed_std_curve: of the observed fraction (std None in
        evaluations written before it was recorded).
      final_per_world: J_T / J_0 world by world (None in evaluations written before it).
      paired: against ``evaluate``'s ``paired_against`` (None without it, and for that one).
    """

    name: str
    ratio_to_clairvoyant: float | None
    final_mean: float
    final_std: float
    mean_curve: np.ndarray
    std_curve: np.ndarray
    best_count_curve: np.ndarray | None
    observed_mean_curve: np.ndarray
    observed_std_curve: np.ndarray | None
    final_per_world: np.ndarray | None
    paired: Paired | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "name" or (f.name == "paired" and value is None):
                continue
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, Paired):
                value = dataclasses.asdict(value)
            out[f.name] = value
        return out


@dataclass(frozen=True)
class EvalReport:
    """What ``evaluate`` returns and writes as ``eval.json``.

    Attributes:
      scenario: the scenario's name.
      worlds, steps, seed: M worlds (world w's seed is ``world_seed(seed, w)``), T steps.
      world_seeds: each world's scenario seed.
      dt_s: control period, for time axes.
      controllers: in the order they ran.
      wall_time_s: the evaluation's wall time (None where not recorded).
      lpac_policy: the policy file the ``lpac`` controller flew where the scenario's
        ``run.policy_file`` named one; "" for the shipped file.
    """

    scenario: str
    worlds: int
    steps: int
    seed: int
    world_seeds: tuple[int, ...]
    dt_s: float
    controllers: tuple[ControllerStats, ...]
    wall_time_s: float | None = None
    lpac_policy: str = ""

    @property
    def title(self) -> str:
        return f"{self.scenario}: {self.worlds} worlds, {self.steps} steps (seed {self.seed})"

    def controller(self, name: str) -> ControllerStats:
        for c in self.controllers:
            if c.name == name:
                return c
        raise KeyError(f"no controller {name!r} in this evaluation "
                       f"({', '.join(c.name for c in self.controllers)})")  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "worlds": self.worlds,
            "steps": self.steps,
            "seed": self.seed,
            "world_seeds": list(self.world_seeds),
            "dt_s": self.dt_s,
            "controllers": {c.name: c.to_json() for c in self.controllers},
            "wall_time_s": self.wall_time_s,
            "lpac_policy": self.lpac_policy,
        }

    @classmethod
    def from_json(cls, report: Mapping[str, Any], source: str = "eval report") -> EvalReport:
        """The report of ``eval.json``'s content (``source`` names it in errors)."""
        try:
            return _parse(report, source)
        except EvalOutputError as err:
            raise EvalOutputError(f"{err}; {_FIX}") from None
        except KeyError as err:
            raise EvalOutputError(f"{source}: missing field {err}; {_FIX}") from None
        except (TypeError, ValueError) as err:
            raise EvalOutputError(f"{source}: {err}; {_FIX}") from None


def _parse(report: Mapping[str, Any], source: str) -> EvalReport:
    if not isinstance(report, Mapping):
        raise EvalOutputError(f"{source}: not a JSON object")
    controllers = report["controllers"]
    if not isinstance(controllers, Mapping) or not controllers:
        raise EvalOutputError(f"{source}: 'controllers' is empty")
    parsed = tuple(_controller(str(name), c, f"{source}: controllers.{name}")
                   for name, c in controllers.items())  # fmt: skip
    steps = len(parsed[0].mean_curve) - 1
    wall = report.get("wall_time_s")
    return EvalReport(
        scenario=str(report["scenario"]),
        worlds=int(report["worlds"]),
        steps=int(report.get("steps", steps)),
        seed=int(report["seed"]),
        world_seeds=tuple(int(s) for s in report.get("world_seeds", ())),
        dt_s=float(report["dt_s"]),
        controllers=parsed,
        wall_time_s=None if wall is None else float(wall),
        lpac_policy=str(report.get("lpac_policy", "")),
    )


def _curve(c: Mapping[str, Any], key: str, where: str, length: int | None) -> np.ndarray:
    if key not in c:
        raise EvalOutputError(f"{where} has no {key}")
    values = np.asarray(c[key], dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise EvalOutputError(f"{where}.{key} is not a list of numbers")
    if length is not None and values.size != length:
        raise EvalOutputError(f"{where}.{key} has {values.size} values, mean_curve {length}")
    return values


def _optional_curve(c: Mapping[str, Any], key: str, where: str, n: int | None) -> np.ndarray | None:
    return None if c.get(key) is None else _curve(c, key, where, n)


def _optional_float(c: Mapping[str, Any], key: str) -> float | None:
    return None if c.get(key) is None else float(c[key])


def _float_or_nan(value: Any) -> float:
    """A number of the report; null (how strict JSON writes NaN) or absent reads as NaN."""
    return np.nan if value is None else float(value)


def _paired(p: Mapping[str, Any]) -> Paired:
    """``Paired`` of its JSON: a null difference (a NaN in strict JSON) reads as NaN; the
    standard error and bound stay None where one world gives none."""
    per_world = np.asarray(p["per_world"], dtype=np.float64).tolist()
    return Paired(**{**p, "mean": _float_or_nan(p["mean"]), "per_world": per_world})


def _controller(name: str, c: Any, where: str) -> ControllerStats:
    if not isinstance(c, Mapping):
        raise EvalOutputError(f"{where} is not a JSON object")
    mean = _curve(c, "mean_curve", where, None)
    n = mean.size
    paired = c.get("paired")
    return ControllerStats(
        name=name,
        ratio_to_clairvoyant=_optional_float(c, "ratio_to_clairvoyant"),
        final_mean=_float_or_nan(c.get("final_mean", mean[-1])),
        final_std=_float_or_nan(c.get("final_std")),
        mean_curve=mean,
        std_curve=_curve(c, "std_curve", where, n),
        best_count_curve=_optional_curve(c, "best_count_curve", where, n),
        observed_mean_curve=_curve(c, "observed_mean_curve", where, n),
        observed_std_curve=_optional_curve(c, "observed_std_curve", where, n),
        final_per_world=_optional_curve(c, "final_per_world", where, None),
        paired=None if paired is None else _paired(paired),
    )


def load_eval(eval_dir: str | Path) -> EvalReport:
    """The report of the evaluation in ``eval_dir`` (its ``eval.json``)."""
    path = Path(eval_dir) / EVAL_FILE
    if not path.is_file():
        what = "folder not found" if not Path(eval_dir).is_dir() else f"no {EVAL_FILE} in it"
        raise EvalOutputError(
            f"{eval_dir}: {what}; pass a folder written by `lpac-physics eval --out DIR`"
        )
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise EvalOutputError(f"{path} is not valid JSON ({err}); {_FIX}") from None
    return EvalReport.from_json(report, str(path))
