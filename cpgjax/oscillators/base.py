"""The base-oscillator contract (space B of the seed paper).

An oscillator is a NamedTuple of pure functions. Every vector field has the
same signature, ``vector_field(params, p) -> dp/dt`` with ``p`` of shape [2],
written for one state (callers ``vmap``). ``params`` is a pytree of scalars so
``jax.grad`` reaches frequency and amplitude.

``planar(params, x, y) -> (dx, dy)`` is the same field on the two coordinates, written
with ``+ - * /`` only (optional): one formula that JAX, NumPy scalars and kernel lanes all
run. Where an oscillator gives it, ``vector_field`` is built from it (``field_from_planar``)
and the GPU sweep kernel and the NumPy hardware step run that oscillator too; ``params``
must then be a flat pytree of scalars (a NamedTuple of floats).

``cycle(params, phase)`` samples the stable limit cycle by *time-uniform*
phase in radians (phase 0 .. 2*pi is one period), ``margin(params, phase, rho)``
the inner (rho < 0) and outer (rho > 0) margin curves, and ``period(params)``
the period in the oscillator's own time. ``cycle``, ``margin`` and ``period``
run on concrete params (NumPy in, NumPy out): they build training data.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Oscillator(NamedTuple):
    name: str
    init: Callable[..., Any]  # (**overrides) -> params pytree
    vector_field: Callable[[Any, Any], Any]  # (params, p[2]) -> dp/dt [2]
    cycle: Callable[[Any, np.ndarray], np.ndarray]  # (params, phase[K]) -> [K, 2]
    period: Callable[[Any], float]  # (params) -> period in B-time
    margin: Callable[[Any, np.ndarray, float], np.ndarray] | None = None  # (params, phase[K], rho) -> [K, 2]
    planar: Callable[[Any, Any, Any], tuple] | None = None  # (params, x, y) -> (dx, dy), arithmetic only


def field_from_planar(planar: Callable) -> Callable:
    """``vector_field(params, p[2])`` from ``planar(params, x, y)``: the one formula, stacked."""
    def vector_field(params, p):
        return jnp.stack(planar(params, p[0], p[1]))
    return vector_field


def flat_planar(osc: Oscillator, params):
    """``(field, scalars)`` for kernels that take the params as a flat scalar array:
    ``field(scalars, x, y) -> (dx, dy)`` is the oscillator's own ``planar``; None where it has no
    ``planar`` or a param is not a scalar."""
    if osc.planar is None:
        return None
    leaves, treedef = jax.tree_util.tree_flatten(params)
    if any(np.ndim(v) != 0 for v in leaves):
        return None

    def field(scalars, x, y):
        return osc.planar(jax.tree_util.tree_unflatten(treedef, list(scalars)), x, y)

    return field, leaves


def radial_margin(osc: Oscillator, params, phase, rho):
    """Margin curve = the cycle scaled about the origin by (1 + rho).

    Valid for oscillators whose cycle is star-shaped around a fixed point at
    the origin (Hopf, Van der Pol); an oscillator may supply its own.
    """
    return np.asarray(osc.cycle(params, phase)) * (1.0 + rho)


def margin(osc: Oscillator, params, phase, rho):
    if osc.margin is not None:
        return np.asarray(osc.margin(params, phase, rho))
    return radial_margin(osc, params, phase, rho)


def fourier_table(samples: np.ndarray):
    """Complex Fourier coefficients of a closed, time-uniformly sampled curve."""
    return np.fft.rfft(samples, axis=0) / samples.shape[0]


def eval_fourier_table(coef: np.ndarray, n: int, phase: np.ndarray) -> np.ndarray:
    """Evaluate the rfft series of ``n`` samples at arbitrary phases (radians)."""
    k = np.arange(coef.shape[0])
    w = np.where((k == 0) | ((n % 2 == 0) & (k == n // 2)), 1.0, 2.0)
    e = np.exp(1j * np.outer(np.asarray(phase, float).ravel(), k))
    out = np.real(e @ (coef * w[:, None]))
    return out.reshape(np.shape(phase) + (coef.shape[1],))
