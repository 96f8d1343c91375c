"""The peers, each run on one demo into a ``Reproduction``: its cycle, its timings and how to push it.

- **cpgjax** (Hopf or Van der Pol base): ``fit.fit`` with the default config; its learned limit cycle, and
  ``cpgjax basin``'s sweep on fewer starts;
- **rhythmic DMPs** (``pydmps.DMPs_rhythmic``, ``DMP_BFS`` basis functions per joint) on one period of the
  recording, cut after the start-up transient by cpgjax's extractor (``bench.dmp``);
- **an AFO pool** (``AFO_SIZES`` oscillators per joint): our reference implementation of Righetti & Ijspeert
  2006 (``bench.afo``).

Each is handed the same recording and cpgjax's own period estimate (``cf``, the demo's ``CycleFit``).
"""
from __future__ import annotations

import contextlib
import os
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import basin, cpg, fit
from cpgjax import cycle as cyc
from cpgjax.orbit import as_f32
from cpgjax.bench import afo, dmp
from cpgjax.bench.demos import Demo

DMP_BFS = (50, 100, 200)
AFO_SIZES = (10, 20)  # oscillators per joint (at most what the recording resolves)
AFO_LABEL = "AFO pool (our reference implementation of Righetti & Ijspeert 2006)"
BASIN_GRID = 96  # 2-D basin grid side (`cpgjax basin` defaults to 256); N-D: basin_starts(grid) quasi-random starts
QUICK_BASIN_GRID = 48  # ``--quick``'s
BASIN_METHOD = "rk4"  # `cpgjax basin --method rk4`: its default Euler step (T/200) settles off the RK4 cycle on sharp shapes
RATE_STEPS = 4000  # steps of the timed rollouts


class Method(NamedTuple):
    key: str  # column id in results.json
    label: str  # column header
    kind: str  # cpgjax | dmp | afo
    arg: object  # base name | n_bfs | AFOConfig


def methods() -> list[Method]:
    out = [Method("cpgjax_hopf", "cpgjax Hopf", "cpgjax", "hopf"), Method("cpgjax_vdp", "cpgjax VdP", "cpgjax", "vanderpol")]
    out += [Method(f"dmp_{n}", f"DMP {n}", "dmp", n) for n in DMP_BFS]
    out += [Method(f"afo_{n}", f"AFO {n}", "afo", afo.AFOConfig(oscillators=n)) for n in AFO_SIZES]
    return out


class Reproduction(NamedTuple):
    cycle: np.ndarray  # [n, D] one period, time-uniform, demo units
    period: float  # s
    dt: float  # the method's integration step (s)
    fit_seconds: float
    steps_per_second: float
    integrator: str
    push: Callable  # (index [B] on the cycle, delta [B, D] demo units, steps) -> tracks [B, steps + 1, D]
    extra: dict


def basin_starts(grid: int) -> int:
    """N-D basin starts for a 2-D grid side: (2 grid / 3)^2 (96 -> 4096, 48 -> 1024; `cpgjax basin`: 65536)."""
    return max(1, round(2 * grid / 3)) ** 2


def reproduce(demo: Demo, cf, method: Method, seed: int, grid: int = BASIN_GRID) -> Reproduction:
    """``method`` run on ``demo`` (``cf``: the demo's cycle as cpgjax's extractor gives it); ``grid``: the
    cpgjax basin sweep's size (``_basin``)."""
    if method.kind == "cpgjax":
        return run_cpgjax(demo, cf, method.arg, seed, grid)
    if method.kind == "dmp":
        return run_dmp(demo, cf, method.arg)
    return run_afo(demo, cf, method.arg, seed)


# ---------------------------------------------------------------- timing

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


def _timed_rate(run, steps: int, repeats: int = 5) -> float:
    run()  # compile / warm
    best = np.inf
    with one_core():
        for _ in range(repeats):
            t = time.perf_counter()
            run()
            best = min(best, time.perf_counter() - t)
    return steps / best


# ---------------------------------------------------------------- cpgjax

def run_cpgjax(demo: Demo, cf, base: str, seed: int, grid: int = BASIN_GRID) -> Reproduction:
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
             "retrained": info.get("retries") is not None, "basin": _basin(model, seed, grid)}
    return Reproduction(cycle, period, dt, float(res.seconds), rate, "RK4, dt = T/200", push, extra)


_CPG_BATCH: dict = {}


def _cpg_one_impl(p, q, dt):
    return cpg.rollout(p, q, RATE_STEPS, dt, "rk4")


def _cpg_one(p, q, dt):
    if "one" not in _CPG_BATCH:
        _CPG_BATCH["one"] = jax.jit(_cpg_one_impl)
    return _CPG_BATCH["one"](p, q, dt)


def _cpg_batch(steps: int):
    if steps not in _CPG_BATCH:
        _CPG_BATCH[steps] = jax.jit(jax.vmap(lambda p, q, dt: cpg.rollout(p, q, steps, dt, "rk4"), in_axes=(None, 0, None)))
    return _CPG_BATCH[steps]


def _basin(model, seed: int, grid: int = BASIN_GRID) -> dict:
    """``cpgjax basin --method rk4``'s sweep (5 periods, within 1 % of the size for the last half period), on
    fewer starts (a ``grid`` x ``grid`` grid in 2-D, ``basin_starts(grid)`` N-D). RK4 as the recovery measure and ``cpgjax check`` integrate: with the command's default Euler
    step (period / 200) the star and the superellipse settle on Euler's own discrete cycle, more than 1 % off
    the RK4 reference, and would read 5 % and 67 % converged instead of 95 % and 100 %."""
    if model.dim == 2:
        starts = basin.grid_starts(model, grid)
        kind = f"{grid}x{grid} grid over the box grown 50 %"
    else:
        starts = basin.box_starts(model, basin_starts(grid), key=seed)
        kind = f"{basin_starts(grid)} quasi-random starts in the box grown 50 %"
    res = basin.sweep(model, starts, method=BASIN_METHOD, progress=False)
    s = basin.summary(res, model, basin.in_band(model, starts))
    return {"starts": s["starts"], "kind": kind, "method": BASIN_METHOD, "converged_fraction": s["converged_fraction"],
            "converged_fraction_band": s["converged_fraction_band"], "band_starts": s["band_starts"],
            "seconds": s["seconds"], "backend": s["backend"]}


# ---------------------------------------------------------------- the peers

def run_dmp(demo: Demo, cf, n_bfs: int) -> Reproduction:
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
