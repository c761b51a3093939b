"""Static figures of run, evaluation and training outputs (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    """PNG written to a temporary name and renamed, so a figure is never half written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    fig.tight_layout()
    fig.savefig(tmp, format="png")
    _pyplot().close(fig)
    tmp.replace(path)


def _axes(xlabel: str, ylabel: str, title: str = "") -> tuple[Any, Any]:
    fig, ax = _pyplot().subplots(figsize=(6.4, 4.0), dpi=120)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _step_label(dt_s: float | None) -> str:
    return "control step" + (f" (dt = {dt_s:g} s)" if dt_s else "")


def plot_curves(
    curves: Mapping[str, np.ndarray],
    path: Path,
    ylabel: str = "normalized coverage cost",
    dt_s: float | None = None,
    title: str = "",
    std: Mapping[str, np.ndarray] | None = None,
) -> None:
    """One line per controller over control steps, with a +-1 std band where ``std`` has one."""
    fig, ax = _axes(_step_label(dt_s), ylabel, title)
    for name, curve in curves.items():
        x = np.arange(len(curve))
        (line,) = ax.plot(x, curve, label=name, linewidth=1.6)
        if std is not None and name in std:
            s = np.asarray(std[name])
            ax.fill_between(x, curve - s, curve + s, color=line.get_color(), alpha=0.2)
    ax.legend()
    _save(fig, path)


def plot_losses(history: Sequence[Mapping[str, float]], path: Path) -> None:
    """Training and validation loss per epoch (log scale)."""
    fig, ax = _axes("epoch", "MSE (normalised actions)", "training")
    epochs = [h["epoch"] for h in history]
    ax.plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    ax.plot(epochs, [h["val_loss"] for h in history], "s-", label="validation")
    if history and min(min(h["train_loss"], h["val_loss"]) for h in history) > 0:
        ax.set_yscale("log")
    ax.legend()
    _save(fig, path)
