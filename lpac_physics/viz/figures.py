"""Static figures of run, evaluation and training outputs (matplotlib, headless), in the look of
the paper's evaluation figures: mean lines with a +-1 std band, its colours and controller names.

The evaluation figures (``write_eval_figures``) are the paper's three: normalised cost over time,
the number of worlds where each controller is best, and the observed area over time.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lpac_physics.atomic import atomic_file
from lpac_physics.config import POLICY_PREFIX, Scenario
from lpac_physics.sim.eval_report import EvalReport

if TYPE_CHECKING:
    from lpac_physics.sim.runner import ControllerResult
    from lpac_physics.sim.sweep import SweepReport

FIGURE_FORMATS = ("png", "pdf")
EVAL_FIGURES = ("cost", "best_count", "observed")  # file stems, in this order

# Serif text and a boxed, lightly gridded axis, as the paper's pgfplots figures.
_PAPER_RC: dict[str, Any] = {
    "font.family": "serif",
    "font.serif": ["STIXGeneral", "DejaVu Serif"],
    "mathtext.fontset": "stix",
    "font.size": 10,
    "axes.labelsize": 11,
    "legend.fontsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.framealpha": 0.85,
    "savefig.dpi": 150,
}


@dataclass(frozen=True)
class CurveStyle:
    label: str
    color: str


# The paper's names and colours (mSteelGray, mGreen, mDarkRed, mDarkBlue).
_PAPER_STYLES = {
    "clairvoyant": CurveStyle("Clairvoyant", "#6e7f80"),
    "centralized-cvt": CurveStyle("Centralized CVT", "#2e8540"),
    "decentralized-cvt": CurveStyle("Decentralized CVT", "#a31f1f"),
    "lpac": CurveStyle("LPAC-K3 (shipped)", "#1f3d8a"),  # lpac_physics/assets/lpac-k3
    # the ablations' policies (lpac_physics/assets/NAME)
    "lpac-k1": CurveStyle("LPAC-K1", "#d9822b"),
    "lpac-k2": CurveStyle("LPAC-K2", "#7b3fa0"),
    "lpac-k3-study": CurveStyle("LPAC-K3 (study)", "#169c9c"),
    "lpac-no-positions": CurveStyle("LPAC-NoPos", "#c2185b"),
    "lpac-no-neighbour-maps": CurveStyle("LPAC-NoNeighborMaps", "#b8860b"),
}
_MORE_COLORS = ("#1f3d8a", "#d9822b", "#7b3fa0", "#169c9c", "#b8860b", "#c2185b", "#4d4d4d")
SWEEP_FIGURE = "sweep.png"  # one cell's cost over time, or a 1-D grid's lines
SWEEP_HEATMAP = "sweep-{}.png"  # a 2-D grid's heatmap of its K-th compared controller


def _short_path(path: str) -> str:
    """A policy file as its folder and name: what tells the files of a study apart."""
    return "/".join(Path(path).parts[-2:])


def _file_label(path: str) -> str:
    return f"LPAC ({_short_path(path)})"


def curve_styles(names: Sequence[str], lpac_policy: str = "") -> dict[str, CurveStyle]:
    """The paper's style for its controllers; policy files and others get the next free colour
    (LPAC's blue first) and a label that names the file. ``lpac_policy``: what the ``lpac``
    controller flew where the scenario's ``run.policy_file`` set it (``lpac_policy_of``); its
    label then names that instead of the shipped file."""
    used = {_PAPER_STYLES[n].color for n in names if n in _PAPER_STYLES}
    free = iter([c for c in _MORE_COLORS if c not in used] or _MORE_COLORS)
    styles = {}
    for name in names:
        if name == "lpac" and lpac_policy:
            styles[name] = CurveStyle(_file_label(lpac_policy), _PAPER_STYLES[name].color)
        elif name in _PAPER_STYLES:
            styles[name] = _PAPER_STYLES[name]
        elif name.startswith(POLICY_PREFIX):
            styles[name] = CurveStyle(_file_label(name[len(POLICY_PREFIX) :]),
                                      next(free, _MORE_COLORS[-1]))  # fmt: skip
        else:
            styles[name] = CurveStyle(name, next(free, _MORE_COLORS[-1]))
    return styles


def lpac_policy_of(files: Sequence[str]) -> str:
    """One ``lpac_policy`` for several evaluations (a sweep's cells): their file where they
    share one, else the key that varies."""
    distinct = set(files)
    return distinct.pop() if len(distinct) == 1 else "run.policy_file"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextmanager
def _figure(xlabel: str, ylabel: str, title: str, path: Path) -> Iterator[Any]:
    """Axes in the paper's style; the figure is saved to ``path`` (format from its suffix)
    under a temporary name and renamed, so a figure is never half written."""
    plt = _pyplot()
    path = Path(path)
    with plt.rc_context(_PAPER_RC):
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        try:
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if title:
                ax.set_title(title, fontsize=10)
            yield ax
            fig.tight_layout()
            with atomic_file(path) as f:
                fig.savefig(f, format=path.suffix.lstrip(".") or "png")
        finally:
            plt.close(fig)


def _step_label(dt_s: float | None) -> str:
    return "Time step" + (f" (dt = {dt_s:g} s)" if dt_s else "")


def _line(ax: Any, y: np.ndarray, style: CurveStyle, std: np.ndarray | None = None) -> None:
    """A thick mean line; with ``std`` the paper's band: a fill between thin dashed bounds."""
    x = np.arange(len(y))
    ax.plot(x, y, color=style.color, linewidth=1.8, label=style.label)
    if std is not None:
        lo, hi = y - std, y + std
        ax.fill_between(x, lo, hi, color=style.color, alpha=0.18, linewidth=0)
        for bound in (lo, hi):
            ax.plot(x, bound, color=style.color, linewidth=0.6, linestyle="--", alpha=0.6)


def _finish(ax: Any, steps: int, legend_loc: str) -> None:
    ax.set_xlim(-0.01 * steps, steps)
    ax.legend(loc=legend_loc)


def plot_curves(
    curves: Mapping[str, np.ndarray],
    path: Path,
    ylabel: str = "Normalized coverage cost",
    dt_s: float | None = None,
    title: str = "",
    lpac_policy: str = "",
) -> None:
    """One line per controller over control steps (a run's ``cost.png``); ``lpac_policy`` as
    for ``curve_styles``."""
    styles = curve_styles(list(curves), lpac_policy)
    with _figure(_step_label(dt_s), ylabel, title, path) as ax:
        for name, curve in curves.items():
            _line(ax, np.asarray(curve), styles[name])
        _finish(ax, max(len(c) for c in curves.values()) - 1, "best")


def plot_run(out_dir: Path, scenario: Scenario, results: Sequence[ControllerResult]) -> None:
    """A run's ``cost.png``: each controller's normalised cost (a ``sim.outputs.RunFigure``)."""
    curves = {r.name: r.normalized_cost for r in results}
    title = f"{scenario.name} (seed {scenario.seed})"
    plot_curves(curves, Path(out_dir) / "cost.png", dt_s=scenario.control.dt_s, title=title,
                lpac_policy=scenario.run.policy_file)  # fmt: skip


def plot_eval_cost(ev: EvalReport, path: Path) -> None:
    """Mean normalised cost over the worlds, with a +-1 std band (the paper's cost figure)."""
    styles = curve_styles([c.name for c in ev.controllers], ev.lpac_policy)
    with _figure(_step_label(ev.dt_s), "Normalized coverage cost", ev.title, path) as ax:
        for c in ev.controllers:
            _line(ax, c.mean_curve, styles[c.name], c.std_curve)
        _finish(ax, ev.steps, "best")


def plot_eval_best_count(ev: EvalReport, path: Path) -> bool:
    """Worlds where each ranked controller has the lowest cost, per step; False (nothing
    written) when no controller is ranked (only Clairvoyant ran)."""
    ranked = [(c.name, c.best_count_curve) for c in ev.controllers
              if c.best_count_curve is not None]  # fmt: skip
    if not ranked:
        return False
    styles = curve_styles([c.name for c in ev.controllers], ev.lpac_policy)
    ylabel = "Worlds with the best performance"
    with _figure(_step_label(ev.dt_s), ylabel, ev.title, path) as ax:
        for name, counts in ranked:
            _line(ax, counts, styles[name])
        ax.set_ylim(-0.05 * ev.worlds, 1.05 * ev.worlds)
        ax.yaxis.get_major_locator().set_params(integer=True)
        _finish(ax, ev.steps, "best")
    return True


def plot_eval_observed(ev: EvalReport, path: Path) -> None:
    """Mean observed area in % of the world, with a +-1 std band where it was recorded."""
    styles = curve_styles([c.name for c in ev.controllers], ev.lpac_policy)
    ylabel = "Observed area (% of the world)"
    with _figure(_step_label(ev.dt_s), ylabel, ev.title, path) as ax:
        for c in ev.controllers:
            std = None if c.observed_std_curve is None else 100.0 * c.observed_std_curve
            _line(ax, 100.0 * c.observed_mean_curve, styles[c.name], std)
        _finish(ax, ev.steps, "best")


def write_eval_figures(
    ev: EvalReport, out_dir: Path, formats: Sequence[str] = ("png",)
) -> list[Path]:
    """The three evaluation figures into ``out_dir`` as ``<stem>.<format>``; returns the files
    written (no best-count figure when only Clairvoyant ran)."""
    bad = sorted(set(formats) - set(FIGURE_FORMATS))
    if bad:
        raise ValueError(f"unknown figure format {bad[0]!r}; choose from {FIGURE_FORMATS}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        cost, best, observed = (out_dir / f"{stem}.{fmt}" for stem in EVAL_FIGURES)
        plot_eval_cost(ev, cost)
        written.append(cost)
        if plot_eval_best_count(ev, best):
            written.append(best)
        plot_eval_observed(ev, observed)
        written.append(observed)
    return written


def plot_losses(
    epochs: Sequence[int], train_loss: Sequence[float], val_loss: Sequence[float], path: Path
) -> None:
    """Training and validation loss per epoch (log scale)."""
    with _figure("Epoch", "MSE (normalised actions)", "training", path) as ax:
        ax.plot(epochs, train_loss, "o-", label="train")
        ax.plot(epochs, val_loss, "s-", label="validation")
        if len(epochs) and min(*train_loss, *val_loss) > 0:
            ax.set_yscale("log")
        ax.legend()


def _sweep_metric(report: EvalReport, name: str, lpac_policy: str) -> tuple[float, float, str]:
    """A controller's figure in one cell: its % lower final cost than the paired controller
    (the paper's "improvement over D-CVT") where the sweep pairs, else its ratio to
    Clairvoyant, else its final J/J0; with its spread and the axis label."""
    c = report.controller(name)
    if c.paired is not None:
        ref = report.controller(c.paired.against).final_mean
        se = c.paired.standard_error or 0.0
        against = curve_styles([c.paired.against], lpac_policy)[c.paired.against].label
        return -100.0 * c.paired.mean / ref, 100.0 * se / ref, f"% lower final cost than {against}"
    if c.ratio_to_clairvoyant is not None:
        expert = c.final_mean / c.ratio_to_clairvoyant
        return c.ratio_to_clairvoyant, c.final_std / expert, "final cost / Clairvoyant's"
    return c.final_mean, c.final_std, "final J / J0"


def _sweep_violins(sweep: SweepReport, axis: Any, names: list[str],
                   styles: dict[str, CurveStyle], out_dir: Path) -> Path:  # fmt: skip
    """``sweep-violins.png``: per cell, a violin per controller of its final cost world by
    world, over Clairvoyant's on the same world where the sweep ran it (the paper's transfer
    figure), else J_T / J_0."""
    path = out_dir / "sweep-violins.png"
    expert = any(c.name == "clairvoyant" for c in sweep.reports[0].controllers)
    width = 0.8 / len(names)
    ylabel = "final cost / Clairvoyant's (per world)" if expert else "final J / J0 (per world)"
    with _figure(axis.label, ylabel, "", path) as ax:
        for k, name in enumerate(names):
            data = []
            for report in sweep.reports:
                finals = np.asarray(report.controller(name).final_per_world, dtype=np.float64)
                if expert:
                    finals = finals / np.asarray(report.controller("clairvoyant").final_per_world)
                data.append(finals)
            where = np.arange(len(data)) + (k - (len(names) - 1) / 2) * width
            parts = ax.violinplot(data, positions=where, widths=0.9 * width, showmedians=True)
            color = styles[name].color
            for body in parts["bodies"]:
                body.set_facecolor(color)
                body.set_alpha(0.35)
            for key in ("cmedians", "cmins", "cmaxes", "cbars"):
                parts[key].set_color(color)
            ax.plot([], [], color=color, label=styles[name].label)
        _set_xticks(ax, np.arange(len(sweep.reports)), _axis_ticks(axis))
        ax.legend()
    return path


def _sweep_rivals(sweep: SweepReport) -> list[str]:
    first = sweep.reports[0]
    skip = {"clairvoyant"} if any(c.ratio_to_clairvoyant is not None for c in first.controllers
                                  if c.name != "clairvoyant") else set()  # fmt: skip
    if sweep.spec.paired_against is not None:
        skip.add(sweep.spec.paired_against)
    return [c.name for c in first.controllers if c.name not in skip]


# past this many ticks on an axis their labels stand on end, in a smaller font
_MANY_TICKS = 10


def _axis_ticks(axis: Any) -> list[str]:
    """An axis' tick labels: each point's values joined by " / "; a key whose values are all
    files of one folder shows their names without it and their suffix ("city-07")."""
    columns = [[Path(v).stem for v in column] if _files_of_one_folder(column)
               else [tick_label(v) for v in column]
               for column in zip(*axis.values, strict=True)]  # fmt: skip
    return [" / ".join(point) for point in zip(*columns, strict=True)]


def _files_of_one_folder(values: Sequence[Any]) -> bool:
    if len(values) < 2 or not all(isinstance(v, str) for v in values):
        return False  # numbers such as 0.5 and 1.5 are not files
    paths = [Path(_short_path(v)) for v in values]
    return (
        all(p.suffix for p in paths)
        and len({p.parent for p in paths}) == 1
        and len({p.stem for p in paths}) == len(paths)
    )


def _set_xticks(ax: Any, where: Any, labels: list[str]) -> None:
    ax.set_xticks(where, labels, **({"rotation": 90, "fontsize": 7}
                                    if len(labels) > _MANY_TICKS else {}))  # fmt: skip


def tick_label(value: Any) -> str:
    """A grid value as a tick label; a list of fault tables as its count by kind ("3 stop"), a
    policy file as its folder and name."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str) and value.endswith(".pt"):
        return _short_path(value)
    if isinstance(value, list | tuple) and all(isinstance(v, dict) and "kind" in v
                                               for v in value):  # fmt: skip
        if not value:
            return "none"
        kinds = sorted({v["kind"] for v in value})
        return " + ".join(f"{sum(v['kind'] == k for v in value)} {k}" for k in kinds)
    return str(value)


def write_sweep_figures(sweep: SweepReport, out_dir: Path) -> list[Path]:
    """The sweep's figure into ``out_dir``: for one cell its cost over time (``sweep.png``) and
    best count, as an ``eval`` draws them; for a 1-D grid a line per controller with a band
    (one std over worlds, or the paired standard error), for a 2-D grid a heatmap per
    controller; none for more than 2 axes (axes of one value do not count). Returns the files
    written."""
    axes = [a for a in sweep.spec.axes if len(a.values) > 1]
    if not axes:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        cost, best = out_dir / SWEEP_FIGURE, out_dir / "sweep-best-count.png"
        plot_eval_cost(sweep.reports[0], cost)
        return [cost, best] if plot_eval_best_count(sweep.reports[0], best) else [cost]
    names = _sweep_rivals(sweep)
    if len(axes) not in (1, 2) or not names:
        return []
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lpac_policy = lpac_policy_of([r.lpac_policy for r in sweep.reports])
    styles = curve_styles(names, lpac_policy)
    if len(axes) == 1:
        path = out_dir / SWEEP_FIGURE
        x = np.arange(len(axes[0].values))
        ylabel = _sweep_metric(sweep.reports[0], names[0], lpac_policy)[2]
        with _figure(axes[0].label, ylabel, "", path) as ax:
            for name in names:
                values = np.array([_sweep_metric(r, name, lpac_policy)[:2] for r in sweep.reports])
                s = styles[name]
                ax.plot(x, values[:, 0], "o-", color=s.color, label=s.label)
                ax.fill_between(x, values[:, 0] - values[:, 1], values[:, 0] + values[:, 1],
                                color=s.color, alpha=0.2, linewidth=0)  # fmt: skip
            _set_xticks(ax, x, _axis_ticks(axes[0]))
            ax.legend()
        return [path, _sweep_violins(sweep, axes[0], names, styles, out_dir)]
    rows, cols = (len(a.values) for a in axes)
    written = []
    plt = _pyplot()
    for k, name in enumerate(names):
        grid = np.array([_sweep_metric(r, name, lpac_policy)[0] for r in sweep.reports])
        grid = grid.reshape(rows, cols)
        label = _sweep_metric(sweep.reports[0], name, lpac_policy)[2]
        path = out_dir / SWEEP_HEATMAP.format(k)
        with plt.rc_context(_PAPER_RC):
            fig, ax = plt.subplots(figsize=(1.2 * cols + 2.4, 1.0 * rows + 1.6))
            try:
                image = ax.imshow(grid, cmap="viridis", origin="lower", aspect="auto")
                lo, hi = float(grid.min()), float(grid.max())
                for (i, j), value in np.ndenumerate(grid):
                    bright = hi > lo and (value - lo) / (hi - lo) > 0.6  # viridis' yellow end
                    ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=8,
                            color="black" if bright else "white")  # fmt: skip
                ax.set_xticks(range(cols), _axis_ticks(axes[1]))
                ax.set_yticks(range(rows), _axis_ticks(axes[0]))
                ax.set_xlabel(axes[1].label)
                ax.set_ylabel(axes[0].label)
                ax.grid(False)
                ax.set_title(f"{styles[name].label}: {label}", fontsize=9)
                fig.colorbar(image, ax=ax)
                fig.tight_layout()
                with atomic_file(path) as f:
                    fig.savefig(f, format="png")
            finally:
                plt.close(fig)
        written.append(path)
    return written
