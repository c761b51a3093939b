"""Evaluation: named controllers on the same M random worlds for T steps, and their statistics.

World w of an evaluation with seed S is the scenario with seed ``world_seed(S, w)`` (field and
starts). Each world's curves are written to ``DIR/worlds/world-NNNNNN.json`` as soon as it is
done, so an interrupted evaluation resumes with the worlds that are missing. ``DIR/eval.json``:
  controllers: name -> {ratio_to_clairvoyant, final_mean, final_std, mean_curve, std_curve,
                        best_count_curve, observed_mean_curve, observed_std_curve,
                        final_per_world}
``ratio_to_clairvoyant`` is final_mean / Clairvoyant's final_mean (null without Clairvoyant).
``best_count_curve[t]`` counts the worlds where the controller has the lowest cost at step t
among the non-clairvoyant controllers (ties count for each); null for Clairvoyant itself.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lpac_physics.config import ConfigError, Scenario, from_toml, to_toml
from lpac_physics.parallel import ParallelMap, SerialMap
from lpac_physics.progress import Progress
from lpac_physics.sim.outputs import write_text_atomic
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.build import build_field, initial_positions, scenario_rngs, world_seed
from lpac_physics.world.field import ImportanceField

EXPERT = "clairvoyant"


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
        }
    write_text_atomic(Path(task.path), json.dumps(out) + "\n")
    return out


def _same_settings(stored: dict, scenario: Scenario, worlds: int, seed: int) -> bool:
    """Compared as resolved settings, so keys added to the schema later do not break resuming."""
    if stored.get("worlds") != worlds or stored.get("seed") != seed:
        return False
    try:
        return from_toml(stored["scenario"]) == scenario
    except (ConfigError, KeyError, TypeError):
        return False


def _world_path(root: Path, index: int) -> Path:
    return root / "worlds" / f"world-{index:06d}.json"


def evaluate(
    root: str | Path,
    scenario: Scenario,
    worlds: int,
    seed: int,
    parallel_map: ParallelMap | None = None,
    progress: bool | None = None,
) -> dict:
    """Runs (or resumes) the evaluation into ``root``; returns the eval.json content."""
    if worlds < 1:
        raise ValueError(f"--worlds must be >= 1, got {worlds}")
    for name in scenario.run.controllers:  # a bad name or policy file fails here, not per world
        make_controller(name, scenario, ImportanceField(np.zeros((1, 1))))
    root = Path(root)
    (root / "worlds").mkdir(parents=True, exist_ok=True)
    settings = {"scenario": to_toml(scenario), "worlds": worlds, "seed": seed}
    spath = root / "settings.json"
    if spath.exists():
        if not _same_settings(json.loads(spath.read_text()), scenario, worlds, seed):
            raise ValueError(
                f"{root} holds an evaluation with other settings; use a new --out folder or the "
                "same settings to resume it"
            )
    else:
        write_text_atomic(spath, json.dumps(settings, indent=1) + "\n")
    write_text_atomic(root / "scenario.toml", to_toml(scenario))
    results: dict[int, dict] = {}
    tasks = []
    for w in range(worlds):
        path = _world_path(root, w)
        if path.exists():
            results[w] = json.loads(path.read_text())
        else:
            s = scenario.replace(seed=world_seed(seed, w))
            tasks.append(EvalTask(w, s, str(path)))
    start = time.perf_counter()
    run = parallel_map or SerialMap()
    with Progress(len(tasks), "eval", unit="world", enabled=progress) as bar:
        for i, result in run(evaluate_world, tasks):
            results[tasks[i].index] = result
            bar.advance()
    report = summarise([results[w] for w in range(worlds)], scenario, seed)
    report["wall_time_s"] = time.perf_counter() - start
    write_outputs(root, report)
    return report


def summarise(per_world: list[dict], scenario: Scenario, seed: int) -> dict:
    names = list(scenario.run.controllers)
    costs = {n: np.array([w["controllers"][n]["normalized_cost"] for w in per_world])
             for n in names}  # fmt: skip
    observed = {n: np.array([w["controllers"][n]["observed_fraction"] for w in per_world])
                for n in names}  # fmt: skip
    rivals = [n for n in names if n != EXPERT]
    best = {}
    if rivals:
        stack = np.stack([costs[n] for n in rivals])  # (C, M, T + 1)
        lowest = stack.min(axis=0)
        for c, n in enumerate(rivals):
            best[n] = (stack[c] <= lowest + 1e-12).sum(axis=0)
    expert_final = float(costs[EXPERT][:, -1].mean()) if EXPERT in costs else None
    controllers = {}
    for n in names:
        final = costs[n][:, -1]
        controllers[n] = {
            "ratio_to_clairvoyant": (
                float(final.mean()) / expert_final if expert_final else None
            ),
            "final_mean": float(final.mean()),
            "final_std": float(final.std()),
            "mean_curve": costs[n].mean(axis=0).tolist(),
            "std_curve": costs[n].std(axis=0).tolist(),
            "best_count_curve": best[n].tolist() if n in best else None,
            "observed_mean_curve": observed[n].mean(axis=0).tolist(),
            "observed_std_curve": observed[n].std(axis=0).tolist(),
            "final_per_world": final.tolist(),
        }
    return {
        "scenario": scenario.name,
        "worlds": len(per_world),
        "steps": scenario.run.steps,
        "seed": seed,
        "world_seeds": [w["seed"] for w in per_world],
        "dt_s": scenario.control.dt_s,
        "controllers": controllers,
    }


def write_outputs(root: Path, report: dict) -> None:
    from lpac_physics.viz.eval_curves import EvalCurves
    from lpac_physics.viz.figures import write_eval_figures

    write_text_atomic(root / "eval.json", json.dumps(report, indent=1) + "\n")
    c = report["controllers"]
    names = list(c)
    lines = ["step," + ",".join(f"{n}_mean,{n}_std" for n in names)]
    for t in range(report["steps"] + 1):
        cells = (f"{c[n]['mean_curve'][t]:.8g},{c[n]['std_curve'][t]:.8g}" for n in names)
        lines.append(f"{t}," + ",".join(cells))
    write_text_atomic(root / "eval.csv", "\n".join(lines) + "\n")
    write_eval_figures(EvalCurves.from_report(report), root)


def eval_table(report: dict) -> str:
    w = max([24, *(len(n) + 2 for n in report["controllers"])])  # lpac:PATH names can be long
    head = (
        f"{'controller':<{w}}{'final mean':>12}{'std':>9}{'/ clairvoyant':>15}{'best at end':>13}"
    )
    rows = [head, "-" * len(head)]
    for n, c in report["controllers"].items():
        ratio = "-" if c["ratio_to_clairvoyant"] is None else f"{c['ratio_to_clairvoyant']:.3f}"
        best = "-" if c["best_count_curve"] is None else str(c["best_count_curve"][-1])
        rows.append(f"{n:<{w}}{c['final_mean']:>12.4f}{c['final_std']:>9.4f}{ratio:>15}{best:>13}")
    return "\n".join(rows)
