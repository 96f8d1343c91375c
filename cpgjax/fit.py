"""Fit a CPG to a demonstration: margin-augmented data (seed IV.B-C) and maps.

The training data is drawn afresh every step from the band table
(``cpgjax.margins``), in normalised coordinates, at phase phi and normal
offset delta = N(phi) s (s scaled by the local half-width, u = s / width):

- forward target (f1: S -> B): the base cycle at the same phase, moved
  radially to the matching base margin, rho = rho_base * u (the inner and outer
  margins in S land on the base margins rho = -/+ rho_base); for D > 2 the
  other normal offsets land on B's extra contracting coordinates;
- backward target (f2: stepped B point -> dq/dphase): the velocity of the
  *tube flow* phi' = 1, s' = -s / tau, i.e.
      c'(phi) (1 - delta.c''/|c'|^2) - delta / tau.
  On the margins (|u| = 1) it crosses inward, so the band maps into itself
  (Poincare-Bendixson) and an offset decays as exp(-t / tau); on the cycle
  (u = 0) it is the demo's own velocity, so the period is the demo's. Beyond
  the margins (1 < |u| <= 2.5, within the reach) the inward speed saturates.
  For D > 2 the tube is as wide as each normal direction allows: a sample's
  half-width is alpha x the reach along its own normal direction (capped at
  ``band``), not the worst direction's, so a tight bend or a near pass of
  another part of the cycle narrows the tube only on that side.

f1 and f2 are trained jointly in one jit-compiled loop: f2's input is f1's
*output* stepped by the base oscillator, exactly as the CPG evaluates it, so
f1's residual error cannot bend the closed loop.

Where that open-loop fit leaves some starts displaced 2-5 % of the size
behind (the report's recovery check fails: the field beyond the training zone
can point outward), a short closed-loop refinement
follows (``refine``): Adam on both maps through RK4 rollouts from displaced
starts, penalising distance to the learned cycle above a decaying envelope,
with on-cycle rollouts anchored to the cycle's phase and the tube-flow loss as
regularisers. A 90-step attempt comes first where few starts fail, then
450-step attempts at the full and half step size while the check still falls
short. Refined maps are kept only if they do better by the check (passing it, then
more starts recovered, then faster) and the cycle stays within REFINE_MAX_NRMSE
of the demo's. A learned cycle off the demo's by more than CHECK_GAP is refined
towards the demo cycle itself, with the phase anchor raised (REFINE_GAP_ANCHOR).
Where even the refined fit misses the check (starts left behind, or a learned
cycle more than CHECK_GAP of the size off the demo's: an open-loop fit that cut
a tight bend), the maps are trained once more from other initial weights
(``retries``) and the better fit by the same check is kept.
"""
from __future__ import annotations

import copy
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpgjax import cycle as cyc
from cpgjax import demonstration, margins, oscillators
from cpgjax.cpg import CPGParams, base_step, integrate
from cpgjax.errors import InputError
from cpgjax.maps import mlp
from cpgjax.model import Model


class FitConfig(NamedTuple):
    base: str = "hopf"  # base oscillator spec (built-in name, module or .py file)
    width: int = 64  # hidden units in each of the two hidden layers of f1 and f2
    steps: int = 3000  # Adam steps (fresh batch each)
    batch: int = 1024  # samples per step
    lr: float = 1e-2  # peak learning rate (warm-up, then cosine decay)
    tau: float = 0.04  # offset decay time constant, fraction of the period
    band: float = 0.12  # largest margin half-width, fraction of the cycle size
    alpha: float = 0.45  # largest margin half-width, fraction of the local reach
    rho_base: float = 0.3  # base margins at (1 -/+ rho_base) x the base cycle
    outside: float = 2.5  # training zone beyond the margins, in half-widths
    n_phase: int = 512  # band table resolution
    base_steps_per_period: int = 200  # dt_base = base period / this
    forward_weight: float = 30.0  # forward-map loss weight: a faithful f1 keeps f2 simple
    aniso: bool = True  # N-D: a sample's tube half-width follows the reach along its own normal direction (False: the worst direction's)
    # Closed-loop refinement, run only when a displaced-start check fails after the open-loop fit.
    refine_steps: int = 450  # Adam steps through rollouts; 0 turns refinement (and its check) off
    refine_short: int = 90  # steps of a first, short attempt where few starts fail (REFINE_SHORT_FROM); 0: none
    refine_check: int = 200  # displaced starts (2-5 % of size) in the check that decides on refining
    refine_batch: int = 128  # displaced starts rolled out per step
    refine_lo: float = 0.02  # smallest start displacement, fraction of the cycle size
    refine_hi: float = 0.06  # largest start displacement
    refine_horizon: float = 0.5  # rollout length, periods
    refine_dt: float = 0.04  # rollout step, fraction of the period
    refine_method: str = "rk4"  # rollout integrator: "euler" or "rk4"
    refine_tau: float = 0.15  # distance envelope d0 exp(-t / tau), fraction of the period
    refine_floor: float = 0.002  # envelope floor, fraction of the cycle size
    refine_lr: float = 1e-3  # peak learning rate of the refinement
    refine_anchor: float = 0.3  # weight of on-cycle rollouts tracking the cycle in phase (keeps shape and speed)
    refine_weight: float = 10.0  # weight of the open-loop tube-flow loss (keeps the cycle and period)
    retries: int = 1  # full re-trainings (other initial maps) where the check still misses a target after refining


def default_config(**overrides) -> FitConfig:
    return FitConfig()._replace(**overrides)


class FitResult(NamedTuple):
    model: Model
    cycle_fit: demonstration.CycleFit
    loss: float
    seconds: float


def normalisation(coef: np.ndarray):
    """center = the cycle's mean, scale = per-joint half-range (floored at 5 % of the largest)."""
    pts = cyc.evaluate(coef, 2 * np.pi * np.arange(512) / 512)
    half = 0.5 * (pts.max(0) - pts.min(0))
    scale = np.maximum(half, 0.05 * half.max())
    return coef[0].copy(), scale


class _Tables(NamedTuple):
    c: jax.Array
    dc: jax.Array
    ddc: jax.Array
    frame: jax.Array
    w_in: jax.Array
    w_out: jax.Array
    u_in: jax.Array  # how far (in half-widths) the inside training zone reaches
    u_out: jax.Array
    base_rho: jax.Array  # [L] rho levels of the base table
    base_pts: jax.Array  # [M, L, 2] base margins at those levels
    size: float  # bounding-box diagonal of the cycle
    obstacles: jax.Array  # [M, K, D-1] bisector planes of the directional reach (margins.directional_obstacles)


def _tables(band: margins.Band, osc, base_params, cfg: FitConfig) -> _Tables:
    rho_max = cfg.rho_base * cfg.outside
    levels = np.linspace(-rho_max, rho_max, 15)
    pts = np.stack([oscillators.margin(osc, base_params, band.phase, r) for r in levels], axis=1)
    u_in = np.clip(0.9 * band.reach_in / band.inner, 1.0, cfg.outside)
    u_out = np.clip(0.9 * band.reach_out / band.outer, 1.0, cfg.outside)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return _Tables(f32(band.c), f32(band.dc), f32(band.ddc), f32(band.frame), f32(band.inner), f32(band.outer),
                   f32(u_in), f32(u_out), f32(levels), f32(pts), float(np.linalg.norm(band.c.max(0) - band.c.min(0))),
                   f32(band.obstacles))


def sample(key, tb: _Tables, n: int, cfg: FitConfig, base_radius: float):
    """One batch (x, forward target, backward target) from the tube flow."""
    m, d = tb.c.shape
    k_i, k_kind, k_u, k_dir, k_far = jax.random.split(key, 5)
    i = jax.random.randint(k_i, (n,), 0, m)
    kind = jax.random.uniform(k_kind, (n,))
    on_cycle, outside = kind < 0.25, kind > 0.8
    if d == 2:
        u = jax.random.uniform(k_u, (n,), minval=-1.0, maxval=1.0)
        far = jax.random.uniform(k_far, (n,))
        u_far = jnp.where(u > 0, 1.0 + far * (tb.u_out[i] - 1.0), -(1.0 + far * (tb.u_in[i] - 1.0)))
        u = jnp.where(on_cycle, 0.0, jnp.where(outside, u_far, u))
        width = jnp.where(u > 0, tb.w_out[i], tb.w_in[i])
        s = (u * width)[:, None]  # [n, 1]
        uvec = u[:, None]
        umag = jnp.abs(u)
    else:
        nu = jax.random.normal(k_dir, (n, d - 1))
        nu = nu / jnp.linalg.norm(nu, axis=1, keepdims=True)
        r = jax.random.uniform(k_u, (n,))
        if cfg.aniso:  # as the 2-D band: alpha x the reach along this normal, capped; zone within 0.9 x the reach
            reach = margins.directional_reach(tb.obstacles[i], nu, xp=jnp)
            width = jnp.minimum(cfg.band * tb.size, cfg.alpha * reach)
            zone = jnp.clip(0.9 * reach / width, 1.0, cfg.outside)
        else:
            width, zone = tb.w_out[i], tb.u_out[i]
        far = 1.0 + jax.random.uniform(k_far, (n,)) * (zone - 1.0)
        r = jnp.where(on_cycle, 0.0, jnp.where(outside, far, r))
        uvec = nu * r[:, None]
        umag = r
        s = uvec * width[:, None]
    delta = jnp.einsum("ndk,nk->nd", tb.frame[i], s)
    x = tb.c[i] + delta
    dc, ddc = tb.dc[i], tb.ddc[i]
    g = jnp.clip(1.0 - jnp.sum(delta * ddc, 1) / jnp.sum(dc * dc, 1), 0.25, 2.0)
    tau_phase = 2 * np.pi * cfg.tau
    v = dc * g[:, None] - delta / (tau_phase * jnp.maximum(1.0, umag)[:, None])
    rho = cfg.rho_base * uvec[:, 0]
    lv = tb.base_rho
    pos = jnp.clip((rho - lv[0]) / (lv[1] - lv[0]), 0.0, len(lv) - 1.000001)
    j = jnp.floor(pos).astype(jnp.int32)
    f = (pos - j)[:, None]
    plane = tb.base_pts[i, j] * (1 - f) + tb.base_pts[i, j + 1] * f
    extra = cfg.rho_base * base_radius * uvec[:, 1:]
    p = jnp.concatenate([plane, extra], axis=1)
    return x, p, v


class _Problem(NamedTuple):
    """What the open-loop and closed-loop losses share (normalised coordinates, phase time)."""

    tb: _Tables
    proto: CPGParams  # the CPG with omega = 1, unit scale; forward/backward replaced per step
    base_radius: float  # RMS radius of the base cycle: forward-loss scale
    v_scale: float  # mean |c'|^2: backward-loss scale
    size: float  # bounding-box diagonal of the cycle


def _problem(band: margins.Band, osc, base_params, cfg: FitConfig, dt_base: float, contraction: float) -> _Problem:
    d = band.c.shape[1]
    tb = _tables(band, osc, base_params, cfg)
    base_radius = float(np.sqrt(np.mean(np.sum(np.asarray(tb.base_pts[:, len(tb.base_rho) // 2]) ** 2, -1))))
    v_scale = float(np.mean(np.sum(band.dc**2, 1)))
    proto = CPGParams(forward=None, backward=None, base_params=base_params, omega=jnp.float32(1.0),
                      dt_base=jnp.float32(dt_base), contraction=jnp.float32(contraction),
                      center=jnp.zeros(d), scale=jnp.ones(d), base=osc)
    return _Problem(tb, proto, base_radius, v_scale, tb.size)


def _through_maps(pr: _Problem, mp, x):
    """(p = f1(x), v = f2(p stepped in B)) for x [N, D]: the CPG's evaluation, in phase time."""
    p = mlp.apply(mp["forward"], x)
    return p, mlp.apply(mp["backward"], jax.vmap(lambda pi: base_step(pr.proto, pi))(p))


def batch_velocity(pr: _Problem, mp, x):
    """dx/dphase [N, D] at x [N, D]: f2(f1(x) stepped in B), as the CPG evaluates it."""
    return _through_maps(pr, mp, x)[1]


def tube_loss(pr: _Problem, cfg: FitConfig, mp, batch):
    """Open-loop loss: |v - v_t|^2 / v_scale + forward_weight |p - p_t|^2 / base_radius^2."""
    x, p_t, v_t = batch
    p, v = _through_maps(pr, mp, x)
    lf = jnp.mean(jnp.sum((p - p_t) ** 2, 1)) / pr.base_radius**2
    lb = jnp.mean(jnp.sum((v - v_t) ** 2, 1)) / pr.v_scale
    return lb + cfg.forward_weight * lf


def train(key, pr: _Problem, cfg: FitConfig, program=None):
    """Jointly fit f1 and f2 on the tube flow. Returns (maps {"forward", "backward"}, final loss).
    ``program``: ``train_program(pr, cfg)``'s result, to train again without compiling again."""
    d = pr.tb.c.shape[1]
    k1, k2, kd = jax.random.split(key, 3)
    maps = {"forward": mlp.init(k1, d, d, cfg.width), "backward": mlp.init(k2, d, d, cfg.width)}
    run = train_program(pr, cfg) if program is None else program
    mp, loss = run(maps, kd)
    return mp, float(loss)


def train_program(pr: _Problem, cfg: FitConfig):
    """The jit-compiled training loop: (initial maps, key) -> (maps, mean loss of the last 100 steps)."""
    tx = optax.adam(optax.warmup_cosine_decay_schedule(0.0, cfg.lr, min(200, cfg.steps // 10), cfg.steps, cfg.lr * 0.01))

    @jax.jit
    def run(mp, key):
        def body(carry, k):
            mp, st = carry
            batch = sample(k, pr.tb, cfg.batch, cfg, pr.base_radius)
            loss, g = jax.value_and_grad(lambda m: tube_loss(pr, cfg, m, batch))(mp)
            u, st = tx.update(g, st, mp)
            return (optax.apply_updates(mp, u), st), loss

        (mp, _), losses = jax.lax.scan(body, (mp, tx.init(mp)), jax.random.split(key, cfg.steps))
        return mp, jnp.mean(losses[-100:])

    return run


def displaced(key, tb: _Tables, n: int, lo: float, hi: float):
    """n starts c(phi) + N(phi) nu * a: random table phase, unit normal direction nu, a in [lo, hi] (normalised units)."""
    m, d = tb.c.shape
    k_i, k_a, k_dir = jax.random.split(key, 3)
    i = jax.random.randint(k_i, (n,), 0, m)
    a = jax.random.uniform(k_a, (n,), minval=lo, maxval=hi)
    nu = jax.random.normal(k_dir, (n, d - 1))
    nu = nu / jnp.linalg.norm(nu, axis=1, keepdims=True)
    return tb.c[i] + a[:, None] * jnp.einsum("ndk,nk->nd", tb.frame[i], nu)


def closed_loop_loss(pr: _Problem, cfg: FitConfig, poly, mp, x0, i_on, anchor=None):
    """Rollouts (refine_method in phase time, 2 pi per period) from displaced starts x0 [N, D] and from
    cycle samples c[i_on] [K]. A displaced rollout must keep its distance to the closed polyline
    ``poly`` under max(d0 exp(-t / tau), floor): mean log(1 + (excess / d0)^2). An on-cycle rollout must
    track the cycle in phase, x(t) = c(phi0 + t): mean |x - c|^2 / (1 % of size)^2. Without that
    anchor the cheapest way to stop escaping rollouts is to slow the whole flow down. ``anchor``: its
    weight (default cfg.refine_anchor)."""
    from cpgjax.basin.reference import distance_batch

    m = pr.tb.c.shape[0]
    di = max(1, int(round(cfg.refine_dt * m)))  # table samples per step, so targets are table rows
    dt = 2 * np.pi * di / m
    n_steps = max(1, int(round(cfg.refine_horizon * m / di)))
    field = lambda mm, x: batch_velocity(pr, mm, x)
    n = x0.shape[0]

    def body(x, _):
        x1 = integrate(field, mp, x, dt, cfg.refine_method)
        return x1, (distance_batch(poly, x1[:n]), x1[n:])

    _, (d, on) = jax.lax.scan(body, jnp.concatenate([x0, pr.tb.c[i_on]]), None, length=n_steps)
    d0 = distance_batch(poly, x0)
    t = dt * jnp.arange(1, n_steps + 1)[:, None]
    env = jnp.maximum(d0[None] * jnp.exp(-t / (2 * np.pi * cfg.refine_tau)), cfg.refine_floor * pr.size)
    l_disp = jnp.mean(jnp.log1p((jax.nn.relu(d - env) / d0[None]) ** 2))  # log: escaped rollouts don't swamp it
    target = pr.tb.c[(i_on[None] + di * jnp.arange(1, n_steps + 1)[:, None]) % m]  # [n_steps, K, D]
    l_on = jnp.mean(jnp.sum((on - target) ** 2, -1)) / (0.01 * pr.size) ** 2
    return l_disp + (cfg.refine_anchor if anchor is None else anchor) * l_on


REFINE_ATTEMPTS = (1.0, 0.5)  # learning-rate scales of the full-length attempts (after the short one)
REFINE_ABORT = 5.0  # an attempt whose tube-flow loss grows this much over its first segment's is stopped
REFINE_VERTICES = 256  # the refinement's distance polyline, padded to a fixed size (one compilation per fit)
REFINE_MAX_NRMSE = 0.004  # a refined cycle further than this from the demo's (of size) is not kept
REFINE_MEDIAN = 0.10  # attempts stop once every check start recovers with this median (periods) or less
REFINE_SHORT_FROM = 0.95  # the short attempt runs only where at least this fraction recovers open-loop
CHECK_GAP = 0.02  # the fit warns where its learned cycle is further than this (of size) from the demo's (Hausdorff)
REFINE_GAP_ANCHOR = 3.0  # on-cycle weight of a refinement that mends a learned cycle further than CHECK_GAP off


def refine_lengths(cfg: FitConfig) -> tuple[int, int]:
    """(short attempt's steps or 0, steps per compiled segment): segments divide both lengths."""
    import math

    short = min(max(cfg.refine_short, 0), cfg.refine_steps)
    return short, math.gcd(cfg.refine_steps, short) if short else cfg.refine_steps


def refine_lr(step, total, peak):
    """Linear warm-up over a tenth of ``total`` steps, then cosine decay to peak / 10 (as optax's
    warmup_cosine_decay_schedule, with ``total`` traced, so one compiled segment serves any length)."""
    total = jnp.asarray(total, jnp.float32)
    warm = jnp.maximum(1.0, jnp.floor(total / 10))
    step = jnp.asarray(step, jnp.float32)
    frac = jnp.clip((step - warm) / jnp.maximum(total - warm, 1.0), 0.0, 1.0)
    end = 0.1 * peak
    return jnp.where(step < warm, peak * step / warm, end + (peak - end) * 0.5 * (1 + jnp.cos(np.pi * frac)))


def _refine_tx():
    return optax.chain(optax.clip_by_global_norm(1.0), optax.scale_by_adam())


def refine_program(pr: _Problem, cfg: FitConfig, maps):
    """One compiled segment of the refinement loop:
    (maps, adam state, key, poly, lr_scale, first step, total steps, anchor weight) -> (maps, adam state, losses [seg, 2]).

    ``maps`` gives only the structure; ``poly`` is a Polyline of REFINE_VERTICES vertices. An
    attempt of n steps runs n / seg segments, its state carried from one to the next."""
    seg = refine_lengths(cfg)[1]
    tx = _refine_tx()

    def run(mp, st, key, poly, lr_scale, t0, total, anchor):
        def loss_fn(m, k):
            k_x, k_t, k_on = jax.random.split(k, 3)
            x0 = displaced(k_x, pr.tb, cfg.refine_batch, cfg.refine_lo * pr.size, cfg.refine_hi * pr.size)
            i_on = jax.random.randint(k_on, (cfg.refine_batch // 4,), 0, pr.tb.c.shape[0])
            lc = closed_loop_loss(pr, cfg, poly, m, x0, i_on, anchor)
            lt = tube_loss(pr, cfg, m, sample(k_t, pr.tb, cfg.batch, cfg, pr.base_radius))
            return lc + cfg.refine_weight * lt, jnp.stack([lc, lt])

        def body(carry, xs):
            mp, st = carry
            k, i = xs
            (_, lc), g = jax.value_and_grad(loss_fn, has_aux=True)(mp, k)
            u, st = tx.update(g, st, mp)
            lr = refine_lr(t0 + i, total, cfg.refine_lr) * lr_scale
            return (jax.tree_util.tree_map(lambda p, d: p - lr * d, mp, u), st), lc

        (mp, st), lcs = jax.lax.scan(body, (mp, st), (jax.random.split(key, seg), jnp.arange(seg)))
        return mp, st, lcs

    from cpgjax.basin.reference import Polyline

    d = pr.tb.c.shape[1]
    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
    poly = Polyline(a=f32(REFINE_VERTICES, d), ab=f32(REFINE_VERTICES, d), inv_len2=f32(REFINE_VERTICES),
                    phase=f32(REFINE_VERTICES))
    abstract = lambda t: jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), t)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), jnp.float32)
    return jax.jit(run).lower(abstract(maps), abstract(tx.init(maps)), jax.ShapeDtypeStruct((2,), jnp.uint32), poly,
                              scalar, scalar, scalar, scalar).compile()


def refine(key, pr: _Problem, cfg: FitConfig, maps, learned: np.ndarray, program=None, lr_scale: float = 1.0,
           steps: int | None = None, anchor: float | None = None):
    """Closed-loop refinement of both maps: Adam on closed_loop_loss + refine_weight * tube_loss.

    Distances are to ``learned`` [n, D], the open-loop fit's limit cycle in normalised units (what
    the report's recovery measures), so the rollout term asks only for attraction and the cycle's
    shape and period stay with the tube-flow term. Each step draws refine_batch fresh displaced
    starts and a quarter as many on the cycle (the phase anchor). ``steps`` (default
    cfg.refine_steps, a multiple of the program's segment) is the attempt's length; the learning
    rate warms up and decays over it. ``program``: ``refine_program``'s result, if compiled
    ahead. Returns (maps, mean [closed-loop, tube-flow] loss over the first and last 10 % of the
    steps); maps is None where the attempt diverged (the tube-flow loss of a segment above
    REFINE_ABORT times the first segment's, or not finite) and was stopped there. ``anchor``: the
    on-cycle term's weight (default cfg.refine_anchor; the fit raises it to mend a cycle's shape)."""
    from cpgjax.basin.reference import coarse_polyline

    steps = cfg.refine_steps if steps is None else steps
    seg = refine_lengths(cfg)[1]
    if steps % seg:
        raise ValueError(f"refinement of {steps} steps is not a whole number of {seg}-step segments")
    poly = coarse_polyline(np.asarray(learned, np.float64), 0.001 * pr.size, max_points=REFINE_VERTICES,
                           pad_to=REFINE_VERTICES)
    program = refine_program(pr, cfg, maps) if program is None else program
    mp, st, losses = maps, _refine_tx().init(maps), []
    key = jnp.asarray(key, jnp.uint32)
    for i in range(steps // seg):
        mp, st, lc = program(mp, st, jax.random.fold_in(key, i), poly, jnp.float32(lr_scale), jnp.float32(i * seg),
                             jnp.float32(steps), jnp.float32(cfg.refine_anchor if anchor is None else anchor))
        losses.append(np.asarray(lc))
        tube = losses[-1][:, 1].mean()
        if not np.isfinite(tube) or tube > REFINE_ABORT * losses[0][:, 1].mean():
            mp = None  # diverging: the rest of this attempt would only cost time
            break
    lcs = np.concatenate(losses)
    k10 = max(1, steps // 10)
    return mp, (lcs[:k10].mean(0).tolist(), lcs[-k10:].mean(0).tolist())


def _recovery_check(model: Model, cfg: FitConfig, key):
    """The report's recovery sweep on cfg.refine_check displaced starts: (recovered fraction,
    median recovery time in periods, the learned cycle [512, D] in normalised units)."""
    from cpgjax import basin, report

    model_n = report.normalised(model)
    rec = report.recovery(model_n, cfg.refine_check, key)
    return rec["recovered_fraction"], rec["median"], basin.reference_cycle(model_n)


def cycle_gap(c: np.ndarray, learned: np.ndarray, size: float) -> float:
    """Hausdorff distance between two sampled closed curves [M, D] and [L, D], a fraction of ``size``
    (point to point: within half a sample spacing of the polyline measure, ms instead of ~0.4 s)."""
    c, learned = np.asarray(c, np.float64), np.asarray(learned, np.float64)
    d2 = np.sum(c**2, 1)[:, None] + np.sum(learned**2, 1)[None] - 2.0 * c @ learned.T
    d = np.sqrt(np.maximum(d2, 0.0))
    return float(max(d.min(1).max(), d.min(0).max()) / size)


def check_warning(info: dict, name: str) -> str | None:
    """One line for the user where the fit's own check (info["check"]) misses the targets, else None."""
    ck = info.get("check")
    if not ck or _passes(ck):
        return None
    return (f"warning: {name}: the fit's own check found {ck['recovered']:.1%} of {ck['starts']} displaced starts "
            f"recovering and the learned cycle up to {ck['gap']:.1%} of the size off the demo's; fit again with "
            "another --seed, and see `cpgjax check` for the full report")


def _shape_error(model: Model, learned: np.ndarray) -> float:
    """Orbital nRMSE of the learned cycle (normalised units) against the demo cycle, as the report measures it."""
    from cpgjax import report

    in_units = learned * np.asarray(model.params.scale) + np.asarray(model.params.center)
    return report.orbital_error(model, in_units)["orbital_nrmse"]


def model_builder(c, band: margins.Band, osc, base_params, dt_base, contraction, center, scale):
    """(maps, omega, meta) -> the fitted CPG's Model with these maps (all else fixed by the fit)."""
    tables = {"phase": band.phase, "inner": band.inner, "outer": band.outer}

    def make_model(maps, omega, meta):
        params = CPGParams(
            forward=maps["forward"], backward=maps["backward"], base_params=base_params,
            omega=jnp.float32(omega), dt_base=jnp.float32(dt_base), contraction=jnp.float32(contraction),
            center=jnp.asarray(center, jnp.float32), scale=jnp.asarray(scale, jnp.float32), base=osc,
        )
        return Model(params=params, cycle=c, margins=tables, meta=meta)

    return make_model


def fit_cycle(cycle_fit: demonstration.CycleFit, rate: float, *, config: FitConfig | None = None, seed: int = 0,
              name: str = "demo") -> FitResult:
    """Fit the maps for an extracted cycle; returns a Model in the demo's units."""
    cfg = config or default_config()
    t0 = time.perf_counter()
    c = cycle_fit.cycle
    d = c.coef.shape[1]
    if d == 2:
        demonstration.check_planar_simple(c, name)
    center, scale = normalisation(c.coef)
    coef_n = c.coef.copy()
    coef_n[0] = 0.0
    coef_n = coef_n / scale
    band = margins.build(coef_n, n=cfg.n_phase, band=cfg.band, alpha=cfg.alpha, name=name)
    osc = oscillators.get(cfg.base)
    base_params = osc.init()
    t_base = osc.period(base_params)
    dt_base = t_base / cfg.base_steps_per_period
    contraction = 2 * np.pi / t_base  # extra B coordinates contract at the base's angular rate
    pr = _problem(band, osc, base_params, cfg, dt_base, contraction)
    key = jax.random.PRNGKey(seed)
    # What follows training (period, recovery check) compiles for the maps' shapes only:
    # compile it on another thread while the maps train.
    make_model = model_builder(c, band, osc, base_params, dt_base, contraction, center, scale)
    ahead = _Ahead(pr, cfg, make_model)
    try:  # a process must not exit while that thread is inside XLA: stop it, or let it finish
        program = train_program(pr, cfg)
        maps, loss = train(key, pr, cfg, program)
        ahead.wait("period")
        if not np.isfinite(loss):
            raise InputError(f"{name}: training diverged (loss {loss}); try another --seed or a smaller learning rate")
        meta = {
            "base": oscillators.describe(cfg.base), "rate": float(rate),
            "info": {"config": cfg._asdict(), "seed": int(seed), "loss": loss, "loops": cycle_fit.loops,
                     "transient_s": cycle_fit.transient_s, "noise": cycle_fit.noise, "harmonics": cycle_fit.harmonics},
        }
        model = _rescaled(make_model(maps, 2 * np.pi / c.period, meta), name)
        meta["info"]["refine"] = None
        meta["info"]["check"] = None
        meta["info"]["retries"] = None
        if cfg.refine_steps > 0:
            compiled = {}  # the refinement program, compiled once where a first refinement needs it
            model = _refined(model, pr, cfg, maps, jax.random.fold_in(key, 1), name, ahead, compiled)
            tried, kept = [{"retry": 0, "check": model.meta["info"]["check"], "refine": model.meta["info"]["refine"]}], 0
            # Rarely the open-loop fit settles on a cycle that cuts a tight bend and the refinement
            # does not mend it: train again from other initial maps, keep the better by the check.
            for r in range(cfg.retries):
                if _passes(model.meta["info"]["check"]):
                    break
                k = jax.random.fold_in(key, 2 + r)
                maps_r, loss_r = train(k, pr, cfg, program)
                if not np.isfinite(loss_r):
                    continue
                meta_r = copy.deepcopy(meta)
                meta_r["info"]["loss"] = loss_r
                try:
                    cand = _rescaled(make_model(maps_r, 2 * np.pi / c.period, meta_r), name)
                except InputError:
                    continue
                cand = _refined(cand, pr, cfg, maps_r, jax.random.fold_in(k, 1), name, None, compiled)
                tried.append({"retry": r + 1, "check": cand.meta["info"]["check"], "refine": cand.meta["info"]["refine"]})
                if _check_score(cand.meta["info"]["check"]) > _check_score(model.meta["info"]["check"]):
                    model, loss, kept = cand, loss_r, r + 1
            # Where a retry ran: every fit's check and refinement, and which one was kept.
            model.meta["info"]["retries"] = {"fits": tried, "kept": kept} if len(tried) > 1 else None
    finally:
        ahead.close()
    return FitResult(model=model, cycle_fit=cycle_fit, loss=loss, seconds=time.perf_counter() - t0)


def _refine_score(check: dict):
    """Order of refinement candidates: passing the check, then more starts recovered, then faster."""
    return (_passes(check), check["recovered"], -check["median"])


def _passes(check: dict) -> bool:
    return check["recovered"] >= 1.0 and check["gap"] <= CHECK_GAP


def _check_score(check: dict):
    """Order of two fits by their checks: passing, then more starts recovered, then a smaller gap."""
    return (_passes(check), check["recovered"], -check["gap"])


def _refined(model: Model, pr: _Problem, cfg: FitConfig, maps, key, name: str, ahead=None, compiled=None) -> Model:
    """Refine on the closed loop only where the open-loop fit misses its check (displaced starts
    left behind, or the learned cycle more than CHECK_GAP off the demo's), and keep refined maps
    only if they do better by the same check (passing, then more starts recovered, then faster)
    with the demo's shape kept. ``ahead``: the _Ahead compiling the check, if any; ``compiled``: a
    dict that keeps the refinement program for the fit's next call."""
    k_check, k_refine = jax.random.split(key)
    if ahead is not None:
        ahead.wait("check")
    before, median, learned = _recovery_check(model, cfg, k_check)
    check = {"starts": cfg.refine_check, "recovered": before, "median": median, "gap": cycle_gap(pr.tb.c, learned, pr.size)}
    model.meta["info"]["check"] = check  # the open-loop maps' check; a kept refinement replaces it
    # Starts left behind: ask for attraction to the learned cycle. A learned cycle off the demo's
    # (a cut bend): pull rollouts to the demo cycle itself, with the phase anchor REFINE_GAP_ANCHOR.
    mend = check["gap"] > CHECK_GAP
    if before == 1.0 and not mend:
        return model
    nrmse = _shape_error(model, learned)
    t0 = time.perf_counter()
    info = {"recovered_before": before, "recovered_after": None, "kept": False, "attempts": [], "nrmse_before": nrmse,
            "gap_before": check["gap"], "mend_shape": mend}
    # Rollouts can buy attraction by bending the cycle: a candidate must keep the demo's shape.
    max_nrmse = max(REFINE_MAX_NRMSE, nrmse)
    best = _refine_score(check)
    compiled = {} if compiled is None else compiled
    if "refine" not in compiled:
        compiled["refine"] = refine_program(pr, cfg, maps)
    program = compiled["refine"]
    target, anchor = (np.asarray(pr.tb.c), REFINE_GAP_ANCHOR) if mend else (learned, cfg.refine_anchor)
    # Where few starts fail, a short attempt usually brings them back. Adam through rollouts can
    # diverge from a poor start; full-length attempts, the second at half the step size (another
    # key, the same compiled segments), run only while no attempt has passed the check.
    short = refine_lengths(cfg)[0] if before >= REFINE_SHORT_FROM and not mend else 0
    plan = ([(short, 1.0)] if short else []) + [(cfg.refine_steps, s) for s in REFINE_ATTEMPTS]
    for attempt, (steps, lr_scale) in enumerate(plan):
        k = k_refine if attempt == 0 else jax.random.fold_in(k_refine, attempt)
        new_maps, (first, last) = refine(k, pr, cfg, maps, target, program, lr_scale, steps, anchor)
        rec = {"steps": steps, "lr_scale": lr_scale, "loss_first": first, "loss_last": last, "recovered": None}
        info["attempts"].append(rec)
        if new_maps is None:
            rec["stopped"] = "diverging"
            continue
        if not all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(new_maps)):
            continue
        omega = model.params.omega * model.cycle.period / model.meta["info"]["period_before_scaling"]
        try:  # the open-loop omega again, then the same time scaling
            candidate = _rescaled(model._replace(params=model.params.replace(
                forward=new_maps["forward"], backward=new_maps["backward"], omega=omega),
                meta=copy.deepcopy(model.meta)), name)
            rec["recovered"], rec["median"], learned_c = _recovery_check(candidate, cfg, k_check)
            rec["nrmse"] = _shape_error(candidate, learned_c)
            rec["gap"] = cycle_gap(pr.tb.c, learned_c, pr.size)
        except InputError:
            continue
        cand_check = dict(check, recovered=rec["recovered"], median=rec["median"], gap=rec["gap"])
        if _refine_score(cand_check) > best and rec["nrmse"] <= max_nrmse:
            best, kept_model, kept_check = _refine_score(cand_check), candidate, cand_check
            info.update(recovered_after=rec["recovered"], kept=True, kept_attempt=attempt)
        if best[0] and -best[2] <= REFINE_MEDIAN:
            break
    if info["kept"]:
        model = kept_model
        model.meta["info"]["check"] = kept_check
    info["seconds"] = time.perf_counter() - t0
    model.meta["info"]["refine"] = info
    return model


class _Ahead:
    """Compiles, on a background thread, what every fit runs after training, for a stand-in CPG
    with the fitted one's structure (untrained maps): the period's rollout, then the recovery
    check's sweep. ``wait(piece)`` blocks only until that piece is compiled. The refinement
    program is not among them: few fits need it, and compiling it beside the training slowed
    every fit by seconds on 2 cores. An optimisation only: whatever fails here compiles later,
    where it is needed."""

    PIECES = ("period", "check")

    def __init__(self, pr: _Problem, cfg: FitConfig, make_model):
        import threading

        self.pr, self.cfg, self.stand_in = pr, cfg, None
        self._make_model = make_model  # (maps, omega, meta) -> Model, as the fit builds its own
        self._done = {p: threading.Event() for p in self.PIECES}
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpgjax-fit-compile", daemon=True)
        self._thread.start()

    def _run(self):
        from cpgjax import report
        from cpgjax.basin import engine, reference

        try:
            d = self.pr.tb.c.shape[1]
            self.maps = {"forward": mlp.zeros(d, d, self.cfg.width), "backward": mlp.zeros(d, d, self.cfg.width)}
            self.stand_in = self._make_model(self.maps, 1.0, {})
            reference.warm_up(self.stand_in.params, self.stand_in.dim)
            self._done["period"].set()
            if self.cfg.refine_steps > 0 and not self._cancel.is_set():
                m = report.normalised(self.stand_in)
                engine.warm_up(m, self.cfg.refine_check, **report.RECOVERY_SWEEP, duration=3 * m.period)
                self._done["check"].set()
        except Exception:  # noqa: BLE001 - compiled again where it is needed
            pass
        finally:
            for e in self._done.values():
                e.set()

    def wait(self, piece: str):
        """Block until ``piece`` is compiled (or given up)."""
        self._done[piece].wait()

    def cancel(self):
        """Skip the pieces not started yet."""
        self._cancel.set()

    def close(self):
        """Skip the pieces not started yet and wait for the one in progress."""
        self.cancel()
        self._thread.join()


def _rescaled(model: Model, name: str) -> Model:
    """Time scaling: omega multiplies the whole field, so the learned cycle's period is exactly
    inversely proportional to it. Measure it once and rescale so it equals the demo's."""
    from cpgjax import basin

    t_learned = basin.learned_period(model)
    if not (np.isfinite(t_learned) and t_learned > 0):
        raise InputError(f"{name}: the fitted CPG has no periodic orbit through the demo cycle; try another --seed")
    params = model.params.replace(omega=jnp.float32(float(model.params.omega) * t_learned / model.cycle.period))
    model.meta["info"]["period_before_scaling"] = float(t_learned)
    return model._replace(params=params)


def fit(demo: np.ndarray, rate: float, *, config: FitConfig | None = None, seed: int = 0, name: str = "demo") -> FitResult:
    """Demo [T, D] sampled at ``rate`` Hz -> a CPG whose limit cycle is the demo's averaged loop."""
    x = demonstration.validate(np.asarray(demo), name)
    cf = demonstration.extract_cycle(x, rate, name)
    return fit_cycle(cf, rate, config=config, seed=seed, name=name)
