"""Roll a fitted model out from initial states: the library behind ``cpgjax simulate``."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cpg
from cpgjax.orbit import as_f32
from cpgjax.errors import InputError

MAX_STEPS = 10**8  # rollout steps per start that one simulate call takes


def simulate(model, x0: np.ndarray, duration: float, dt: float, method: str = "rk4") -> np.ndarray:
    """Rollouts [B, N+1, D] (demo units) with N = round(duration / dt), row 0 = x0."""
    if not dt >= model.period * 1e-6:
        raise InputError(f"--dt {dt:g} s is under a millionth of the period ({model.period:.4g} s): the float32 CPG would not move; "
                         f"use e.g. period/200 = {model.period / 200:.4g}")
    steps = duration / dt
    if not steps <= MAX_STEPS:
        raise InputError(f"--duration {duration:g} / --dt {dt:g} is {steps:.3g} steps per start, over {MAX_STEPS:.0e}; "
                         "simulate less or take a larger --dt")
    n = int(round(steps))
    if n < 1:
        raise InputError(f"--duration {duration} is shorter than one step of --dt {dt}")
    if x0.shape[0] * (n + 1) * x0.shape[1] * 4 > 4 << 30:
        raise InputError(f"{x0.shape[0]} starts x {n + 1} steps would need over 4 GiB; use fewer starts or a larger --dt")
    params = as_f32(model.params)
    run = jax.jit(jax.vmap(lambda q: cpg.rollout(params, q, n, jnp.float32(dt), method)))
    traj = np.asarray(run(jnp.asarray(x0)))
    if not np.all(np.isfinite(traj)):
        raise InputError(f"the rollout diverged (non-finite states) at dt = {dt}; use a smaller --dt (e.g. period/200 = {model.period / 200:.4g})")
    return traj
