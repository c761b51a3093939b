"""Static figures of run outputs (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def plot_curves(
    curves: Mapping[str, np.ndarray],
    path: Path,
    ylabel: str = "normalized coverage cost",
    dt_s: float | None = None,
    title: str = "",
) -> None:
    """One line per controller over control steps; written atomically to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for name, curve in curves.items():
        ax.plot(np.arange(len(curve)), curve, label=name, linewidth=1.6)
    ax.set_xlabel("control step" + (f" (dt = {dt_s:g} s)" if dt_s else ""))
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    tmp.replace(path)
