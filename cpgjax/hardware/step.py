"""One CPG tick as a host function ``step(q, omega, scale) -> q`` (float32 NumPy).

Two backends compute the same ``cpgjax.cpg.step``:

- ``"jax"``: the step jitted once, with ``omega`` and ``scale`` as arguments
  (so online speed/amplitude changes never recompile) and warmed up before
  the loop. Its cost is mostly dispatch (tens of µs on a laptop CPU).
- ``"numpy"``: the same arithmetic in NumPy: f1 and f2 are read out as
  float32 weight matrices and the base oscillator's field is its own
  ``planar(params, x, y)`` formula run on float32 scalars (the built-ins give
  one; so may a user's oscillator, else it uses the JAX backend), stepped by
  the same ``cpgjax.solvers``. It matches the JAX step to float32 rounding
  (``tests/test_hardware_step.py``).

``make(..., backend="auto")`` times both on this machine and keeps the faster,
so the per-tick compute is the cheaper of the two wherever the stream runs
(CPU or GPU JAX); for a base with no NumPy field it is the JAX step, and an
explicit ``backend="numpy"`` is refused in one line (``InputError``).
"""
from __future__ import annotations

import time
from typing import Callable

import jax
import numpy as np

from cpgjax import cpg, oscillators, solvers
from cpgjax.errors import InputError
from cpgjax.maps import mlp


def numpy_supported(params) -> bool:
    """Whether the base oscillator gives a ``planar`` field over scalar params (what the NumPy step runs)."""
    return oscillators.flat_planar(params.base, params.base_params) is not None


def numpy_step(params, dt: float, method: str = "euler") -> Callable:
    """``cpg.step`` for fixed weights as float32 NumPy (see module docstring)."""
    if not numpy_supported(params):
        raise InputError(f"--backend numpy: the base oscillator {params.base.name!r} gives no planar(params, x, y) field "
                         "over scalar params, so there is no NumPy step for it; use --backend auto or jax")
    planar = params.base.planar
    f32 = np.float32
    fw = [(np.asarray(w, f32), np.asarray(b, f32)) for w, b in mlp.layers(params.forward)]
    bw = [(np.asarray(w, f32), np.asarray(b, f32)) for w, b in mlp.layers(params.backward)]
    bp = jax.tree_util.tree_map(f32, params.base_params)
    center = np.asarray(params.center, f32)
    dt_base = f32(params.dt_base)
    neg_contraction = -f32(params.contraction)
    dt = f32(dt)
    solver = solvers.get(method)

    def net(layers, x):
        for w, b in layers[:-1]:
            x = np.tanh(x @ w + b)
        w, b = layers[-1]
        return x @ w + b

    def vf(q, omega, scale):
        x = (q - center) / scale
        p = net(fw, x)
        d = neg_contraction * p  # the contracting coordinates; the plane is overwritten next
        d[0], d[1] = planar(bp, p[0], p[1])
        return omega * net(bw, p + d * dt_base) * scale

    def step(q, omega, scale):
        return solver(lambda q: vf(q, omega, scale), q, dt)

    return step


def jax_step(params, dt: float, method: str = "euler") -> Callable:
    """``cpg.step`` jitted once, ``omega``/``scale`` traced so changing them is free."""
    f = jax.jit(lambda q, omega, scale: cpg.step(params.replace(omega=omega, scale=scale), q, dt, method))

    def step(q, omega, scale):
        return np.asarray(f(q, omega, scale))

    return step


def _time(step, q, omega, scale, n=200) -> float:
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        step(q, omega, scale)
        ts[i] = time.perf_counter() - t
    return float(np.median(ts))


def make(params, dt: float, method: str = "euler", backend: str = "auto"):
    """(step, backend name): a warmed-up host step of ``dt`` seconds."""
    q = np.asarray(params.center, np.float32).copy()
    omega = np.float32(params.omega)
    scale = np.asarray(params.scale, np.float32)
    if backend == "numpy" or (backend == "auto" and numpy_supported(params)):
        np_step = numpy_step(params, dt, method)
        if backend == "numpy":
            return np_step, "numpy"
    if backend not in ("auto", "numpy", "jax"):
        raise ValueError(f"unknown step backend {backend!r}; use auto, numpy or jax")
    jx_step = jax_step(params, dt, method)
    jx_step(q, omega, scale)  # compile before the loop
    if backend == "jax" or not numpy_supported(params):
        return jx_step, "jax"
    if _time(np_step, q, omega, scale) <= _time(jx_step, q, omega, scale):
        return np_step, "numpy"
    return jx_step, "jax"
