"""The curves of an evaluation (``eval.json``, see ``sim.evaluation``), checked, as dataclasses.

``EvalCurves.from_report`` takes the report ``evaluate`` returns; ``load_eval`` reads one from an
evaluation folder. Every problem is an ``EvalOutputError`` naming the file, the field and the fix.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

EVAL_FILE = "eval.json"


class EvalOutputError(ValueError):
    """An evaluation folder or report that cannot be plotted."""


@dataclass(frozen=True)
class ControllerCurves:
    """One controller's statistics over the worlds, one value per step (step 0 included)."""

    name: str
    cost_mean: np.ndarray
    cost_std: np.ndarray
    best_count: np.ndarray | None  # None for Clairvoyant, which is not ranked
    observed_mean: np.ndarray
    observed_std: np.ndarray | None  # None in evaluations written before it was recorded


@dataclass(frozen=True)
class EvalCurves:
    scenario: str
    worlds: int
    seed: int
    dt_s: float
    controllers: tuple[ControllerCurves, ...]

    @property
    def steps(self) -> int:
        return len(self.controllers[0].cost_mean) - 1

    @property
    def title(self) -> str:
        return f"{self.scenario}: {self.worlds} worlds, {self.steps} steps (seed {self.seed})"

    @classmethod
    def from_report(cls, report: Mapping[str, Any], source: str = "eval report") -> EvalCurves:
        fix = "rerun `lpac-physics eval` with the same settings (it resumes from worlds/)"
        try:
            return cls._parse(report, source)
        except EvalOutputError as err:
            raise EvalOutputError(f"{err}; {fix}") from None
        except KeyError as err:
            raise EvalOutputError(f"{source}: missing field {err}; {fix}") from None
        except (TypeError, ValueError) as err:
            raise EvalOutputError(f"{source}: {err}; {fix}") from None

    @classmethod
    def _parse(cls, report: Mapping[str, Any], source: str) -> EvalCurves:
        controllers = report["controllers"]
        if not isinstance(controllers, Mapping) or not controllers:
            raise EvalOutputError(f"{source}: 'controllers' is empty")
        return cls(
            scenario=str(report["scenario"]),
            worlds=int(report["worlds"]),
            seed=int(report["seed"]),
            dt_s=float(report["dt_s"]),
            controllers=tuple(
                _controller(str(name), c, f"{source}: controllers.{name}")
                for name, c in controllers.items()
            ),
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


def _optional_curve(c: Mapping[str, Any], key: str, where: str, n: int) -> np.ndarray | None:
    return None if c.get(key) is None else _curve(c, key, where, n)


def _controller(name: str, c: Any, where: str) -> ControllerCurves:
    if not isinstance(c, Mapping):
        raise EvalOutputError(f"{where} is not a JSON object")
    mean = _curve(c, "mean_curve", where, None)
    n = mean.size
    return ControllerCurves(
        name=name,
        cost_mean=mean,
        cost_std=_curve(c, "std_curve", where, n),
        best_count=_optional_curve(c, "best_count_curve", where, n),
        observed_mean=_curve(c, "observed_mean_curve", where, n),
        observed_std=_optional_curve(c, "observed_std_curve", where, n),
    )


def load_eval(eval_dir: str | Path) -> EvalCurves:
    """The curves of the evaluation in ``eval_dir`` (its ``eval.json``)."""
    path = Path(eval_dir) / EVAL_FILE
    if not path.is_file():
        what = "folder not found" if not Path(eval_dir).is_dir() else f"no {EVAL_FILE} in it"
        raise EvalOutputError(
            f"{eval_dir}: {what}; pass a folder written by `lpac-physics eval --out DIR`"
        )
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise EvalOutputError(
            f"{path} is not valid JSON ({err}); rerun `lpac-physics eval` with the same "
            "settings and --out (it resumes from the worlds/ files)"
        ) from None
    if not isinstance(report, Mapping):
        raise EvalOutputError(f"{path}: not a JSON object; rerun `lpac-physics eval`")
    return EvalCurves.from_report(report, str(path))
