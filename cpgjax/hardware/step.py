"""One CPG tick as a host function ``step(q, omega, scale) -> q`` (float32 NumPy).

Two backends compute the same ``cpgjax.cpg.step``:

- ``"jax"``: the step jitted once, with ``omega`` and ``scale`` as arguments
  (so online speed/amplitude changes never recompile) and warmed up before
  the loop. Its cost is mostly dispatch (tens of µs on a laptop CPU).
- ``"numpy"``: the same arithmetic exported to NumPy: f1 and f2 are read out
  as float32 weight matrices and the base oscillator's field is a NumPy
  formula (the built-in Hopf and Van der Pol, recognised by identity, not by
  name: a user's oscillator, whatever it is called, uses the JAX backend). It
  matches the JAX step to float32 rounding (``tests/test_hardware_step.py``).

``make(..., backend="auto")`` times both on this machine and keeps the faster,
so the per-tick compute is the cheaper of the two wherever the stream runs
(CPU or GPU JAX); for a base with no NumPy field it is the JAX step, and an
explicit ``backend="numpy"`` is refused in one line (``InputError``).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from cpgjax import oscillators
from cpgjax.errors import InputError
from cpgjax.maps import mlp

# NumPy twins of the built-in base oscillators' vector fields (x, y) -> (x', y').
_FIELDS = {
    "hopf": lambda bp, x, y: (-bp.omega * y + x * (bp.mu - (x * x + y * y)),
                              bp.omega * x + y * (bp.mu - (x * x + y * y))),
    "vanderpol": lambda bp, x, y: (y, bp.mu * (1.0 - x * x) * y - x),
}


def _field_name(params) -> str | None:
    """The built-in whose NumPy field applies: by identity, never by name (a user's
    oscillator may call itself "hopf" and have another field)."""
    name = oscillators.builtin_name(params.base)
    return name if name in _FIELDS else None


def numpy_supported(params) -> bool:
    return _field_name(params) is not None


def numpy_step(params, dt: float, method: str = "euler") -> Callable:
    """``cpg.step`` for fixed weights as float32 NumPy (see module docstring)."""
    field_name = _field_name(params)
    if field_name is None:
        user = oscillators.builtin_name(params.base) is None
        raise InputError(f"--backend numpy: there is no NumPy step for the base oscillator {params.base.name!r}"
                         + (" (a user's oscillator, not the built-in)" if user else "")
                         + f"; only the built-in {', '.join(_FIELDS)} have one; use --backend auto or jax")
    f32 = np.float32
    fw = [(np.asarray(w, f32), np.asarray(b, f32)) for w, b in mlp.layers(params.forward)]
    bw = [(np.asarray(w, f32), np.asarray(b, f32)) for w, b in mlp.layers(params.backward)]
    bp = type(params.base_params)(*(f32(v) for v in params.base_params))
    field = _FIELDS[field_name]
    center = np.asarray(params.center, f32)
    dt_base = f32(params.dt_base)
    neg_contraction = -f32(params.contraction)
    dt = f32(dt)

    def net(layers, x):
        for w, b in layers[:-1]:
            x = np.tanh(x @ w + b)
        w, b = layers[-1]
        return x @ w + b

    def vf(q, omega, scale):
        x = (q - center) / scale
        p = net(fw, x)
        d = neg_contraction * p  # the contracting coordinates; the plane is overwritten next
        d[0], d[1] = field(bp, p[0], p[1])
        return omega * net(bw, p + d * dt_base) * scale

    if method == "euler":
        def step(q, omega, scale):
            return q + vf(q, omega, scale) * dt
    elif method == "rk4":
        half, sixth = f32(0.5) * dt, dt / f32(6.0)

        def step(q, omega, scale):
            k1 = vf(q, omega, scale)
            k2 = vf(q + half * k1, omega, scale)
            k3 = vf(q + half * k2, omega, scale)
            k4 = vf(q + dt * k3, omega, scale)
            return q + sixth * (k1 + f32(2.0) * k2 + f32(2.0) * k3 + k4)
    else:
        raise ValueError(f"unknown integration method {method!r}; use 'euler' or 'rk4'")
    return step


def jax_step(params, dt: float, method: str = "euler") -> Callable:
    """``cpg.step`` jitted once, ``omega``/``scale`` traced so changing them is free."""
    import jax

    from cpgjax import cpg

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
