"""Figures of a model (matplotlib, Agg). The Fig. 5 field view itself lives in
``cpgjax.basin.plots``; this module lays out whole figures and saves them atomically."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from cpgjax import basin, files  # noqa: E402
from cpgjax import cycle as cyc  # noqa: E402
from cpgjax.basin import plots as basin_plots  # noqa: E402
from cpgjax.simulate import simulate  # noqa: E402


def savefig(fig, path: str, dpi: int = 110) -> None:
    """Save atomically (:mod:`cpgjax.files`) in the format the name's ending says; always close the figure."""
    fmt = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    try:
        with files.atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)


def plot_projections(axes, model, tracks: np.ndarray | None = None):
    """N-D models: desired and learned cycles (and tracks) in joint-pair projections."""

    demo = cyc.sample(model.cycle, 512)
    ref = basin.reference_cycle(model)
    pairs = [(i, i + 1) for i in range(model.dim - 1)][: len(axes)]
    for ax, (i, j) in zip(axes, pairs):
        ax.plot(np.r_[demo[:, i], demo[:1, i]], np.r_[demo[:, j], demo[:1, j]], color="tab:blue", lw=2, label="desired cycle")
        ax.plot(np.r_[ref[:, i], ref[:1, i]], np.r_[ref[:, j], ref[:1, j]], color="tab:orange", lw=1.2, label="learned cycle")
        if tracks is not None:
            for tr in tracks:
                ax.plot(tr[:, i], tr[:, j], color="tab:red", lw=0.8, alpha=0.7)
            ax.plot(tracks[:, 0, i], tracks[:, 0, j], "o", color="tab:red", ms=3, label="tracks")
        ax.set_xlabel(f"q{i + 1}")
        ax.set_ylabel(f"q{j + 1}")
        ax.legend(fontsize="small")


def save_model_figure(model, path: str) -> None:
    """2-D: the Fig. 5 view. N-D: projections with tracks from around the tube."""

    if model.dim == 2:
        fig, ax = plt.subplots(figsize=(6.5, 6))
        basin_plots.plot_field(ax, model, tracks=12)
        ax.set_title("CPG field, desired/learned cycle, margins, tracks")
    else:
        k = min(model.dim - 1, 3)
        fig, axes = plt.subplots(1, k, figsize=(5 * k, 4.8), squeeze=False)
        starts = basin.tube_starts(model, 8, jax.random.PRNGKey(0), radius=2.0)
        tr = simulate(model, starts, 2 * model.period, model.period / 200)
        plot_projections(axes[0], model, tr)
    fig.tight_layout()
    savefig(fig, path)
