"""The explicit one-step integrators every rollout uses: Euler (the seed's eq. 8) and classic RK4.

One signature, ``solver(f, q, h) -> q_next``, for every caller: ``f(q)`` is the time derivative
at ``q`` and ``h`` the step. The state ``q`` is an array or any pytree of arrays (the fused sweeps
keep a batch as a list of D column vectors, a CPG network its NamedTuple state). The arithmetic
is plain ``+``, ``*`` and ``/``, so the same function runs on JAX arrays and tracers, Pallas
kernel values and NumPy arrays.

Where the step is already folded into ``f`` (``f(q)`` returns the increment ``h dq/dt``, as the
fused sweeps do with their folded weights), pass ``h=None``.
"""
from __future__ import annotations

from typing import Callable

import jax
import numpy as np

from cpgjax.errors import InputError


def _map(fn, *xs):
    """fn over the arrays of a state: directly on one array (the per-tick host step's case), leaf by leaf on a pytree."""
    if isinstance(xs[0], (np.ndarray, np.generic, jax.Array)):
        return fn(*xs)
    return jax.tree_util.tree_map(fn, *xs)


def euler(f: Callable, q, h=None):
    """q + f(q) h (seed eq. 8)."""
    if h is None:
        return _map(lambda q, k: q + k, q, f(q))
    return _map(lambda q, k: q + k * h, q, f(q))


def rk4(f: Callable, q, h=None):
    """Classic fourth-order Runge-Kutta: stages at q, q + h/2 k1, q + h/2 k2, q + h k3."""
    if h is None:
        k1 = f(q)
        k2 = f(_map(lambda q, k: q + 0.5 * k, q, k1))
        k3 = f(_map(lambda q, k: q + 0.5 * k, q, k2))
        k4 = f(_map(lambda q, k: q + k, q, k3))
        return _map(lambda q, a, b, c, e: q + (a + 2.0 * b + 2.0 * c + e) / 6.0, q, k1, k2, k3, k4)
    half = 0.5 * h
    k1 = f(q)
    k2 = f(_map(lambda q, k: q + half * k, q, k1))
    k3 = f(_map(lambda q, k: q + half * k, q, k2))
    k4 = f(_map(lambda q, k: q + h * k, q, k3))
    sixth = h / 6.0
    return _map(lambda q, a, b, c, e: q + sixth * (a + 2.0 * b + 2.0 * c + e), q, k1, k2, k3, k4)


SOLVERS = {"euler": euler, "rk4": rk4}


def get(method: str) -> Callable:
    """The solver called ``method`` ('euler' or 'rk4'); anything else is one line."""
    try:
        return SOLVERS[method]
    except (KeyError, TypeError):
        raise InputError(f"unknown integration method {method!r}; use 'euler' or 'rk4'") from None
