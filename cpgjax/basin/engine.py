"""Basin sweeps: roll every start out, decide convergence at checkpoints.

A start has *converged* when its distance to the learned limit cycle
(``reference_cycle``) is at most ``tol * size(demo cycle)`` at every
checkpoint of the last ``hold`` periods. Its *time to converge* is the first
checkpoint time after which it never left that tube again (inf if it did not
converge), its *final phase* the phase of the nearest reference-cycle point at
the end. Checkpoints come every ~period/50; between them the rollout runs
untouched, so the check costs ~1 % of the steps.

Starts go through in chunks (bounded memory) and each chunk is split across
all local devices (``jax.shard_map`` over a 1-D mesh), so one call uses the
CPU, one GPU or eight.
"""
from __future__ import annotations

import functools
import os
import sys
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P
from tqdm.auto import tqdm

from cpgjax import cpg, orbit
from cpgjax import cycle as cyc
from cpgjax.basin import backends, fused, kernels, native
from cpgjax.basin import reference as ref_mod
from cpgjax.cpg import integrate
from cpgjax.orbit import Polyline, as_f32
from cpgjax.errors import InputError


class SweepResult(NamedTuple):
    converged: np.ndarray  # [N] bool, near the learned cycle for the whole last `hold` periods
    time_to_converge: np.ndarray  # [N] float32 s, first checkpoint after which it stayed near; inf if not converged
    final_phase: np.ndarray  # [N] float32 rad, phase of the nearest learned-cycle point at the end
    final_distance: np.ndarray  # [N] float32 demo units, distance to the learned cycle at the end
    final_state: np.ndarray  # [N, D] float32, where each start ended
    seconds: float  # wall time of the whole sweep call (compile included)
    steps_per_start: int  # CPG steps taken by each start
    dt: float  # integration step (s)
    tol: float  # convergence distance (demo units)
    backend: str  # which rollout ran: "reference", "xla" (fused, pure JAX) or "pallas"
    devices: int  # how many devices shared the work


class Plan(NamedTuple):
    """Static shape of a sweep's loop (everything a compiled kernel is specialised on)."""

    n_ckpt: int  # checkpoints after t = 0
    every: int  # steps between checkpoints
    hold: int  # trailing checkpoints that must all be near


def make_plan(period: float, duration: float, dt: float, hold: float) -> Plan:
    every = max(1, int(round(period / 50.0 / dt)))
    n_ckpt = max(1, int(np.ceil(duration / (dt * every))))
    h = max(1, int(round(hold * period / (dt * every))))
    return Plan(n_ckpt=n_ckpt, every=every, hold=min(h, n_ckpt))


def _one_start(field, method, plan: Plan):
    """The reference rollout of one start: fori over checkpoints, fori over steps."""

    def run(params, poly: Polyline, tol, dt, q0):
        def seg(k, carry):
            q, far = carry
            q = jax.lax.fori_loop(0, plan.every, lambda _, q: integrate(field, params, q, dt, method), q)
            # `<=` is False for NaN, so a diverged start counts as far.
            far = jnp.where(orbit.distance(poly, q) <= tol, far, k)
            return q, far

        far0 = jnp.where(orbit.distance(poly, q0) <= tol, -1, 0).astype(jnp.int32)
        q, far = jax.lax.fori_loop(1, plan.n_ckpt + 1, seg, (q0, far0))
        d, ph = orbit.nearest(poly, q)
        return q, far, d, ph

    return run


@functools.lru_cache(maxsize=32)
def _runner(backend: str, field, method: str, plan: Plan, devices: tuple, options: tuple = ()):
    """jit(params, poly, tol, dt, q0 [B, D]) -> (q [B, D], far [B], dist [B], phase [B])."""
    if backend == "reference":
        local = jax.vmap(_one_start(field, method, plan), in_axes=(None, None, None, None, 0))
    else:
        opts = dict(options)
        if backend == "native":  # each CPU device's call gets its share of the host's cores
            opts["threads"] = max(1, native.host_cores() // len(devices))
        local = backends.chunk_fn(backend, method, plan, **opts)
    # The fused CPU loop is elementwise-heavy: let XLA use the host's full vector width.
    copts = fused.compiler_options(devices[0].platform) if backend == "xla" else None
    if len(devices) == 1:
        return jax.jit(local, compiler_options=copts)
    mesh = Mesh(np.array(devices), ("starts",))
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P(), P(), P("starts")),
                            out_specs=(P("starts"), P("starts"), P("starts"), P("starts")), check_vma=False)
    return jax.jit(sharded, compiler_options=copts)


def _is_cpg_field(field) -> bool:
    return field is None or field is cpg.vector_field


def resolve_backend(backend: str, field, method: str) -> str:
    """'auto' -> the fused rollout when it applies (the MLP CPG field), else the reference."""
    if backend not in ("auto", "reference", "fused", "native", "pallas", "xla"):
        raise InputError(f"unknown sweep backend {backend!r}; use auto, reference, fused, native, xla or pallas")
    if backend == "reference":
        return backend
    if not _is_cpg_field(field):
        if backend == "auto":
            return "reference"
        raise InputError(f"backend {backend!r} only runs the MLP CPG field; use backend='reference' for a custom field")
    return backends.pick(backend, method)


SMALL_SWEEP = 4096  # starts up to which a sweep is compile-bound: the fused CPU loop is not
# unrolled and the polyline is padded to POLY_PAD vertices (one compilation for any cycle)
POLY_PAD = 256
COMPILE_BOUND = 1024  # CPU sweeps up to this many starts: "auto" runs the reference rollout


def _default_chunk(backend: str, n_dev: int) -> int:
    platform = jax.devices()[0].platform
    per = (1 << 20) if platform == "gpu" else (1 << 14)
    return per * n_dev


class Setup(NamedTuple):
    """What a sweep of a model runs (``setup``): the backend, its compiled runner and the checked options."""

    backend: str
    run: Callable
    plan: Plan
    chunk: int
    dt: float
    tol_abs: float
    n_dev: int
    params: object

    def compiled(self) -> int:
        """How many compiled variants the runner holds (one serves every chunk of a sweep)."""
        return self.run._cache_size()


def setup(model, n, *, duration=None, dt=None, tol=0.01, method="euler", chunk=None, backend="auto", hold=0.5,
           field=None, params=None, devices=None, options=None) -> Setup:
    """What a sweep of n starts compiles and runs: checked options, plan, runner, chunk size."""
    period = model.period
    duration = 5.0 * period if duration is None else float(duration)
    dt = period / 200.0 if dt is None else float(dt)
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be > 0 seconds, got {duration}")
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise InputError(f"dt must be > 0 and at most the duration, got {dt}")
    if not (np.isfinite(tol) and tol > 0):
        raise InputError(f"tol must be > 0 (a fraction of the cycle size), got {tol}")
    if method not in ("euler", "rk4"):
        raise InputError(f"unknown integration method {method!r}; use 'euler' or 'rk4'")
    if not (np.isfinite(hold) and hold > 0):
        raise InputError(f"hold must be > 0 periods, got {hold}")
    be = resolve_backend(backend, field, method)
    fld = cpg.vector_field if field is None else field
    prm = as_f32(model.params if params is None else params)
    devs = tuple(jax.local_devices() if devices is None else devices)
    n_dev = len(devs)
    plan = make_plan(period, duration, dt, hold)
    tol_abs = float(tol) * cyc.size(model.cycle)
    opts = dict(options or {})
    if be == "native":
        if not native.available():
            if backend == "native":
                raise InputError(f"the native sweep kernel is not available: {native.unavailable_reason()}; "
                                 "use backend='xla'")
            be = "xla"
        elif not native.supports(prm):
            if backend == "native":
                raise InputError("the native sweep kernel runs Hopf or Van der Pol bases with D <= 8 and one hidden "
                                 "width (a multiple of 8, at most 256); use backend='xla'")
            be = "xla"
        elif opts:  # options name the xla backend's knobs (tile, unroll, tanh)
            if backend == "native":
                raise InputError(f"the native sweep kernel takes no options, got {sorted(opts)}")
            be = "xla"
    if backend == "auto" and be == "xla" and n <= COMPILE_BOUND and not options:
        be = "reference"  # as fast to run at this size, and its loop compiles ~1 s sooner
    if be == "pallas" and backend in ("auto", "fused"):
        if not kernels.supports(prm, opts):  # e.g. width-128 weights overflow shared memory at tf32x3
            be, opts = "xla", {k: v for k, v in opts.items() if k in ("tile", "unroll")}
    if be == "xla" and "unroll" not in opts and n <= SMALL_SWEEP:
        opts["unroll"] = 1  # a small sweep is compile-bound: an unrolled loop body compiles ~2x slower
    run = _runner(be, fld, method, plan, devs, tuple(sorted(opts.items())) if be != "reference" else ())
    chunk = _default_chunk(be, n_dev) if chunk is None else int(chunk)
    if chunk < 1:
        raise InputError(f"chunk must be >= 1 start, got {chunk}")
    # Every chunk has the same shape (padded), so one compilation serves the sweep;
    # small sweeps use a smaller chunk instead of padding up to the default.
    chunk = min(chunk, n + (-n) % n_dev)
    chunk += (-chunk) % n_dev
    return Setup(be, run, plan, chunk, dt, tol_abs, n_dev, prm)


def warm_up(model, n: int, **kw) -> None:
    """Compile what ``sweep(model, starts [n, D], **kw)`` will run, on dummy inputs, without
    the model's learned cycle (so it can run while the maps are still being trained: only
    their shapes matter). Small sweeps only (n <= SMALL_SWEEP), whose polyline has a fixed
    number of vertices."""
    if n > SMALL_SWEEP:
        raise ValueError(f"warm_up covers sweeps of at most {SMALL_SWEEP} starts, got {n}")
    kw.pop("progress", None)
    st = setup(model, n, **kw)
    ring = np.stack([np.cos(np.linspace(0, 2 * np.pi, 64, endpoint=False))] * model.dim, 1)
    poly = orbit.coarse_polyline(ring, st.tol_abs, max_points=32, pad_to=POLY_PAD)
    q0 = jnp.zeros((st.chunk, model.dim), jnp.float32)
    jax.block_until_ready(st.run(st.params, poly, jnp.float32(st.tol_abs), jnp.float32(st.dt), q0))


def sweep(model, starts, *, duration: float | None = None, dt: float | None = None, tol: float = 0.01,
          method: str = "euler", chunk: int | None = None, backend: str = "auto", hold: float = 0.5,
          field: Callable | None = None, params=None, devices=None, progress: bool | None = None,
          options: dict | None = None) -> SweepResult:
    """Roll every start [N, D] out for ``duration`` s (default 5 periods) at step
    ``dt`` (default period / 200) and classify it against the learned cycle.

    ``tol`` is a fraction of ``cycle.size(model.cycle)``; ``hold`` (periods) is
    how long a start must stay within it at the end to count as converged.
    ``field(params, q) -> dq/dt`` replaces the CPG's vector field (``params``
    defaults to ``model.params``); ``devices`` defaults to every local device;
    ``chunk`` is the number of starts in flight at once (all devices together);
    ``backend`` "auto" runs the fused rollout: pallas on a GPU, the native kernel on the
    CPU (``basin/native``; where it cannot run, xla, and the reference for CPU sweeps of at
    most COMPILE_BOUND starts without ``options``);
    ``options`` go to the fused backend (xla: ``tile``, ``unroll``, ``tanh``; native: none;
    pallas: ``block``, ``tanh``,
    ``precision`` = "tf32x3" | "f16x3" | "tf32x3split" | "highest" | "tf32", ``num_warps``, ``streams``).
    """
    t0 = time.perf_counter()
    starts = np.asarray(starts)
    if starts.ndim != 2 or starts.shape[1] != model.dim or starts.shape[0] < 1:
        raise InputError(f"starts must be an [N, {model.dim}] array with N >= 1, got shape {starts.shape}")
    if not np.all(np.isfinite(starts)):
        raise InputError("starts contain NaN or inf; give finite initial states")
    n = len(starts)
    st = setup(model, n, duration=duration, dt=dt, tol=tol, method=method, chunk=chunk, backend=backend, hold=hold,
                field=field, params=params, devices=devices, options=options)
    be, run, plan, chunk, dt, tol_abs, n_dev = st.backend, st.run, st.plan, st.chunk, st.dt, st.tol_abs, st.n_dev
    ref = ref_mod.reference_cycle(model, field=field, params=params)
    poly = orbit.coarse_polyline(ref, tol_abs, pad_to=POLY_PAD if n <= SMALL_SWEEP else None)
    q_out = np.empty((n, model.dim), np.float32)
    far = np.empty(n, np.int32)
    dist = np.empty(n, np.float32)
    phase = np.empty(n, np.float32)
    n_chunks = -(-n // chunk)
    bar = None
    if progress or (progress is None and n_chunks > 4 and sys.stderr.isatty()):
        bar = tqdm(total=n, unit="start", unit_scale=True, desc="basin sweep", leave=False)
    args = (st.params, poly, jnp.float32(tol_abs), jnp.float32(dt))
    # Keep one chunk in flight while the previous one's results come back to the host.
    pending = None
    for c in range(n_chunks + 1):
        if c < n_chunks:
            lo = c * chunk
            blk = starts[lo : lo + chunk].astype(np.float32)
            if len(blk) < chunk:
                blk = np.concatenate([blk, np.broadcast_to(blk[-1:], (chunk - len(blk), model.dim))])
            nxt = (lo, run(*args, jnp.asarray(blk)))
        else:
            nxt = None
        if pending is not None:
            plo, outs = pending
            m = min(chunk, n - plo)
            qq, ff, dd, pp = (np.asarray(o) for o in outs)
            q_out[plo : plo + m], far[plo : plo + m] = qq[:m], ff[:m]
            dist[plo : plo + m], phase[plo : plo + m] = dd[:m], pp[:m]
            if bar is not None:
                bar.update(m)
        pending = nxt
    if bar is not None:
        bar.close()

    converged = far <= plan.n_ckpt - plan.hold
    ttc = np.where(converged, (far + 1).astype(np.float64) * plan.every * dt, np.inf).astype(np.float32)
    return SweepResult(converged=converged, time_to_converge=ttc, final_phase=phase, final_distance=dist,
                       final_state=q_out, seconds=time.perf_counter() - t0,
                       steps_per_start=plan.n_ckpt * plan.every, dt=dt, tol=tol_abs, backend=be, devices=n_dev)


def host_bytes(n: int, dim: int, plot: bool = False) -> int:
    """Host memory a sweep of ``n`` starts needs at its peak: the starts, the results and the band test
    (measured: ~100 B a start in 2-D from the 1024² and 2048² sweeps' resident sizes), and the plot's images."""
    return int(n) * (64 + 24 * int(dim) + (32 if plot else 0))


def default_memory() -> int:
    """The default host-memory budget of a sweep: half the memory this machine has free now, at most 4 GiB."""
    try:
        free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        free = 8 << 30
    return int(min(4 << 30, free // 2))


def check_memory(n: int, dim: int, budget: int, plot: bool = False, what: str = "the sweep") -> None:
    """Refuse in one line a sweep whose host memory would exceed ``budget`` bytes (before anything is allocated)."""
    need = host_bytes(n, dim, plot)
    if need > budget:
        raise InputError(f"{what} of {n:,} starts needs about {need / 2**30:.1f} GiB of memory, over the budget of "
                         f"{budget / 2**30:.1f} GiB: use fewer starts (a smaller --grid or --starts) or raise --memory")


def summary(result: SweepResult, model, in_band_mask=None, quantiles=(0.5, 0.9, 0.99)) -> dict:
    """JSON-able figures of a sweep: counts, speed, converged fractions, and
    recovery-time quantiles (fractions of the period) over converged starts."""
    conv = np.asarray(result.converged, bool)
    n = int(conv.size)
    out = {
        "starts": n,
        "steps_per_start": int(result.steps_per_start),
        "seconds": float(result.seconds),
        "cpg_steps_per_second": float(n * result.steps_per_start / max(result.seconds, 1e-12)),
        "backend": result.backend,
        "devices": int(result.devices),
        "converged_fraction": float(conv.mean()) if n else 0.0,
        "converged_fraction_band": None,
        "band_starts": None,
    }
    if in_band_mask is not None:
        band = np.asarray(in_band_mask, bool)
        if band.shape != conv.shape:
            raise InputError(f"in_band_mask has shape {band.shape}, the sweep has {conv.shape} starts")
        out["band_starts"] = int(band.sum())
        out["converged_fraction_band"] = float(conv[band].mean()) if band.any() else None
    t = np.asarray(result.time_to_converge, float)[conv] / model.period
    for q in quantiles:
        out[f"recovery_q{int(round(q * 100))}"] = float(np.quantile(t, q)) if t.size else None
    return out
