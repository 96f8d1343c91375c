"""Fused rollouts of the MLP CPG: many steps per kernel, weights kept close.

Two implementations of the same batched step (seed eq. 8 on a [B, D] batch):

- ``xla``: pure JAX, batch-major. The starts of a device chunk go through in
  tiles of ``TILE`` starts (a tile's hidden activations, ~TILE x width x 4 B,
  stay in L2), each tile runs every step of the sweep inside one compiled
  loop. The D -> width first layer is D broadcast multiply-adds rather than a
  GEMM with K = D, and centre/scale and omega*dt*scale are folded into the
  first and last layers once per sweep. This is the CPU path and the fallback.
- ``pallas``: a Pallas kernel (``kernels.py``; Triton lowering on GPU,
  interpret mode elsewhere) that keeps a block of starts and the map weights
  on-chip for the whole rollout, checkpoints included.

Both return what the reference returns, so ``engine.sweep`` treats them alike.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cpgjax import orbit, solvers
from cpgjax.maps import mlp

TILE = 1024  # starts per in-cache tile on CPU (width 64: 256 KiB of activations)


class Folded(NamedTuple):
    """The CPG's maps with the per-sweep constants folded in (float32)."""

    f1: Any  # [(W, b), ...] forward map, first layer acting on q in demo units
    f2: Any  # [(W, b), ...] backward map, last layer giving dq for one step
    base_params: Any  # the base oscillator's params
    dt_base: jax.Array  # []
    contraction: jax.Array  # []


def fold(params, dt) -> Folded:
    """x = (q - c)/s into f1's first layer; q += omega*dt*s * f2(.) into f2's last.

    Reassociating these products changes results only at float32 rounding.
    """
    f1 = [tuple(l) for l in mlp.layers(params.forward)]
    f2 = [tuple(l) for l in mlp.layers(params.backward)]
    w0, b0 = f1[0]
    inv = 1.0 / params.scale
    f1[0] = (w0 * inv[:, None], b0 - (params.center * inv) @ w0)
    k = params.omega * dt * params.scale
    wl, bl = f2[-1]
    f2[-1] = (wl * k[None, :], bl * k)
    return Folded(f1=f1, f2=f2, base_params=params.base_params, dt_base=params.dt_base,
                  contraction=params.contraction)


# tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= TANH_CLAMP, +-1 beyond (float32 tanh rounds
# to +-1 from |x| ~ 9.01). Minimax in relative error over [0, 9] (degrees 4/4 in x^2,
# fitted in float64, see docs/basin.md): 2.1e-8 before float32 rounding; evaluated in
# float32 it stays within the error of XLA's own tanh (tests/test_basin_fused.py).
# Cheaper than jnp.tanh on CPU because it is plain mul/add/div that XLA fuses into
# the loop that also adds the bias, vectorised at the full AVX-512 width.
TANH_CLAMP = 9.0
TANH_P = (0.9999999794932766, 0.13381035585396106, 0.003495599762806732, 2.0609266805529996e-05, 1.3354904500028376e-08)
TANH_Q = (1.0, 0.46714351189455294, 0.02587702692129858, 0.00032856535435930173, 7.776660396889955e-07)


def tanh_f32(x):
    """float32 tanh as a clamped odd rational function (elementwise, fusable)."""
    x = jnp.clip(x, -TANH_CLAMP, TANH_CLAMP)
    t = x * x
    p = jnp.float32(TANH_P[-1])
    for c in TANH_P[-2::-1]:
        p = p * t + jnp.float32(c)
    q = jnp.float32(TANH_Q[-1])
    for c in TANH_Q[-2::-1]:
        q = q * t + jnp.float32(c)
    # Float32 rounding in P/Q can overshoot 1 by ~2 ulp near the clamp; tanh never does.
    return jnp.clip(x * p / q, -1.0, 1.0)


class ColNet(NamedTuple):
    """One MLP split for the column layout: the D-sized layers as D separate vectors."""

    w0: Any  # D rows [W] of the first kernel
    b0: Any  # [W]
    hidden: Any  # [(W [W, W], b [W]), ...]
    wl: Any  # D columns [W] of the last kernel
    bl: Any  # D scalars


def split(layers) -> ColNet:
    # Done once, outside the step loop: XLA leaves per-step slices of loop-invariant
    # weights inside the loop, each its own (small) kernel launch.
    (w0, b0), *hidden, (wl, bl) = layers
    return ColNet(w0=[w0[j] for j in range(w0.shape[0])], b0=b0, hidden=[tuple(l) for l in hidden],
                  wl=[wl[:, j] for j in range(wl.shape[1])], bl=[bl[j] for j in range(bl.shape[0])])


def _mlp_cols(net: ColNet, xs, act):
    """The MLP on a batch given as D columns [T] each; returns D columns [T].

    Columns rather than a [T, D] array: with D = 2 every elementwise op of the
    small layers then runs along the batch, full vector width, no stride-D access.
    """
    # K = D (2..few): broadcast FMAs beat a GEMM call whose packing would dominate.
    h = net.b0[None, :]
    for w, x in zip(net.w0, xs):
        h = h + x[:, None] * w[None, :]
    h = act(h)
    for w, b in net.hidden:
        h = act(jnp.dot(h, w, precision=jax.lax.Precision.HIGHEST) + b[None, :])
    # N = D: D matrix-vector products instead of a skinny GEMM.
    return [jnp.dot(h, w, precision=jax.lax.Precision.HIGHEST) + b for w, b in zip(net.wl, net.bl)]


def increment_cols(fw: Folded, base, qs, act=jnp.tanh):
    """dq for one Euler step of the batch given as columns (dt folded into f2, maps ``split``)."""
    p = _mlp_cols(fw.f1, qs, act)
    plane = jax.vmap(base.vector_field, in_axes=(None, 1), out_axes=1)(fw.base_params, jnp.stack(p[:2]))
    pp = [p[0] + plane[0] * fw.dt_base, p[1] + plane[1] * fw.dt_base]
    pp += [pj - fw.contraction * pj * fw.dt_base for pj in p[2:]]
    return _mlp_cols(fw.f2, pp, act)


def step_cols(fw: Folded, base, qs, method: str, act=jnp.tanh):
    """One step of the batch given as columns; each increment is already dt * f(q) (dt folded into f2)."""
    return solvers.get(method)(lambda qs: increment_cols(fw, base, qs, act), qs, None)


def _distance_cols(poly, qs):
    """Distance [T] of each start to the polyline, vertices along rows (min is elementwise across rows)."""
    aq = [q[None, :] - poly.a[:, j : j + 1] for j, q in enumerate(qs)]  # [M, T] each
    s = aq[0] * poly.ab[:, 0:1]
    for j in range(1, len(qs)):
        s = s + aq[j] * poly.ab[:, j : j + 1]
    t = jnp.clip(s * poly.inv_len2[:, None], 0.0, 1.0)
    r2 = None
    for j in range(len(qs)):
        r = aq[j] - t * poly.ab[:, j : j + 1]
        r2 = r * r if r2 is None else r2 + r * r
    return jnp.sqrt(jnp.min(r2, axis=0))


def _xla_tile(fw, base, poly, tol, q0, method, plan, act, unroll):
    qs0 = [q0[:, j] for j in range(q0.shape[1])]

    def seg(k, carry):
        qs, far = carry
        qs = jax.lax.fori_loop(0, plan.every, lambda _, qs: step_cols(fw, base, qs, method, act), qs,
                               unroll=max(1, min(unroll, plan.every)))
        # `<=` is False for NaN, so a diverged start counts as far.
        return qs, jnp.where(_distance_cols(poly, qs) <= tol, far, k)

    far0 = jnp.where(_distance_cols(poly, qs0) <= tol, -1, 0).astype(jnp.int32)
    qs, far = jax.lax.fori_loop(1, plan.n_ckpt + 1, seg, (qs0, far0))
    return jnp.stack(qs, axis=1), far


def finish(poly, q, far):
    d, ph = jax.vmap(orbit.nearest, in_axes=(None, 0))(poly, q)
    return q, far, d, ph


ACTS = {"rational": tanh_f32, "xla": jnp.tanh}


def xla_chunk(method: str, plan, tile: int = TILE, tanh: str = "rational", unroll: int = 8):
    """(params, poly, tol, dt, q0 [B, D]) -> (q, far, dist, phase), tiles run one after another.

    ``tanh``: "rational" (``tanh_f32``) or "xla" (``jnp.tanh``); ``unroll``: steps
    per loop iteration between checkpoints.
    """
    act = ACTS[tanh]

    def run(params, poly, tol, dt, q0):
        fw = fold(params, dt)
        fw = fw._replace(f1=split(fw.f1), f2=split(fw.f2))
        b, d = q0.shape
        t = min(tile, b)
        pad = (-b) % t
        qp = jnp.concatenate([q0, jnp.broadcast_to(q0[-1:], (pad, d))]) if pad else q0
        q, far = jax.lax.map(lambda blk: _xla_tile(fw, params.base, poly, tol, blk, method, plan, act, unroll),
                             qp.reshape(-1, t, d))
        return finish(poly, q.reshape(-1, d)[:b], far.reshape(-1)[:b])

    return run


def _host_has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as fh:
            return " avx512f" in fh.read()
    except OSError:  # pragma: no cover - not Linux
        return False


def compiler_options(platform: str):
    """XLA options for the ``xla`` backend's jit on ``platform`` (None: XLA's defaults).

    XLA:CPU vectorises loops at 256 bits by default even on AVX-512 hosts; the
    fused step is ~1/3 elementwise work (tanh, bias, base step), which runs ~1.3x
    faster at 512 bits (benchmarks/basin_throughput.py, docs/basin.md).
    """
    if platform == "cpu" and _host_has_avx512():
        return {"xla_cpu_prefer_vector_width": 512}
    return None
