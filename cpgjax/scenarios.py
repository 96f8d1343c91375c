"""Experiments as library calls: a config in, outputs in a folder, a summary out.

``fig5``: the seed's Fig. 5 — free-shape cycles in a 2-D joint space embedded
on Hopf and Van der Pol bases, drawn with the vector field, margins and tracks
started inside and outside the band, plus the limit-cycle report of each.
"""
from __future__ import annotations

import json
import os
import time
from typing import NamedTuple

from cpgjax import files, fit, plots, report, shapes
from cpgjax import model as model_io
from cpgjax.basin import plots as basin_plots
from cpgjax.plots import plt


class Fig5Config(NamedTuple):
    shapes: tuple = ("bean", "heart")  # closed paths from cpgjax.shapes
    bases: tuple = ("hopf", "vanderpol")  # base oscillators
    loops: float = 5.0  # loops in each synthetic demo
    noise: float = 0.01  # sensor noise, fraction of the path's size
    rate: float = 100.0  # Hz
    period: float = 2.0  # s
    width: int = 64  # map width
    steps: int = 3000  # training steps
    grid: int = 48  # basin grid per side in the report
    seed: int = 0


def fig5_config(**overrides) -> Fig5Config:
    return Fig5Config()._replace(**overrides)


def fig5(cfg: Fig5Config, out_dir: str) -> dict:
    """Fit every (shape, base) pair, write fig5.png, fig5.json and the models; return the summary."""
    os.makedirs(out_dir, exist_ok=True)
    pairs = [(s, b) for s in cfg.shapes for b in cfg.bases]
    fig, axes = plt.subplots(len(cfg.shapes), len(cfg.bases), figsize=(5.2 * len(cfg.bases), 5 * len(cfg.shapes)), squeeze=False)
    rows = []
    for k, (shape, base) in enumerate(pairs):
        t0 = time.perf_counter()
        demo = shapes.make_demo(shape, loops=cfg.loops, noise=cfg.noise, rate=cfg.rate, period=cfg.period, seed=cfg.seed + k)
        res = fit.fit(demo, cfg.rate, config=fit.default_config(base=base, width=cfg.width, steps=cfg.steps), seed=cfg.seed)
        t_fit = time.perf_counter() - t0
        m = res.model
        model_io.save(os.path.join(out_dir, f"{shape}_{base}.npz"), m)
        rep = report.check(m, grid=cfg.grid)
        ax = axes[cfg.shapes.index(shape), cfg.bases.index(base)]
        # Tracks from inside and outside the band: the tube at twice its width, both sides.
        basin_plots.plot_field(ax, m, tracks=10)
        ax.set_title(f"{shape} on a {base} base: nRMSE {rep['orbital_nrmse']:.2%}, "
                     f"recovery {rep['recovery']['median']:.2f} T", fontsize="medium")
        rows.append({"shape": shape, "base": base, "fit_seconds": t_fit, **{k2: rep[k2] for k2 in
                     ("orbital_nrmse", "hausdorff", "period", "demo_period", "period_error", "contraction_rate")},
                     "basin": rep["basin"], "recovery": rep["recovery"]})
    fig.suptitle("cpgjax: free-shape limit cycles embedded in a CPG (seed Fig. 5)")
    fig.tight_layout()
    png = os.path.join(out_dir, "fig5.png")
    plots.savefig(fig, png)
    summary = {"figure": png, "results": rows}
    files.write_text(os.path.join(out_dir, "fig5.json"), json.dumps(summary, indent=2))
    return summary


def format_fig5(summary: dict) -> str:
    lines = [f"figure: {summary['figure']}"]
    for r in summary["results"]:
        lines.append(f"  {r['shape']:>6} / {r['base']:<9} fit {r['fit_seconds']:5.1f} s  nRMSE {r['orbital_nrmse']:.3%}  "
                     f"Hausdorff {r['hausdorff']:.3%}  period error {r['period_error']:.2%}  "
                     f"basin {r['basin']['converged_fraction']:.0%}  recovery median {r['recovery']['median']:.3f} T")
    return "\n".join(lines)
