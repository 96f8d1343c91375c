"""The learned limit cycle a CPG settles on, closed polylines to measure distance to it, and
the measures of a learned cycle against the demo's: the general tools the fit and the basin
sweeps share (both import this module; it imports neither).

    lc = learned_cycle(model)               # LearnedCycle(points [512, D], period T* in s)
    poly = coarse_polyline(lc.points, tol)  # a few hundred vertices, for distances inside jit
    d = distance_batch(poly, q)             # [B], differentiable in q

``learned_cycle`` computes afresh on every call; ``cpgjax.basin.learned_cycle`` is the same
value memoised per model object, for the sweeps that run many times on one model.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from cpgjax import cpg
from cpgjax import cycle as cyc
from cpgjax.cpg import integrate
from cpgjax.errors import InputError


def as_f32(tree):
    """Every float leaf as a float32 array: sweeps run in float32 whatever x64 says."""
    def cast(a):
        a = jnp.asarray(a)
        return a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) or a.dtype == jnp.int32 else a
    return jax.tree_util.tree_map(cast, tree)


def normalised(model):
    """The same CPG in normalised coordinates x = (q - center) / scale (same dynamics, unit scale)."""
    p = model.params
    center = np.asarray(p.center, float)
    scale = np.asarray(p.scale, float)

    def norm(c):
        c = np.asarray(c, float).copy()
        c[0] = c[0] - center
        return c / scale

    params = p.replace(center=jnp.zeros_like(p.center), scale=jnp.ones_like(p.scale))
    demo = getattr(model, "demo_coef", None)
    return model._replace(params=params, cycle=model.cycle._replace(coef=norm(model.cycle.coef)),
                          **({} if demo is None else {"demo_coef": norm(demo)}))


def _demo_loop(model):
    """(the demo's loop [2048, D], its size): where the fit rounded a sharp turn, the loop before the
    rounding (``model.demo_coef``), so the errors include the rounding."""
    ref = model.cycle if getattr(model, "demo_coef", None) is None else model.cycle._replace(coef=model.demo_coef)
    return cyc.sample(ref, 2048), cyc.size(ref)


def orbital_nrmse(model, learned: np.ndarray) -> float:
    """RMS distance of a learned cycle [n, D] to the demo's loop, as a fraction of its size (any rounding included)."""
    demo, size = _demo_loop(model)
    return float(np.sqrt(np.mean(cyc.polyline_distance(learned, demo) ** 2)) / size)


def orbital_error(model, learned: np.ndarray) -> dict:
    """RMS (``orbital_nrmse``) and Hausdorff distance of a learned cycle [n, D] to the demo's loop, as
    fractions of its size, any rounding included."""
    demo, size = _demo_loop(model)
    d_ld = cyc.polyline_distance(learned, demo)
    return {"orbital_nrmse": float(np.sqrt(np.mean(d_ld**2)) / size), "hausdorff": cyc.hausdorff(learned, demo) / size}


@functools.partial(jax.jit, static_argnames=("field", "n", "method"))
def _scan(field, params, q0, n, dt, method):
    def body(q, _):
        q1 = integrate(field, params, q, dt, method)
        return q1, q1
    return jax.lax.scan(body, q0, None, length=n)[1]


def _trajectory(field, params, q0, n, dt, method):
    return np.asarray(_scan(field, params, q0, n, jnp.float32(dt), method), np.float64)


class LearnedCycle(NamedTuple):
    points: np.ndarray  # [n, D] float64, one loop time-uniform, row 0 nearest the demo's phase 0
    period: float  # T*: the loop's period (s), the first return time to the settled point


def learned_cycle(model, n: int = 512, *, periods: int = 6, field=None, params=None) -> LearnedCycle:
    """The learned limit cycle and its period.

    Rolls out from the demo cycle's phase-0 point for ``periods`` (>= 5)
    periods (RK4, dt = period / 200), estimates the learned period T* as the
    first return time to the settled point, then records one loop of n RK4
    steps of T*/n. ``field(params, q)`` replaces the CPG's vector field
    (``params`` defaults to ``model.params``).
    """
    field = cpg.vector_field if field is None else field
    params = model.params if params is None else params
    periods = max(5, int(periods))
    p32 = as_f32(params)
    period = model.period
    dt = period / 200.0
    q0 = jnp.asarray(cyc.evaluate(model.cycle, 0.0), jnp.float32)
    # One compiled scan serves all three rollouts (settle, return, loop): each is a prefix
    # or a continuation of the same fixed-length scan, so it compiles once per model shape.
    n_settle = 200 * periods
    length = max(n_settle + 300, n)
    traj = _trajectory(field, p32, q0, length, dt, "rk4")
    settle = traj[:n_settle]
    if not np.all(np.isfinite(traj[: n_settle + 300])):
        raise InputError("the CPG's rollout from the demo cycle diverges (non-finite states); refit the model")
    q_set = settle[-1]
    # First return to the settled point: the distance's minimum between 0.5 and 1.5 periods
    # (the 300 steps after q_set, i.e. the same rollout continued).
    ret = traj[n_settle : n_settle + 300]
    d = np.linalg.norm(ret - q_set, axis=1)
    lo = 100
    i = lo + int(np.argmin(d[lo:299]))
    # Parabola through the three distances around the minimum gives the sub-step return time.
    d2 = d ** 2
    den = d2[i - 1] - 2 * d2[i] + d2[i + 1]
    frac = 0.5 * (d2[i - 1] - d2[i + 1]) / den if den > 0 else 0.0
    t_ret = (i + 1 + float(np.clip(frac, -1, 1))) * dt
    loop = _trajectory(field, p32, jnp.asarray(q_set, jnp.float32), length, t_ret / n, "rk4")[:n]
    loop = np.roll(loop, 1, axis=0)  # row 0 is q_set's successor after one loop, i.e. q_set again
    start = int(np.argmin(np.linalg.norm(loop - cyc.evaluate(model.cycle, 0.0), axis=1)))
    return LearnedCycle(points=np.roll(loop, -start, axis=0), period=t_ret)


def warm_up(params, dim: int, n: int = 512, periods: int = 6, field=None) -> None:
    """Compile the rollout ``learned_cycle`` runs for CPG params of this structure (their
    values do not matter), e.g. while the maps are still being trained."""
    field = cpg.vector_field if field is None else field
    length = max(200 * max(5, int(periods)) + 300, n)
    jax.block_until_ready(_scan(field, as_f32(params), jnp.zeros((dim,), jnp.float32), length, jnp.float32(0.0), "rk4"))


class Polyline(NamedTuple):
    """A closed polyline for cheap point-to-cycle distances inside the sweep."""

    a: jax.Array  # [M, D] vertices
    ab: jax.Array  # [M, D] edge vectors a[i+1] - a[i]
    inv_len2: jax.Array  # [M] 1 / |ab|^2 (0 for degenerate edges)
    phase: jax.Array  # [M] phase (radians) of each vertex


def coarse_polyline(ref: np.ndarray, tol: float, max_points: int = 256, pad_to: int | None = None) -> Polyline:
    """The fewest vertices (32..max_points, a power of two) taken from ``ref`` whose
    polyline stays within tol/10 of every ref point: the chord error then
    barely moves the convergence decision.

    ``pad_to``: repeat vertex 0 (zero-length edges) up to this many vertices, so the
    shape, and with it the compiled sweep, does not depend on the cycle."""
    n = len(ref)
    m = 32
    while True:
        idx = np.round(np.arange(m) * n / m).astype(int) % n
        pts = ref[idx]
        if m >= max_points or m >= n or cyc.polyline_distance(ref, pts).max() <= 0.1 * tol:
            break
        m *= 2
    phase = 2 * np.pi * idx / n
    if pad_to is not None and pad_to > len(pts):
        # Padding vertices sit on vertex 0 one turn later, so the last real edge still
        # interpolates its phase up to 2 pi (``nearest``).
        k = pad_to - len(pts)
        idx = np.concatenate([idx, np.full(k, idx[0])])
        phase = np.concatenate([phase, np.full(k, phase[0] + 2 * np.pi)])
        pts = ref[idx]
    ab = np.roll(pts, -1, axis=0) - pts
    l2 = np.sum(ab * ab, axis=1)
    inv = np.where(l2 > 0, 1.0 / np.where(l2 > 0, l2, 1.0), 0.0)
    return Polyline(a=jnp.asarray(pts, jnp.float32), ab=jnp.asarray(ab, jnp.float32),
                    inv_len2=jnp.asarray(inv, jnp.float32), phase=jnp.asarray(phase, jnp.float32))


def nearest(poly: Polyline, q):
    """(distance, phase) of the closest point of the polyline to q [D] (one start; vmap it).

    Phase interpolates linearly along the nearest edge.
    """
    aq = q[None, :] - poly.a
    t = jnp.clip(jnp.sum(aq * poly.ab, axis=1) * poly.inv_len2, 0.0, 1.0)
    r = aq - t[:, None] * poly.ab
    d2 = jnp.sum(r * r, axis=1)
    i = jnp.argmin(d2)
    nxt = jnp.where(i + 1 < poly.phase.shape[0], poly.phase[(i + 1) % poly.phase.shape[0]], 2 * jnp.pi)
    ph = poly.phase[i] + t[i] * (nxt - poly.phase[i])
    return jnp.sqrt(d2[i]), jnp.mod(ph, 2 * jnp.pi)


def distance(poly: Polyline, q):
    """Distance of q [D] to the polyline: the cheap checkpoint test (no argmin)."""
    aq = q[None, :] - poly.a
    t = jnp.clip(jnp.sum(aq * poly.ab, axis=1) * poly.inv_len2, 0.0, 1.0)
    r = aq - t[:, None] * poly.ab
    return jnp.sqrt(jnp.min(jnp.sum(r * r, axis=1)))


def distance_batch(poly: Polyline, q):
    """Distances [B] of a batch q [B, D], differentiable in q.

    The nearest edge is picked without gradient from two [B, D] x [D, M] products
    (|q - a|^2 and (q - a).ab expanded), then the distance is computed exactly on
    that edge alone: the same value, and the same gradient as a min over every
    edge (which flows through the nearest edge only), at a fraction of the cost.
    Float32 cancellation in the expansion can pick a neighbour of the nearest edge,
    so the exact distance is the least over the picked edge and its two neighbours."""
    qs = lax.stop_gradient(q)
    hi = lax.Precision.HIGHEST
    qa = jnp.dot(qs, poly.a.T, precision=hi)  # [B, M]
    qab = jnp.dot(qs, poly.ab.T, precision=hi)
    aab = jnp.sum(poly.a * poly.ab, axis=1)
    aq2 = jnp.sum(qs * qs, axis=1)[:, None] - 2.0 * qa + jnp.sum(poly.a * poly.a, axis=1)[None, :]  # |q - a|^2
    proj = qab - aab[None, :]  # (q - a).ab
    t = jnp.clip(proj * poly.inv_len2[None, :], 0.0, 1.0)
    ab2 = jnp.sum(poly.ab * poly.ab, axis=1)[None, :]
    j = jnp.argmin(aq2 - t * (2.0 * proj - t * ab2), axis=1)  # [B]
    m = poly.a.shape[0]
    best = None
    for k in (m - 1, 0, 1):  # the picked edge and its neighbours, exactly
        jk = (j + k) % m
        aq = q - poly.a[jk]
        t = jnp.clip(jnp.sum(aq * poly.ab[jk], axis=1) * poly.inv_len2[jk], 0.0, 1.0)
        r = aq - t[:, None] * poly.ab[jk]
        d2 = jnp.sum(r * r, axis=1)
        best = d2 if best is None else jnp.minimum(best, d2)
    return jnp.sqrt(best)
