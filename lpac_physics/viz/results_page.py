"""The results page: Markdown from finished sweep folders (``lpac-physics results``).

For every sweep folder, in the order given: the sweep file's header, what the paper reports
for it (the file's ``[paper]`` table: the figure, the finding, the settings that differ), the
settings it ran with, a table with one row per cell (each controller's final cost over
Clairvoyant's, on the same worlds; the paper's figures in a row of their own where it gives
them), every LPAC controller's paired difference world by world (mean, standard error, worlds
where it is lower) with the sweep's ``paired_against`` controller (D-CVT where it names none),
and the sweep's figure (a 2-D grid's heatmaps), copied next to the page.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lpac_physics.atomic import write_text_atomic
from lpac_physics.sim.eval_report import EVAL_FILE
from lpac_physics.sim.evaluation import WORLD_FILE
from lpac_physics.sim.sweep import SWEEP_FILE, PaperClaim, SweepError, paper_claim
from lpac_physics.viz.figures import (
    SWEEP_FIGURE,
    SWEEP_HEATMAP,
    curve_styles,
    lpac_policy_of,
    tick_label,
)

SWEEP_COPY = "sweep.toml"  # the sweep file, kept in its output folder by ``sweep``
PAIRED_BY_DEFAULT = "decentralized-cvt"  # the paper's decentralised baseline


class ResultsError(ValueError):
    """A folder that is not a finished sweep; the message says which and what to do."""


@dataclass(frozen=True)
class CellFinals:
    """One cell: its parameters and each controller's final J / J0, world by world."""

    params: dict[str, Any]
    finals: dict[str, np.ndarray]
    loop_s: float  # the worlds' run-loop seconds, all controllers
    lpac_policy: str  # its eval.json's: what ``lpac`` flew where run.policy_file was set


def read_cells(folder: Path) -> tuple[dict[str, Any], list[CellFinals]]:
    """The sweep's ``sweep.json`` and, per cell, the final costs of its first ``worlds`` world
    files."""
    path = folder / SWEEP_FILE
    if not path.is_file():
        raise ResultsError(f"{folder}: no sweep.json; run `lpac-physics sweep FILE --out "
                           f"{folder}` to the end first")  # fmt: skip
    sweep = json.loads(path.read_text(encoding="utf-8"))
    cells = []
    for cell in sweep["cells"]:
        # a folder grown to more worlds and then reported for fewer holds more: take the first
        worlds = [folder / cell["folder"] / WORLD_FILE.format(w) for w in range(sweep["worlds"])]
        done = sum(w.is_file() for w in worlds)
        if done != len(worlds):
            raise ResultsError(f"{folder / cell['folder']}: {done} of {len(worlds)} worlds; "
                               "finish the sweep first (it resumes)")  # fmt: skip
        finals: dict[str, list[float]] = {}
        loop_s = 0.0
        for world in worlds:
            for name, c in json.loads(world.read_text(encoding="utf-8"))["controllers"].items():
                finals.setdefault(name, []).append(c["normalized_cost"][-1])
                loop_s += c["wall_time_s"] or 0.0
        finals_array = {k: np.array(v, dtype=np.float64) for k, v in finals.items()}  # null: NaN
        report = folder / cell["folder"] / EVAL_FILE
        try:
            lpac_policy = json.loads(report.read_text(encoding="utf-8")).get("lpac_policy", "")
        except (OSError, ValueError) as err:
            raise ResultsError(f"{report}: unreadable ({err}); run the sweep again with the same "
                               "--out to rewrite it") from None  # fmt: skip
        cells.append(CellFinals(cell["params"], finals_array, loop_s, lpac_policy))
    return sweep, cells


def sweep_header(folder: Path) -> list[str]:
    """The leading comment lines of the sweep file kept in ``folder``, without the "#"."""
    path = folder / SWEEP_COPY
    if not path.is_file():
        return []
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        lines.append(line[1:].strip())
    return lines


def sweep_paper(folder: Path, controllers: list[str]) -> PaperClaim | None:
    """The ``[paper]`` table of the sweep file kept in ``folder``, or None."""
    path = folder / SWEEP_COPY
    if not path.is_file():
        return None
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        return paper_claim(data["paper"], controllers) if "paper" in data else None
    except (tomllib.TOMLDecodeError, SweepError) as err:
        raise ResultsError(f"{path}: {err}") from None


def _paper_lines(paper: PaperClaim, sweep: dict[str, Any]) -> list[str]:
    lines = [f"**The paper** ({paper.reference}): {paper.finding}"]
    differ = []
    if paper.worlds and paper.worlds != sweep["worlds"]:
        differ.append(f"{paper.worlds} worlds")
    if paper.steps and paper.steps != sweep["steps"]:
        differ.append(f"{paper.steps} steps")
    if differ:
        lines.append(f"It ran {' and '.join(differ)}.")
    if paper.differs:
        lines.append(paper.differs)
    return [" ".join(lines), ""]


def _paired(a: np.ndarray, b: np.ndarray) -> str:
    d = a - b
    wins = f"({int((d < 0).sum())}/{len(d)})"
    if len(d) < 2:  # one world has no standard error
        return f"{d.mean():+.3f} {wins}"
    return f"{d.mean():+.3f} ± {d.std(ddof=1) / math.sqrt(len(d)):.3f} {wins}"


def section(folder: Path, figures_dir: Path, page_dir: Path) -> str:
    """One sweep's part of the page; its figure is copied into ``figures_dir``."""
    sweep, cells = read_cells(folder)
    header = sweep_header(folder)
    # the title: the header's first words, up to its first parenthesis or colon
    title = re.split(r"[(:]", header[0])[0].strip().rstrip(".") if header else folder.name
    names = [n for n in sweep["controllers"] if n != "clairvoyant"]
    labels = curve_styles(sweep["controllers"], lpac_policy_of([c.lpac_policy for c in cells]))
    against = sweep.get("paired_against") or PAIRED_BY_DEFAULT
    ran = sweep["controllers"]
    lpacs = [n for n in names if n.startswith("lpac") and n != against] if against in ran else []
    keys = list(cells[0].params)
    out = [f"## {title}", ""]
    body = []  # the header up to its "Time:" line (the time and the command follow it)
    for line in header:
        if line.startswith("Time:"):
            break
        body.append(line)
    if body:
        out += [" ".join(body), ""]
    paper = sweep_paper(folder, sweep["controllers"])
    if paper is not None:
        out += _paper_lines(paper, sweep)
    cpu_min = sum(c.loop_s for c in cells) / 60  # stable when a sweep was resumed
    out += [
        f"{sweep['worlds']} worlds a cell (seed {sweep['seed']}), {sweep['steps']} steps, "
        f"{cpu_min:.0f} CPU-min in the run loops; folder `{folder.name}`.",
        "",
    ]
    expert_ran = "clairvoyant" in sweep["controllers"]
    per = " / Clairvoyant" if expert_ran else " (final J / J0)"
    head = [" / ".join(keys) or "cell"] + [labels[n].label + per for n in names]
    head += [f"{labels[n].label} - {labels[against].label} (lower in)" for n in lpacs]
    out += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    papers = dict(paper.ratio_to_clairvoyant) if paper is not None and expert_ran else {}
    if papers:
        row = ["the paper"] + [f"{papers[n]:.1f}" if n in papers else "" for n in names]
        out.append("| " + " | ".join(row + [""] * len(lpacs)) + " |")
    for cell in cells:
        expert = cell.finals.get("clairvoyant")
        row = [" / ".join(tick_label(v) for v in cell.params.values()) or "-"]
        for n in names:
            mean = cell.finals[n].mean()
            row.append(f"{mean / expert.mean():.3f}" if expert is not None else f"{mean:.3f}")
        row += [_paired(cell.finals[n], cell.finals[against]) for n in lpacs]
        out.append("| " + " | ".join(row) + " |")
    out.append("")
    if lpacs:
        last = "The last column" if len(lpacs) == 1 else f"The last {len(lpacs)} columns"
        out += [f"{last}: final J / J0 of LPAC minus {labels[against].label}'s, world by world "
                "(mean ± standard error, and the worlds where LPAC's is lower).", ""]  # fmt: skip
    for figure in sweep_figures(folder):
        figures_dir.mkdir(parents=True, exist_ok=True)
        copy = figures_dir / (folder.name + figure.name.removeprefix("sweep"))
        shutil.copyfile(figure, copy)
        alt = title if figure.name == SWEEP_FIGURE else f"{title}: {copy.stem}"
        out += [f"![{alt}]({copy.relative_to(page_dir).as_posix()})", ""]
    return "\n".join(out)


def sweep_figures(folder: Path) -> list[Path]:
    """The sweep's figure (``sweep.png``), or its heatmaps (``sweep-K.png``, one per
    controller, of a 2-D grid)."""
    if (folder / SWEEP_FIGURE).is_file():
        return [folder / SWEEP_FIGURE]
    heatmaps = []
    while (folder / SWEEP_HEATMAP.format(len(heatmaps))).is_file():
        heatmaps.append(folder / SWEEP_HEATMAP.format(len(heatmaps)))
    return heatmaps


def write_results_page(folders: list[Path], page: Path, intro: str = "") -> Path:
    """``page`` (Markdown) with a section per sweep folder; figures go to ``page``'s folder
    under ``results/``."""
    page = Path(page)
    figures_dir = page.parent / "results"
    parts = ["# Results", "", intro.strip(), ""] if intro.strip() else ["# Results", ""]
    parts += [section(Path(f), figures_dir, page.parent) for f in folders]
    page.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(page, "\n".join(parts).rstrip() + "\n")
    return page
