"""Run outputs: summary.json, cost.csv and the resolved scenario, written atomically; figures
(``cost.png``) are drawn by a ``RunFigure`` the caller passes (the CLI: ``viz.figures.plot_run``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from lpac_physics.atomic import strict_json, write_text_atomic
from lpac_physics.config import Scenario, to_toml
from lpac_physics.interrupts import deferred_interrupt
from lpac_physics.sim.runner import ControllerResult

# draws a run's figures into its folder: (out_dir, scenario, results)
RunFigure = Callable[[Path, Scenario, Sequence[ControllerResult]], None]


def write_run(
    out_dir: Path, scenario: Scenario, results: Sequence[ControllerResult],
    figure: RunFigure | None = None, **extra: object,
) -> None:  # fmt: skip
    """Write every output of a ``run`` into ``out_dir`` (created if needed), ``figure``'s
    included; ``extra`` goes into summary.json. Ctrl-C waits until all are written, so they
    always describe the same controllers."""
    with deferred_interrupt():
        _write_run(out_dir, scenario, results, **extra)
        if figure is not None:
            figure(out_dir, scenario, results)


def _write_run(
    out_dir: Path, scenario: Scenario, results: Sequence[ControllerResult], **extra: object
) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "scenario.toml", to_toml(scenario))
    summary = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "steps": scenario.run.steps,
        "dt_s": scenario.control.dt_s,
        "backend": scenario.run.backend,
        **extra,
        "controllers": {r.name: r.to_json() for r in results},
    }
    write_text_atomic(out_dir / "summary.json", strict_json(summary, indent=1) + "\n")
    names = [r.name for r in results]
    rows = scenario.run.steps + 1  # an interrupted run's missing steps are empty cells
    table = np.full((rows, len(results)), np.nan)
    for k, r in enumerate(results):
        table[: len(r.normalized_cost), k] = r.normalized_cost[:rows]
    lines = ["step," + ",".join(names)]
    lines += [f"{t}," + ",".join("" if np.isnan(v) else f"{v:.10g}" for v in row)
              for t, row in enumerate(table)]  # fmt: skip
    write_text_atomic(out_dir / "cost.csv", "\n".join(lines) + "\n")


def summary_table(results: Sequence[ControllerResult]) -> str:
    """Plain-text table: controller, final cost, ratio to clairvoyant, observed, wall time,
    real-time factor, collisions and events (robots lost)."""
    base = next((r for r in results if r.name == "clairvoyant"), None)
    w = max([20, *(len(r.name) + 2 for r in results)])  # lpac:PATH names can be long
    head = (
        f"{'controller':<{w}}{'final cost':>12}{'/ clairvoyant':>15}{'observed':>10}{'wall s':>9}"
        f"{'RTF':>9}{'collisions':>12}{'events':>8}"
    )
    rows = [head, "-" * len(head)]
    for r in results:
        final = float(r.normalized_cost[-1])
        ratio = "-"
        if base is not None and base.normalized_cost[-1] > 0:
            ratio = f"{final / base.normalized_cost[-1]:.3f}"
        rtf = f"{r.real_time_factor:.1f}x" if math.isfinite(r.real_time_factor) else "-"
        rows.append(
            f"{r.name:<{w}}{final:>12.4f}{ratio:>15}{r.observed_fraction[-1]:>10.3f}"
            f"{r.wall_time_s:>9.2f}{rtf:>9}{r.collisions:>12}{len(r.events):>8}"
        )
    return "\n".join(rows)
