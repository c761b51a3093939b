"""Evaluation: named controllers on the same M random worlds for T steps, and their statistics.

World w of an evaluation with seed S is the scenario with seed ``world_seed(S, w)`` (field and
starts). Each world's curves are written to ``DIR/worlds/world-NNNNNN.json`` as soon as it is
done, so an interrupted evaluation resumes with the worlds that are missing. The report
(``sim.eval_report.EvalReport``) is ``DIR/eval.json``; with ``paired_against`` = NAME, every
other controller also has ``paired`` (``Paired``): its final cost minus NAME's, world by world,
and their statistics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from lpac_physics.atomic import strict_json, write_text_atomic
from lpac_physics.config import Scenario, same_scenario, to_toml
from lpac_physics.job_folder import JobFolder
from lpac_physics.parallel import ParallelMap, SerialMap
from lpac_physics.progress import Progress
from lpac_physics.sim.eval_report import ControllerStats, EvalReport, Paired
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs, world_seed
from lpac_physics.world.field import ImportanceField

EXPERT = "clairvoyant"
SETTINGS = "settings.json"
WORLD_FILE = "worlds/world-{:06d}.json"


@dataclass(frozen=True)
class EvalTask:
    index: int
    scenario: Scenario
    path: str


def evaluate_world(task: EvalTask) -> dict:
    """Every controller of the scenario on its world; writes and returns the curves."""
    scenario = task.scenario
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    out: dict = {"world": task.index, "seed": scenario.seed, "controllers": {}}
    for name in scenario.run.controllers:
        controller = make_controller(name, scenario, field)
        r = run_controller(controller, scenario, field, starts, scenario.run.steps)
        out["controllers"][name] = {
            "normalized_cost": r.normalized_cost.tolist(),
            "observed_fraction": r.observed_fraction.tolist(),
            "wall_time_s": r.wall_time_s,
            "comm": None if r.comm is None else r.comm.to_json(),
        }
    write_text_atomic(Path(task.path), strict_json(out) + "\n")
    return out


def paired_difference(final: np.ndarray, reference: np.ndarray, against: str) -> Paired:
    """``Paired`` of per-world final costs ``final`` against ``reference`` (same worlds)."""
    d = np.asarray(final, dtype=np.float64) - np.asarray(reference, dtype=np.float64)
    m = len(d)
    se = float(d.std(ddof=1) / math.sqrt(m)) if m > 1 else None
    upper = float(d.mean() + stats.t.ppf(0.95, m - 1) * se) if se is not None else None
    return Paired(against, float(d.mean()), se, upper, int((d < 0).sum()), m, d.tolist())


class EvalJob:
    """One evaluation folder: checks the request, opens (or resumes) ``root``, and lists the
    worlds still to run as ``tasks``; ``add`` takes each finished world and ``finish`` writes
    the report. ``evaluate`` runs one; a sweep runs the tasks of many through one map."""

    def __init__(
        self,
        root: str | Path,
        scenario: Scenario,
        worlds: int,
        seed: int,
        paired_against: str | None = None,
    ) -> None:
        if worlds < 1:
            raise ValueError(f"--worlds must be >= 1, got {worlds}")
        check_controllers(scenario, paired_against)
        self.root = Path(root)
        self.scenario = scenario
        self.worlds = worlds
        self.seed = seed
        self.paired_against = paired_against
        folder = JobFolder(self.root, SETTINGS, WORLD_FILE)
        # world w is the same for any number of worlds: a folder grows or shrinks (--worlds)
        folder.start(
            {"scenario": to_toml(scenario), "worlds": worlds, "seed": seed},
            lambda stored: stored.get("seed") == seed
            and same_scenario(stored.get("scenario"), scenario),
            f"{self.root} holds an evaluation with other settings; use a new --out folder or "
            "the same settings (any number of worlds) to resume it",
            record_new=True,
        )
        write_text_atomic(self.root / "scenario.toml", to_toml(scenario))
        missing = folder.missing(worlds)
        self._results = {w: json.loads(folder.item(w).read_text()) for w in range(worlds)
                         if w not in missing}  # fmt: skip
        self.tasks = [EvalTask(w, scenario.replace(seed=world_seed(seed, w)), str(folder.item(w)))
                      for w in missing]  # fmt: skip

    @property
    def complete(self) -> bool:
        return len(self._results) == self.worlds

    def add(self, result: dict) -> None:
        """A world's result (``evaluate_world``'s)."""
        self._results[int(result["world"])] = result

    def finish(self, wall_time_s: float | None = None) -> EvalReport:
        """The report of all worlds, written to ``eval.json`` and ``eval.csv``; ``wall_time_s``
        the time its tasks took (None where they ran beside others')."""
        if not self.complete:
            raise RuntimeError(f"{self.root}: {self.worlds - len(self._results)} worlds missing")
        per_world = [self._results[w] for w in range(self.worlds)]
        report = summarise(per_world, self.scenario, self.seed, self.paired_against)
        report = dataclasses.replace(report, wall_time_s=wall_time_s)
        write_outputs(self.root, report)
        return report


def check_controllers(scenario: Scenario, paired_against: str | None = None) -> None:
    """Fails now on a bad controller name or policy file, or a ``paired_against`` that is not
    evaluated, rather than in every world."""
    if paired_against is not None and paired_against not in scenario.run.controllers:
        raise ValueError(
            f"--paired-against {paired_against} is not one of the controllers evaluated "
            f"({', '.join(scenario.run.controllers)}); add it with --controller"
        )
    for name in scenario.run.controllers:
        make_controller(name, scenario, ImportanceField(np.zeros((1, 1))))


def evaluate(
    root: str | Path,
    scenario: Scenario,
    worlds: int,
    seed: int,
    parallel_map: ParallelMap | None = None,
    progress: bool | None = None,
    paired_against: str | None = None,
) -> EvalReport:
    """Runs (or resumes) the evaluation into ``root``; returns its report (``eval.json``)."""
    job = EvalJob(root, scenario, worlds, seed, paired_against)
    start = time.perf_counter()
    run = parallel_map or SerialMap()
    with Progress(len(job.tasks), "eval", unit="world", enabled=progress) as bar:
        for _, result in run(evaluate_world, job.tasks):
            job.add(result)
            bar.advance()
    return job.finish(time.perf_counter() - start)


def summarise(
    per_world: list[dict], scenario: Scenario, seed: int, paired_against: str | None = None
) -> EvalReport:
    """The report of the worlds' curves (``evaluate_world``'s, in world order)."""
    names = list(scenario.run.controllers)
    # float64: a world file read back holds null where strict JSON wrote a NaN
    costs = {n: np.array([w["controllers"][n]["normalized_cost"] for w in per_world],
                         dtype=np.float64) for n in names}  # fmt: skip
    observed = {n: np.array([w["controllers"][n]["observed_fraction"] for w in per_world],
                            dtype=np.float64) for n in names}  # fmt: skip
    rivals = [n for n in names if n != EXPERT]
    best = {}
    if rivals:
        stack = np.stack([costs[n] for n in rivals])  # (C, M, T + 1)
        lowest = stack.min(axis=0)
        for c, n in enumerate(rivals):
            best[n] = (stack[c] <= lowest + 1e-12).sum(axis=0)
    expert_final = float(costs[EXPERT][:, -1].mean()) if EXPERT in costs else None
    controllers = []
    for n in names:
        final = costs[n][:, -1]
        paired = None
        if paired_against is not None and n != paired_against:
            paired = paired_difference(final, costs[paired_against][:, -1], paired_against)
        controllers.append(ControllerStats(
            name=n,
            ratio_to_clairvoyant=float(final.mean()) / expert_final if expert_final else None,
            final_mean=float(final.mean()),
            final_std=float(final.std()),
            mean_curve=costs[n].mean(axis=0),
            std_curve=costs[n].std(axis=0),
            best_count_curve=best.get(n),
            observed_mean_curve=observed[n].mean(axis=0),
            observed_std_curve=observed[n].std(axis=0),
            final_per_world=final,
            paired=paired,
        ))  # fmt: skip
    return EvalReport(
        scenario=scenario.name,
        worlds=len(per_world),
        steps=scenario.run.steps,
        seed=seed,
        world_seeds=tuple(int(w["seed"]) for w in per_world),
        dt_s=scenario.control.dt_s,
        controllers=tuple(controllers),
        lpac_policy=scenario.run.policy_file,
    )


def write_outputs(root: Path, report: EvalReport) -> None:
    """``eval.json`` and ``eval.csv``; the figures are ``viz.figures.write_eval_figures``'."""
    write_text_atomic(root / "eval.json", strict_json(report.to_json(), indent=1) + "\n")
    lines = ["step," + ",".join(f"{c.name}_mean,{c.name}_std" for c in report.controllers)]
    for t in range(report.steps + 1):
        cells = (f"{c.mean_curve[t]:.8g},{c.std_curve[t]:.8g}" for c in report.controllers)
        lines.append(f"{t}," + ",".join(cells))
    write_text_atomic(root / "eval.csv", "\n".join(lines) + "\n")


def eval_table(report: EvalReport) -> str:
    w = max([24, *(len(c.name) + 2 for c in report.controllers)])  # lpac:PATH can be long
    head = (
        f"{'controller':<{w}}{'final mean':>12}{'std':>9}{'/ clairvoyant':>15}{'best at end':>13}"
    )
    rows = [head, "-" * len(head)]
    for c in report.controllers:
        ratio = "-" if c.ratio_to_clairvoyant is None else f"{c.ratio_to_clairvoyant:.3f}"
        best = "-" if c.best_count_curve is None else str(int(c.best_count_curve[-1]))
        rows.append(f"{c.name:<{w}}{c.final_mean:>12.4f}{c.final_std:>9.4f}{ratio:>15}{best:>13}")
    paired = [(c.name, c.paired) for c in report.controllers if c.paired is not None]
    if paired:
        rows += ["", f"final cost minus {paired[0][1].against}'s, world by world:"]
        head = f"{'controller':<{w}}{'mean':>12}{'std error':>11}{'95 % upper':>12}{'wins':>10}"
        rows += [head, "-" * len(head)]
        for n, p in paired:
            se = "-" if p.standard_error is None else f"{p.standard_error:.4f}"
            upper = "-" if p.upper_95 is None else f"{p.upper_95:+.4f}"
            rows.append(f"{n:<{w}}{p.mean:>+12.4f}{se:>11}{upper:>12}{f'{p.wins}/{p.worlds}':>10}")
    return "\n".join(rows)
