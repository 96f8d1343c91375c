"""The CPG (seed Section IV.A, steps a-e with eq. 8) as pure functions.

One CPG evaluation at a joint-space point q (demo units):

    x  = (q - center) / scale                     normalised S
    p  = f1(x)                                    (b) forward map, p in B
    p' = p + D_B(p) * dt_base                     (c) one base-oscillator step
    dq/dt = omega * f2(p') * scale                (d) backward map gives dq/dphase
    q  = q + dq/dt * dt                           (eq. 8, Euler), or RK4 on the same field

B is the base oscillator's plane plus D - 2 coordinates that contract at
``contraction`` (so any D >= 2 works). ``dt_base`` is the base step the maps
were trained with: a model constant, so the CPG is one autonomous vector field
and the integration step ``dt`` (the seed's dt_S) is free. ``omega`` (rad/s)
scales time so the learned cycle's period is the demo's; ``scale`` scales
amplitude about ``center``. Both are leaves of the params pytree, so speed and
amplitude can be changed online and ``jax.grad`` reaches them.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from cpgjax import solvers
from cpgjax.maps import mlp
from cpgjax.oscillators import Oscillator


@struct.dataclass
class CPGParams:
    forward: Any  # f1 weights (flax dict): normalised S [D] -> B [D]
    backward: Any  # f2 weights (flax dict): B [D] -> dx/dphase [D]
    base_params: Any  # the base oscillator's params pytree
    omega: jax.Array  # [] rad/s, 2 pi / period
    dt_base: jax.Array  # [] base step (B-time) used when training f2
    contraction: jax.Array  # [] rate of the D - 2 extra B coordinates
    center: jax.Array  # [D] demo units
    scale: jax.Array  # [D] demo units per normalised unit
    base: Oscillator = struct.field(pytree_node=False)


def base_field(params: CPGParams, p):
    """D_B: the base oscillator in its plane, linear contraction beside it."""
    plane = params.base.vector_field(params.base_params, p[:2])
    return jnp.concatenate([plane, -params.contraction * p[2:]])


def base_step(params: CPGParams, p):
    """Step (c): p' = p + D_B(p) dt_base."""
    return p + base_field(params, p) * params.dt_base


def phase_velocity(params: CPGParams, x):
    """dx/dphase in normalised coordinates: f2(f1(x) stepped in B)."""
    return mlp.apply(params.backward, base_step(params, mlp.apply(params.forward, x)))


def vector_field(params: CPGParams, q):
    """dq/dt at q (demo units per second)."""
    x = (q - params.center) / params.scale
    return params.omega * phase_velocity(params, x) * params.scale


def integrate(field, params, q, dt, method: str = "euler"):
    """One explicit step of dq/dt = field(params, q): 'euler' (seed eq. 8) or 'rk4' (``cpgjax.solvers``)."""
    return solvers.get(method)(lambda q: field(params, q), q, dt)


def step(params: CPGParams, q, dt, method: str = "euler"):
    """One CPG step of dt seconds: 'euler' is eq. (8) as in the seed, 'rk4' the same field to 4th order."""
    return integrate(vector_field, params, q, dt, method)


def rollout(params: CPGParams, q0, n_steps: int, dt, method: str = "euler"):
    """Trajectory [n_steps + 1, D] from q0 [D] (row 0 is q0). ``vmap`` it over starts."""

    def body(q, _):
        q1 = step(params, q, dt, method)
        return q1, q1

    _, qs = jax.lax.scan(body, q0, None, length=n_steps)
    return jnp.concatenate([q0[None], qs], axis=0)


def final_state(params: CPGParams, q0, n_steps: int, dt, method: str = "euler"):
    """Where a rollout ends, without storing the path (for sweeps)."""
    return jax.lax.fori_loop(0, n_steps, lambda _, q: step(params, q, dt, method), q0)
