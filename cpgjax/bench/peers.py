"""cpgjax against its peers on the same recordings, by the same measures: ``cpgjax bench peers``.

Methods (``bench.reproduce``; each is handed the same recording and cpgjax's own period estimate):

- **cpgjax** with the Hopf base (every demo) and the Van der Pol base (``VDP_DEMOS``, to keep the
  default suite within 20 minutes on 2 CPU cores): ``fit.fit`` with the default config;
- **rhythmic DMPs** (``pydmps.DMPs_rhythmic``, 50 / 100 / 200 basis functions per joint) on one period of
  the recording, cut after the start-up transient by cpgjax's extractor (``bench.dmp``);
- **an AFO pool** (10 or 20 oscillators per joint): adaptive-frequency Hopf oscillators, our reference
  implementation of Righetti & Ijspeert 2006 (``bench.afo``).

Demos (``bench.demos``): the shapes (the smooth ellipse, bean and heart, and ``shapes.CORNER_SHAPES``) as noisy
5-loop recordings with a start-up transient; the iflow loops (demo 0 of each file, as recorded); the mocap walking
loops (one gait cycle tiled 5 times, 0.5 % noise, a settling start-up transient); any ``.npy`` / ``.csv`` the
user passes. Every method is judged against the same reference, the demo's loop as cpgjax's extractor gives
it, by ``bench.metrics``; a method that refuses a demo or fails on it is recorded as such, not dropped.

Outputs in the folder: ``report.md`` (one table per measure, the best of each row in bold, ``bench.report``),
``results.json`` (every number), ``figures/<demo>.png`` (``bench.plots``).
"""
from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from importlib import metadata

import jax
import numpy as np
from tqdm import tqdm

from cpgjax import cycle as cyc
from cpgjax import demonstration, files, fit
from cpgjax.bench import afo, metrics
from cpgjax.bench import plots as bench_plots
from cpgjax.bench import report as bench_report
from cpgjax.bench.demos import QUICK_VDP, Demo, data_dir, suite, user_demo  # noqa: F401  (the last four: re-exported)
from cpgjax.bench.reproduce import (AFO_LABEL, AFO_SIZES, BASIN_GRID, BASIN_METHOD, DMP_BFS, Method, Reproduction,
                                    basin_starts, methods, reproduce)
from cpgjax.cli_args import dump_json
from cpgjax.errors import InputError

VDP_DEMOS = ("heart", "star", "gait", "IShape0", "walk2d")  # the Van der Pol base runs on these only (time)
MAGNITUDES = (0.02, 0.05, 0.10)
HORIZON = 5.0  # periods a perturbed track runs
TOL = 0.01  # "on the cycle": within 1 % of the size
HOLD = 0.5  # ... for at least the last half period of the horizon


# ---------------------------------------------------------------- one demo

def _one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return msg if isinstance(e, InputError) else f"{type(e).__name__}: {msg}"


def evaluate(rep: Reproduction, cf, norm: metrics.Normaliser, pert: metrics.Perturbations) -> tuple[dict, dict]:
    """All measures of one method on one demo: (JSON-able numbers, plot data)."""
    T = cf.cycle.period
    out = {}
    out.update(metrics.orbital(rep.cycle, cf.cycle))
    out.update(metrics.frechet_dtw(rep.cycle, cf.cycle))
    out["period"] = rep.period
    out["period_error"] = abs(rep.period - T) / T
    out["fit_seconds"] = rep.fit_seconds
    out["steps_per_second"] = rep.steps_per_second
    out["integrator"] = rep.integrator
    # Perturbed tracks: from the point of the method's own cycle nearest each reference point; row 0 of the
    # batch is an unperturbed control (the cycle's continuation).
    idx = metrics.nearest_index(rep.cycle, pert.point)
    steps = int(round(HORIZON * rep.period / rep.dt))
    idx_all = np.concatenate([[0], idx])
    delta_all = np.concatenate([np.zeros((1, rep.cycle.shape[1])), pert.delta])
    tracks = rep.push(idx_all, delta_all, steps)
    if not np.all(np.isfinite(tracks)):
        tracks = np.where(np.isfinite(tracks), tracks, 1e9)
    cyc_n = norm.to(rep.cycle)
    size_n = cyc.size(norm.to(cyc.sample(cf.cycle, 512)))
    dist = metrics.distance_to_cycle(norm.to(tracks), cyc_n) / size_n
    returned, t = metrics.recovery(dist[1:], rep.dt, rep.period, TOL, HOLD)
    out["recovery"] = metrics.summarise_recovery(returned, t, pert.magnitude)
    out["drift"] = float(dist[0].max())  # the unperturbed continuation's largest distance from the cycle
    out["extra"] = rep.extra
    big = pert.magnitude == max(MAGNITUDES)
    plot = {"cycle": rep.cycle, "tracks": tracks[1:][big][:, :: max(1, steps // 400)]}
    return out, plot


def _reference(demo: Demo, cf) -> dict:
    """The demo's reference loop in results.json, with a warning where its period is not the clip's."""
    ref = {"period": cf.cycle.period, "size": cyc.size(cf.cycle), "loops": cf.loops,
           "transient_s": cf.transient_s, "noise": cf.noise, "harmonics": cf.harmonics}
    if demo.period and abs(cf.cycle.period / demo.period - 1) > 0.05:
        ref["warning"] = (f"the extractor's period is {cf.cycle.period:.3f} s but the clip's is {demo.period:.3f} s "
                          f"(ratio {cf.cycle.period / demo.period:.2f}): every method is judged against that loop")
    return ref


def run_demo(demo: Demo, todo: list[Method], seed: int, bar=None, grid: int = BASIN_GRID) -> tuple[dict, dict]:
    """Every method on one demo: (the demo's JSON record, plot data per method)."""
    rec = {"name": demo.name, "source": demo.source, "note": demo.note, "rate": demo.rate,
           "samples": int(len(demo.x)), "dim": int(demo.x.shape[1]) if demo.x.ndim == 2 else None, "methods": {}}
    plots: dict = {}
    try:
        x = demonstration.validate(np.asarray(demo.x), demo.name)
        cf = demonstration.extract_cycle(x, demo.rate, demo.name)
    except (InputError, ValueError) as e:
        reason = f"no reference cycle: {_one_line(e)}"
        rec["reference"] = {"refused": reason}
        for m in todo:
            rec["methods"][m.key] = {"refused": reason}
            if bar is not None:
                bar.update(1)
        return rec, plots
    rec["reference"] = _reference(demo, cf)
    norm = metrics.Normaliser(*fit.normalisation(cf.cycle.coef))
    pert = metrics.perturbations(cf.cycle, norm, MAGNITUDES, seed=seed)
    plots["_demo"] = {"x": x, "reference": cyc.sample(cf.cycle, 512), "pert": pert}
    for m in todo:
        if bar is not None:
            bar.set_postfix_str(f"{demo.name}: {m.label}")
        t = time.perf_counter()
        try:
            out, plot = evaluate(reproduce(demo, cf, m, seed, grid), cf, norm, pert)
            plots[m.key] = plot
        except KeyboardInterrupt:
            raise
        except Exception as e:  # a refusal or failure is a result, not the end of the suite
            out = {"refused": _one_line(e)}
        out["wall_seconds"] = time.perf_counter() - t
        rec["methods"][m.key] = out
        if bar is not None:
            bar.update(1)
    return rec, plots


# ---------------------------------------------------------------- the suite

def check_out(out: str, inputs=()) -> None:
    """Refuse, in one line, an output folder that is a file or one of the inputs."""
    if not str(out).strip():
        raise InputError("the --out folder is empty; give a folder name")
    for src in inputs:
        if src and files.resolve(src) == files.resolve(out):
            raise InputError(f"--out {out!r} is the input {src!r}; give another folder")
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out!r} exists and is not a folder; give a folder for the report")


def output_paths(out: str, demos: list[Demo], figures: bool) -> dict:
    """Check the output folder and every file before any work; make the folders. Refuses an input as output."""
    inputs = [d.path for d in demos if d.path]
    check_out(out, inputs)
    os.makedirs(out, exist_ok=True)
    paths = {"report": os.path.join(out, "report.md"), "results": os.path.join(out, "results.json"), "figures": {}}
    files.check_output(paths["report"], "report", inputs=inputs, suffixes=(".md",))
    files.check_output(paths["results"], "results", inputs=inputs, suffixes=(".json",))
    if figures:
        fig_dir = os.path.join(out, "figures")
        if os.path.exists(fig_dir) and not os.path.isdir(fig_dir):
            raise InputError(f"{fig_dir!r} exists and is not a folder; remove it or give another --out")
        os.makedirs(fig_dir, exist_ok=True)
        for d in demos:
            p = os.path.join(fig_dir, f"{d.name}.png")
            files.check_output(p, "figure", inputs=inputs, suffixes=(".png",))
            paths["figures"][d.name] = p
    return paths


def unique_names(demos: list[Demo]) -> list[Demo]:
    seen: dict = {}
    out = []
    for d in demos:
        n = seen.get(d.name, 0)
        seen[d.name] = n + 1
        out.append(d if n == 0 else d._replace(name=f"{d.name}-{n + 1}"))
    return out


def plan(demos: list[Demo], vdp: tuple = VDP_DEMOS) -> list[tuple[Demo, list[Method]]]:
    ms = methods()
    out = []
    for d in demos:
        use = [m for m in ms if m.key != "cpgjax_vdp" or d.name in vdp or d.source == "user"]
        out.append((d, use))
    return out


def machine() -> dict:
    vers = {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__}
    for mod in ("pydmps", "similaritymeasures", "cpgjax"):
        try:
            vers[mod] = metadata.version(mod)
        except Exception:
            vers[mod] = "not installed"
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cores = os.cpu_count()
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(), "cores": cores,
            "versions": vers}


def _figure(path: str, out: str, demo: Demo, plots: dict, ms: list[Method], rec: dict) -> None:
    """The demo's figure, its path recorded in ``rec``; a figure that fails is recorded, the numbers kept."""
    try:
        bench_plots.demo_figure(path, demo, plots, {m.key: m.label for m in ms})
        rec["figure"] = os.path.relpath(path, out)
    except Exception as e:  # a figure must not cost the numbers
        rec["figure_error"] = _one_line(e)


def run(demos: list[Demo], out: str, *, seed: int = 0, figures: bool = True, progress: bool = True,
        notes: list[str] | None = None, command: str = "cpgjax bench peers", vdp: tuple = VDP_DEMOS,
        grid: int = BASIN_GRID) -> dict:
    """Run every method on every demo; write report.md, results.json and the figures into ``out``. ``grid``: the
    cpgjax basin sweeps' 2-D grid side (N-D: ``basin_starts(grid)`` starts)."""
    if not demos:
        raise InputError("no demos to run: give DEMO files, or drop --no-suite")
    demos = unique_names(demos)
    paths = output_paths(out, demos, figures)
    work = plan(demos, vdp)
    t_start = time.perf_counter()
    results = {"command": command, "created": datetime.datetime.now().isoformat(timespec="seconds"),
               "machine": machine(), "settings": settings(grid, vdp), "notes": list(notes or []), "demos": []}
    total = sum(len(ms) for _, ms in work)
    with tqdm(total=total, desc="bench peers", unit="run", file=sys.stderr, disable=not progress, dynamic_ncols=True) as bar:
        for demo, ms in work:
            rec, plots = run_demo(demo, ms, seed, bar, grid)
            results["demos"].append(rec)
            if figures and plots:
                _figure(paths["figures"][demo.name], out, demo, plots, ms, rec)
            results["wall_seconds"] = time.perf_counter() - t_start
            # Written after every demo: an interrupted run leaves the demos it finished.
            write(paths, results)
    results["wall_seconds"] = time.perf_counter() - t_start
    write(paths, results)
    return results


def write(paths: dict, results: dict) -> None:
    files.write_text(paths["results"], dump_json(results) + "\n")
    files.write_text(paths["report"], bench_report.render(results))


def settings(grid: int = BASIN_GRID, vdp: tuple = VDP_DEMOS) -> dict:
    return {"methods": {m.key: m.label for m in methods()}, "afo_label": AFO_LABEL, "afo_config": afo.AFOConfig()._asdict(),
            "dmp_bfs": list(DMP_BFS), "afo_sizes": list(AFO_SIZES), "vdp_demos": list(vdp), "magnitudes": list(MAGNITUDES), "horizon_periods": HORIZON,
            "tol": TOL, "hold_periods": HOLD, "basin_grid": grid, "basin_starts": basin_starts(grid),
            "basin_method": BASIN_METHOD}
