"""cpgjax against its peers on the same recordings, by the same measures: ``cpgjax bench peers``.

Methods (each is handed the same recording and cpgjax's own period estimate):

- **cpgjax** with the Hopf base (every demo) and the Van der Pol base (``VDP_DEMOS``, to keep the
  default suite within 20 minutes on 2 CPU cores): ``fit.fit`` with the default config;
- **rhythmic DMPs** (``pydmps.DMPs_rhythmic``, 50 / 100 / 200 basis functions per joint) on one period of
  the recording, cut after the start-up transient by cpgjax's extractor (``bench.dmp``);
- **an AFO pool** (10 or 20 oscillators per joint): adaptive-frequency Hopf oscillators, our reference
  implementation of Righetti & Ijspeert 2006 (``bench.afo``).

Demos: the shapes (the smooth ellipse, bean and heart, and ``shapes.CORNER_SHAPES``) as noisy 5-loop
recordings with a start-up transient; the iflow loops (demo 0 of each file, as recorded); the mocap walking
loops (one gait cycle tiled 5 times, 0.5 % noise, a settling start-up transient); any ``.npy`` / ``.csv`` the
user passes. Every method is judged against the same reference, the demo's loop as cpgjax's extractor gives
it, by ``bench.metrics``; a method that refuses a demo or fails on it is recorded as such, not dropped.

Outputs in the folder: ``report.md`` (one table per measure, the best of each row in bold),
``results.json`` (every number), ``figures/<demo>.png``.
"""
from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import re
import sys
import time
from typing import Callable, NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import demonstration, files, shapes
from cpgjax.bench import metrics
from cpgjax.errors import InputError

SMOOTH_SHAPES = ("ellipse", "bean", "heart")
SHAPE_NOISE = 0.01  # smooth shapes: sensor noise, fraction of the size
CORNER_NOISE = 0.005  # corner shapes: half that, so the corners are not lost in the noise
IFLOW = ("IShape", "OShape", "RShape", "SShape", "Drums")
MOCAP = (("walk2d", "humanoid3d_walk", (0, 1)), ("walk3d", "humanoid3d_walk", (0, 1, 2)),
         ("walk6d", "humanoid3d_walk", (0, 1, 2, 3, 4, 5)),
         ("laikago8d", "laikago_walk", (1, 2, 4, 5, 7, 8, 10, 11)), ("laikago12d", "laikago_walk", tuple(range(12))))
MOCAP_LOOPS = 5
MOCAP_NOISE = 0.005
VDP_DEMOS = ("heart", "star", "gait", "IShape0", "walk2d")  # the Van der Pol base runs on these only (time)
QUICK = ("heart", "IShape0", "walk2d")
QUICK_FALLBACK = ("heart", "star", "gait")
DMP_BFS = (50, 100, 200)
AFO_SIZES = (10, 20)  # oscillators per joint (at most what the recording resolves)
MAGNITUDES = (0.02, 0.05, 0.10)
HORIZON = 5.0  # periods a perturbed track runs
TOL = 0.01  # "on the cycle": within 1 % of the size
HOLD = 0.5  # ... for at least the last half period of the horizon
BASIN_GRID = 96  # 2-D basin grid (`cpgjax basin` defaults to 256)
BASIN_STARTS = 4096  # N-D basin starts (`cpgjax basin` defaults to 65536)
AFO_LABEL = "AFO pool (our reference implementation of Righetti & Ijspeert 2006)"


class Demo(NamedTuple):
    name: str
    x: np.ndarray  # [T, D]
    rate: float
    source: str  # shape | iflow | mocap | user
    note: str = ""
    path: str | None = None  # the user's file
    period: float | None = None  # the known period (s), where the source states one (mocap clips)


class Method(NamedTuple):
    key: str  # column id in results.json
    label: str  # column header
    kind: str  # cpgjax | dmp | afo
    arg: object  # base name | n_bfs | AFOConfig


def methods() -> list[Method]:
    from cpgjax.bench import afo

    out = [Method("cpgjax_hopf", "cpgjax Hopf", "cpgjax", "hopf"), Method("cpgjax_vdp", "cpgjax VdP", "cpgjax", "vanderpol")]
    out += [Method(f"dmp_{n}", f"DMP {n}", "dmp", n) for n in DMP_BFS]
    out += [Method(f"afo_{n}", f"AFO {n}", "afo", afo.AFOConfig(oscillators=n)) for n in AFO_SIZES]
    return out


# ---------------------------------------------------------------- demos

def data_dir() -> str:
    """$CPGJAX_DATA, else the shared data folder beside the repository (``../shared/data``)."""
    env = os.environ.get("CPGJAX_DATA")
    if env:
        return env
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # cpgjax/
    return os.path.normpath(os.path.join(root, "..", "..", "shared", "data"))


def shape_demo(name: str, seed: int) -> Demo:
    noise = SHAPE_NOISE if name in SMOOTH_SHAPES else CORNER_NOISE
    x = shapes.make_demo(name, loops=5, noise=noise, seed=seed)
    return Demo(name, x, 100.0, "shape", f"5 loops of {name}, {noise:.1%} noise, start-up transient, 2 % loop-to-loop period jitter")


def mocap_demo(name: str, path: str, cols, seed: int) -> Demo:
    loop = np.load(path)[:, list(cols)].astype(float)
    with open(os.path.splitext(path)[0] + ".json") as f:
        meta = json.load(f)
    rate = float(meta["rate_hz"])
    rng = np.random.default_rng(seed)
    x = np.tile(loop, (MOCAP_LOOPS, 1))
    size = float(np.linalg.norm(loop.max(0) - loop.min(0)))
    t = np.arange(len(x), dtype=float)
    off = rng.standard_normal(loop.shape[1])
    off = 0.3 * size * off / np.linalg.norm(off)
    x = x + off * np.exp(-t / (0.5 * len(loop) / 3.0))[:, None]  # starts 30 % of the size off, settles in ~half a loop
    x = x + MOCAP_NOISE * size * rng.standard_normal(x.shape)
    return Demo(name, x, rate, "mocap", f"{os.path.basename(path)} columns {list(cols)}: one gait cycle tiled {MOCAP_LOOPS}x, "
                                        f"{MOCAP_NOISE:.1%} noise, start-up transient", None,
                float(meta.get("period_s", len(loop) / rate)))


def suite(quick: bool = False, data: str | None = None, seed: int = 0) -> tuple[list[Demo], list[str]]:
    """The default demos (``quick``: 3 of them) and notes on what was skipped."""
    data = data or data_dir()
    notes: list[str] = []
    demos: list[Demo] = []
    for k, s in enumerate(SMOOTH_SHAPES + tuple(shapes.CORNER_SHAPES)):
        demos.append(shape_demo(s, seed=100 + seed + k))
    iflow = os.path.join(data, "iflow")
    if os.path.isdir(iflow):
        for name in IFLOW:
            p = os.path.join(iflow, f"{name}.npy")
            if os.path.exists(p):
                demos.append(Demo(f"{name}0", np.load(p)[0].astype(float), 100.0, "iflow", f"iflow {name}.npy demo 0, as recorded", p))
            else:
                notes.append(f"iflow {name}.npy not found in {iflow}: skipped")
    else:
        notes.append(f"iflow data not found at {iflow}: the iflow demos are skipped")
    mocap = os.path.join(data, "mocap")
    if os.path.isdir(mocap):
        for k, (name, stem, cols) in enumerate(MOCAP):
            p = os.path.join(mocap, f"{stem}.npy")
            if os.path.exists(p) and os.path.exists(os.path.join(mocap, f"{stem}.json")):
                demos.append(mocap_demo(name, p, cols, seed=200 + seed + k))
            else:
                notes.append(f"mocap {stem}.npy/.json not found in {mocap}: {name} skipped")
    else:
        notes.append(f"mocap data not found at {mocap}: the mocap demos are skipped")
    if quick:
        have = {d.name: d for d in demos}
        pick = [have[n] for n in QUICK if n in have]
        for n in QUICK_FALLBACK:
            if len(pick) >= 3:
                break
            if n in have and have[n] not in pick:
                pick.append(have[n])
        if len(pick) < len(QUICK):
            notes.append(f"--quick: {', '.join(n for n in QUICK if n not in have)} not available; shapes stand in")
        demos = pick
    return demos, notes


def user_demo(path: str, rate: float) -> Demo:
    rec = demonstration.read(path)
    r = rec.rate or rate
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", os.path.splitext(os.path.basename(path))[0]) or "demo"
    note = f"{path}, {r:g} Hz" + (f" ({rec.source})" if rec.source else ("" if rec.rate else " (--rate)"))
    return Demo(name, rec.data, float(r), "user", note, path)


# ---------------------------------------------------------------- methods

class Reproduction(NamedTuple):
    cycle: np.ndarray  # [n, D] one period, time-uniform, demo units
    period: float  # s
    dt: float  # the method's integration step (s)
    fit_seconds: float
    steps_per_second: float
    integrator: str
    push: Callable  # (index [B] on the cycle, delta [B, D] demo units, steps) -> tracks [B, steps + 1, D]
    extra: dict


@contextlib.contextmanager
def one_core():
    """Pin every thread of this process to one CPU (the first it may use) for the block."""
    if not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    cpu = {min(before)}
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    saved = {}
    for t in tids:
        with contextlib.suppress(OSError):
            saved[t] = os.sched_getaffinity(t)
            os.sched_setaffinity(t, cpu)
    try:
        yield
    finally:
        for t, a in saved.items():
            with contextlib.suppress(OSError):
                os.sched_setaffinity(t, a)


RATE_STEPS = 4000  # steps of the timed rollouts


def _timed_rate(run, steps: int, repeats: int = 5) -> float:
    run()  # compile / warm
    best = np.inf
    with one_core():
        for _ in range(repeats):
            t = time.perf_counter()
            run()
            best = min(best, time.perf_counter() - t)
    return steps / best


def run_cpgjax(demo: Demo, cf, base: str, seed: int) -> Reproduction:
    import jax
    import jax.numpy as jnp

    from cpgjax import basin, fit
    from cpgjax.basin.reference import as_f32

    res = fit.fit(demo.x, demo.rate, config=fit.default_config(base=base), seed=seed, name=demo.name)
    model = res.model
    cycle = basin.reference_cycle(model)
    period = float(basin.learned_period(model))
    dt = period / 200.0
    params = as_f32(model.params)

    def push(idx, delta, steps):
        q0 = jnp.asarray(cycle[idx] + delta, jnp.float32)
        return np.asarray(_cpg_batch(steps)(params, q0, jnp.float32(dt)), float)

    q0 = jnp.asarray(cycle[0], jnp.float32)
    rate = _timed_rate(lambda: jax.block_until_ready(_cpg_one(params, q0, jnp.float32(dt))), RATE_STEPS)
    info = model.meta.get("info", {})
    same = bool(np.allclose(np.asarray(res.cycle_fit.cycle.coef), np.asarray(cf.cycle.coef), atol=1e-12)
                if np.shape(res.cycle_fit.cycle.coef) == np.shape(cf.cycle.coef) else False)
    extra = {"same_reference": same, "fit_check": info.get("check"), "refined": bool(info.get("refine") and info["refine"].get("kept")),
             "retrained": info.get("retries") is not None, "basin": _basin(model, seed)}
    return Reproduction(cycle, period, dt, float(res.seconds), rate, "RK4, dt = T/200", push, extra)


_CPG_BATCH: dict = {}


def _cpg_one_impl(p, q, dt):
    from cpgjax import cpg

    return cpg.rollout(p, q, RATE_STEPS, dt, "rk4")


def _cpg_one(p, q, dt):
    import jax

    if "one" not in _CPG_BATCH:
        _CPG_BATCH["one"] = jax.jit(_cpg_one_impl)
    return _CPG_BATCH["one"](p, q, dt)


def _cpg_batch(steps: int):
    import jax

    from cpgjax import cpg

    if steps not in _CPG_BATCH:
        _CPG_BATCH[steps] = jax.jit(jax.vmap(lambda p, q, dt: cpg.rollout(p, q, steps, dt, "rk4"), in_axes=(None, 0, None)))
    return _CPG_BATCH[steps]


BASIN_METHOD = "rk4"  # `cpgjax basin --method rk4`: its default Euler step (T/200) settles off the RK4 cycle on sharp shapes


def _basin(model, seed: int) -> dict:
    """``cpgjax basin --method rk4``'s sweep (5 periods, within 1 % of the size for the last half period), on
    fewer starts. RK4 as the recovery measure and ``cpgjax check`` integrate: with the command's default Euler
    step (period / 200) the star and the superellipse settle on Euler's own discrete cycle, more than 1 % off
    the RK4 reference, and would read 5 % and 67 % converged instead of 95 % and 100 %."""
    from cpgjax import basin

    if model.dim == 2:
        starts = basin.grid_starts(model, BASIN_GRID)
        kind = f"{BASIN_GRID}x{BASIN_GRID} grid over the box grown 50 %"
    else:
        starts = basin.box_starts(model, BASIN_STARTS, key=seed)
        kind = f"{BASIN_STARTS} quasi-random starts in the box grown 50 %"
    res = basin.sweep(model, starts, method=BASIN_METHOD, progress=False)
    s = basin.summary(res, model, basin.in_band(model, starts))
    return {"starts": s["starts"], "kind": kind, "method": BASIN_METHOD, "converged_fraction": s["converged_fraction"],
            "converged_fraction_band": s["converged_fraction_band"], "band_starts": s["band_starts"],
            "seconds": s["seconds"], "backend": s["backend"]}


def run_dmp(demo: Demo, cf, n_bfs: int) -> Reproduction:
    from cpgjax.bench import dmp

    period = cf.cycle.period
    t0 = int(round(cf.transient_s * demo.rate))
    f = dmp.fit(demo.x, demo.rate, period, t0, n_bfs)
    n = f.steps
    tr = dmp.rollout(f, 3 * n)
    if not np.all(np.isfinite(tr.y)):
        raise FloatingPointError("the DMP rollout diverged (non-finite states)")
    sl = slice(2 * n, 3 * n)  # the third period: the spring's start-up (y0, dy = 0) long settled
    cycle, dys, xs = tr.y[sl], tr.dy[sl], tr.x[sl]

    def push(idx, delta, steps):
        return dmp.run_batch(f, cycle[idx] + delta, dys[idx].copy(), xs[idx].copy(), steps)

    with one_core():
        rate = max(dmp.steps_per_second(f, RATE_STEPS // 2) for _ in range(3))
    extra = {"cut_samples": list(f.cut), "n_bfs": int(n_bfs), "first_period_gap": float(
        np.max(np.linalg.norm(tr.y[:n] - cycle, axis=1)) / cyc.size(cf.cycle))}
    return Reproduction(cycle, period, f.dt, f.seconds, rate, "pydmps step (Euler), dt = T/200", push, extra)


def run_afo(demo: Demo, cf, config, seed: int) -> Reproduction:
    import jax
    import jax.numpy as jnp

    from cpgjax.bench import afo

    t0 = int(round(cf.transient_s * demo.rate))
    m = afo.learn(demo.x, demo.rate, cf.cycle.period, t0, config=config, seed=seed)
    k = int(round(m.period / m.dt))
    xs, ys, q = afo.rollout(m, 2 * k)
    if not np.all(np.isfinite(q)):
        raise FloatingPointError("the pool's free run diverged (non-finite output)")
    # The second free period: the first still holds the pool's relaxation from its driven state.
    xs, ys, cycle = xs[k : 2 * k], ys[k : 2 * k], q[k : 2 * k]

    def push(idx, delta, steps):
        return afo.outputs(m, afo.push(m, xs[idx], delta), ys[idx], steps)

    rate = _timed_rate(lambda: jax.block_until_ready(afo.free_run(m.state, jnp.float32(m.dt), m.config, RATE_STEPS)),
                       RATE_STEPS)
    om = np.asarray(m.state.omega, float)
    ref = int(m.state.ref)
    extra = {"oscillators": int(m.config.oscillators), "reference_joint": ref, "label": AFO_LABEL,
             "frequency_ratios": np.round(om[ref] / om[ref, 0], 4).tolist(),
             "learn_periods": float(m.config.learn_periods)}
    return Reproduction(cycle, float(m.period), float(m.dt), m.seconds, rate,
                        f"RK4, dt = T/{m.config.steps_per_period}", push, extra)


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


def run_demo(demo: Demo, todo: list[Method], seed: int, bar=None) -> tuple[dict, dict]:
    """Every method on one demo: (the demo's JSON record, plot data per method)."""
    from cpgjax import fit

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
    rec["reference"] = {"period": cf.cycle.period, "size": cyc.size(cf.cycle), "loops": cf.loops,
                        "transient_s": cf.transient_s, "noise": cf.noise, "harmonics": cf.harmonics}
    if demo.period and abs(cf.cycle.period / demo.period - 1) > 0.05:
        rec["reference"]["warning"] = (f"the extractor's period is {cf.cycle.period:.3f} s but the clip's is {demo.period:.3f} s "
                                       f"(ratio {cf.cycle.period / demo.period:.2f}): every method is judged against that loop")
    norm = metrics.Normaliser(*fit.normalisation(cf.cycle.coef))
    pert = metrics.perturbations(cf.cycle, norm, MAGNITUDES, seed=seed)
    plots["_demo"] = {"x": x, "reference": cyc.sample(cf.cycle, 512), "pert": pert}
    for m in todo:
        if bar is not None:
            bar.set_postfix_str(f"{demo.name}: {m.label}")
        t = time.perf_counter()
        try:
            if m.kind == "cpgjax":
                rep = run_cpgjax(demo, cf, m.arg, seed)
            elif m.kind == "dmp":
                rep = run_dmp(demo, cf, m.arg)
            else:
                rep = run_afo(demo, cf, m.arg, seed)
            out, plot = evaluate(rep, cf, norm, pert)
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
    import jax

    vers = {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__}
    for mod in ("pydmps", "similaritymeasures", "cpgjax"):
        try:
            from importlib import metadata

            vers[mod] = metadata.version(mod)
        except Exception:
            vers[mod] = "not installed"
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cores = os.cpu_count()
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(), "cores": cores,
            "versions": vers}


def run(demos: list[Demo], out: str, *, seed: int = 0, figures: bool = True, progress: bool = True,
        notes: list[str] | None = None, command: str = "cpgjax bench peers", vdp: tuple = VDP_DEMOS) -> dict:
    """Run every method on every demo; write report.md, results.json and the figures into ``out``."""
    from tqdm import tqdm

    if not demos:
        raise InputError("no demos to run: give DEMO files, or drop --no-suite")
    demos = unique_names(demos)
    paths = output_paths(out, demos, figures)
    work = plan(demos, vdp)
    t_start = time.perf_counter()
    results = {"command": command, "created": datetime.datetime.now().isoformat(timespec="seconds"),
               "machine": machine(), "settings": settings(), "notes": list(notes or []), "demos": []}
    total = sum(len(ms) for _, ms in work)
    with tqdm(total=total, desc="bench peers", unit="run", file=sys.stderr, disable=not progress, dynamic_ncols=True) as bar:
        for demo, ms in work:
            rec, plots = run_demo(demo, ms, seed, bar)
            results["demos"].append(rec)
            if figures and plots:
                try:
                    from cpgjax.bench import plots as bench_plots

                    bench_plots.demo_figure(paths["figures"][demo.name], demo, plots, {m.key: m.label for m in ms})
                    rec["figure"] = os.path.relpath(paths["figures"][demo.name], out)
                except Exception as e:  # a figure must not cost the numbers
                    rec["figure_error"] = _one_line(e)
            results["wall_seconds"] = time.perf_counter() - t_start
            # Written after every demo: an interrupted run leaves the demos it finished.
            write(paths, results)
    results["wall_seconds"] = time.perf_counter() - t_start
    write(paths, results)
    return results


def write(paths: dict, results: dict) -> None:
    from cpgjax.bench import report as bench_report
    from cpgjax.cli_args import dump_json

    files.write_text(paths["results"], dump_json(results) + "\n")
    files.write_text(paths["report"], bench_report.render(results))


def settings() -> dict:
    from cpgjax.bench import afo

    return {"methods": {m.key: m.label for m in methods()}, "afo_label": AFO_LABEL, "afo_config": afo.AFOConfig()._asdict(),
            "dmp_bfs": list(DMP_BFS), "afo_sizes": list(AFO_SIZES), "vdp_demos": list(VDP_DEMOS), "magnitudes": list(MAGNITUDES), "horizon_periods": HORIZON,
            "tol": TOL, "hold_periods": HOLD, "basin_grid": BASIN_GRID, "basin_starts": BASIN_STARTS,
            "basin_method": BASIN_METHOD}
