"""Closed-loop refinement, where the fit's best training misses its check.

Where the open-loop fit leaves some starts displaced 2-5 % of the size behind (the field
beyond the training zone can point outward), Adam runs on both maps through RK4 rollouts from
displaced starts, penalising distance to the learned cycle above a decaying envelope, with
on-cycle rollouts anchored to the cycle's phase and the tube-flow loss as regularisers. A
90-step attempt comes first where few starts fail, then 450-step attempts at the full and half
step size while the check still falls short. Refined maps are kept only if they do better by
the check (passing it, then more starts recovered, then faster) and the cycle stays within
REFINE_MAX_NRMSE of the demo's. A learned cycle off the demo's by more than CHECK_GAP is refined
towards the demo cycle itself, with the phase anchor raised (REFINE_GAP_ANCHOR).
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpgjax.cpg import integrate
from cpgjax.errors import InputError
from cpgjax.fit.acceptance import CHECK_GAP, CheckRecord, measure, shape_error
from cpgjax.fit.build import Fitted, open_loop_omega, rescaled
from cpgjax.fit.config import FitConfig
from cpgjax.fit.training import batch_velocity, tube_loss
from cpgjax.fit.tube import Problem, displaced, sample
from cpgjax.orbit import Polyline, coarse_polyline, distance_batch

REFINE_ATTEMPTS = (1.0, 0.5)  # learning-rate scales of the full-length attempts (after the short one)
REFINE_ABORT = 5.0  # an attempt whose tube-flow loss grows this much over its first segment's is stopped
REFINE_VERTICES = 256  # the refinement's distance polyline, padded to a fixed size (one compilation per fit)
REFINE_MAX_NRMSE = 0.004  # a refined cycle further than this from the demo's (of size) is not kept
REFINE_MEDIAN = 0.10  # attempts stop once every check start recovers with this median (periods) or less
REFINE_SHORT_FROM = 0.95  # the short attempt runs only where at least this fraction recovers open-loop
REFINE_GAP_ANCHOR = 3.0  # on-cycle weight of a refinement that mends a learned cycle further than CHECK_GAP off


def refine_lengths(cfg: FitConfig) -> tuple[int, int]:
    """(short attempt's steps or 0, steps per compiled segment): segments divide both lengths."""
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


def closed_loop_loss(pr: Problem, cfg: FitConfig, poly, mp, x0, i_on, anchor=None):
    """Rollouts (refine_method in phase time, 2 pi per period) from displaced starts x0 [N, D] and from
    cycle samples c[i_on] [K]. A displaced rollout must keep its distance to the closed polyline
    ``poly`` under max(d0 exp(-t / tau), floor): mean log(1 + (excess / d0)^2). An on-cycle rollout must
    track the cycle in phase, x(t) = c(phi0 + t): mean |x - c|^2 / (1 % of size)^2. Without that
    anchor the cheapest way to stop escaping rollouts is to slow the whole flow down. ``anchor``: its
    weight (default cfg.refine_anchor)."""
    m = pr.tb.c.shape[0]
    di = max(1, int(round(cfg.refine_dt * m)))  # table samples per step, so targets are table rows
    dt = 2 * np.pi * di / m
    n_steps = max(1, int(round(cfg.refine_horizon * m / di)))
    field = lambda mm, x: batch_velocity(pr, mm, x)  # noqa: E731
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


def refine_program(pr: Problem, cfg: FitConfig, maps):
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

    d = pr.tb.c.shape[1]
    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
    poly = Polyline(a=f32(REFINE_VERTICES, d), ab=f32(REFINE_VERTICES, d), inv_len2=f32(REFINE_VERTICES),
                    phase=f32(REFINE_VERTICES))
    abstract = lambda t: jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), t)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), jnp.float32)
    return jax.jit(run).lower(abstract(maps), abstract(tx.init(maps)), jax.ShapeDtypeStruct((2,), jnp.uint32), poly,
                              scalar, scalar, scalar, scalar).compile()


def refine(key, pr: Problem, cfg: FitConfig, maps, learned: np.ndarray, program=None, lr_scale: float = 1.0,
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


class Attempt(NamedTuple):
    """One refinement attempt, as meta["info"]["refine"]["attempts"] stores it."""

    steps: int
    lr_scale: float
    loss_first: list  # mean [closed-loop, tube-flow] loss over the first 10 % of the steps
    loss_last: list  # ... and over the last 10 %
    recovered: float | None = None  # the refined maps' check; None where they gave no candidate
    stopped: str | None = None  # "diverging" where the attempt was stopped early
    median: float | None = None
    nrmse: float | None = None  # orbital nRMSE of the refined cycle to the demo's
    gap: float | None = None

    def to_json(self) -> dict:
        return {k: v for k, v in self._asdict().items() if v is not None or k == "recovered"}


class RefineRecord(NamedTuple):
    """A fit's refinement, as meta["info"]["refine"] stores it."""

    recovered_before: float  # the open-loop maps' check
    recovered_after: float | None  # the kept attempt's; None where none was kept
    kept: bool
    attempts: tuple  # Attempt, in order
    nrmse_before: float
    gap_before: float
    mend_shape: bool  # the open-loop cycle was more than CHECK_GAP off: refined towards the demo cycle
    kept_attempt: int | None  # index in attempts; None (and left out of the JSON) where none was kept
    seconds: float

    def to_json(self) -> dict:
        d = self._asdict()
        d["attempts"] = [a.to_json() for a in self.attempts]
        if self.kept_attempt is None:
            del d["kept_attempt"]
        return d


def _attempt(key, fitted: Fitted, pr: Problem, cfg: FitConfig, target, program, steps: int, lr_scale: float,
             anchor: float, omega, k_check, name: str) -> tuple[Attempt, Fitted | None]:
    """One attempt: its record and the refined fit (None where it diverged or has no cycle)."""
    new_maps, (first, last) = refine(key, pr, cfg, fitted.maps, target, program, lr_scale, steps, anchor)
    attempt = Attempt(steps, lr_scale, first, last)
    if new_maps is None:
        return attempt._replace(stopped="diverging"), None
    if not all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(new_maps)):
        return attempt, None
    try:  # the open-loop omega again, then the same time scaling
        model, t_learned = rescaled(fitted.model._replace(params=fitted.model.params.replace(
            forward=new_maps["forward"], backward=new_maps["backward"], omega=omega)), name)
        check, learned = measure(model, pr, cfg, k_check)
    except InputError:
        return attempt, None
    attempt = attempt._replace(recovered=check.recovered, median=check.median, nrmse=shape_error(model, learned),
                               gap=check.gap)
    return attempt, Fitted(model, new_maps, fitted.loss, t_learned, check)


def refined(fitted: Fitted, pr: Problem, cfg: FitConfig, key, name: str, program=None) -> Fitted:
    """The ``checked`` fit refined on the closed loop where it misses its check (displaced starts
    left behind, or the learned cycle more than CHECK_GAP off the demo's); refined maps are kept
    only if they do better by the same check (passing, then more starts recovered, then faster)
    with the demo's shape kept. ``key``: the one ``checked`` was given (its check's half measures
    the candidates). ``program``: ``refine_program``'s result for these maps' shapes, if compiled
    already (else compiled here)."""
    k_check, k_refine = jax.random.split(key)
    check, learned = fitted.check, fitted.learned
    # Starts left behind: ask for attraction to the learned cycle. A learned cycle off the demo's
    # (a cut bend): pull rollouts to the demo cycle itself, with the phase anchor REFINE_GAP_ANCHOR.
    mend = check.gap > CHECK_GAP
    if check.recovered == 1.0 and not mend:
        return fitted
    nrmse = shape_error(fitted.model, learned)
    t0 = time.perf_counter()
    # Rollouts can buy attraction by bending the cycle: a candidate must keep the demo's shape.
    max_nrmse = max(REFINE_MAX_NRMSE, nrmse)
    program = refine_program(pr, cfg, fitted.maps) if program is None else program
    target, anchor = (np.asarray(pr.tb.c), REFINE_GAP_ANCHOR) if mend else (learned, cfg.refine_anchor)
    omega = open_loop_omega(fitted.model, fitted.period_before_scaling)
    best, kept, attempts = check.refine_score(), None, []
    for i, (steps, lr_scale) in enumerate(_plan(cfg, check, mend)):
        k = k_refine if i == 0 else jax.random.fold_in(k_refine, i)
        attempt, cand = _attempt(k, fitted, pr, cfg, target, program, steps, lr_scale, anchor, omega, k_check, name)
        attempts.append(attempt)
        if cand is None:
            continue
        if cand.check.refine_score() > best and attempt.nrmse <= max_nrmse:
            best, kept = cand.check.refine_score(), (i, cand)
        if best[0] and -best[-1] <= REFINE_MEDIAN:
            break
    kept_at, out = kept if kept is not None else (None, fitted)
    record = RefineRecord(recovered_before=check.recovered, recovered_after=out.check.recovered if kept else None,
                          kept=kept is not None, attempts=tuple(attempts), nrmse_before=nrmse, gap_before=check.gap,
                          mend_shape=mend, kept_attempt=kept_at, seconds=time.perf_counter() - t0)
    return out._replace(refine=record)


def _plan(cfg: FitConfig, check: CheckRecord, mend: bool) -> list[tuple[int, float]]:
    """[(steps, learning-rate scale)] of the attempts, in order. Where few starts fail, a short
    attempt usually brings them back. Adam through rollouts can diverge from a poor start;
    full-length attempts, the second at half the step size (another key, the same compiled
    segments), run only while no attempt has passed the check."""
    short = refine_lengths(cfg)[0] if check.recovered >= REFINE_SHORT_FROM and not mend else 0
    return ([(short, 1.0)] if short else []) + [(cfg.refine_steps, s) for s in REFINE_ATTEMPTS]

