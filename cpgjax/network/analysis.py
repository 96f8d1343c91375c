"""Networks through the tools models have: rollouts from joint-space starts, basin sweeps, a check.

    traj = simulate(net, x0 [B, sum D], duration, dt)   # as cpgjax.simulate.simulate, for a network
    res = sweep(net, starts [B, sum D])                 # cpgjax.basin.sweep on the network's locked cycle
    report = check(net)                                 # JSON-able: lock, pattern error, shape, steps

A sweep sees the network at its targets (frequency, amplitude, offset, biases) as one autonomous
field over every joint (:func:`cpgjax.network.dynamics.steady_field`); its limit cycle is the
locked pattern, which :func:`locked_cycle` records as a Fourier series so the sweep's learned
cycle starts on it.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import basin
from cpgjax import cycle as cyc
from cpgjax.errors import InputError
from cpgjax.network import build, measure
from cpgjax.network import dynamics as dyn
from cpgjax.orbit import as_f32

MAX_STEPS = 10**7  # rollout steps per start one simulate call takes
LOCK_TOL = np.radians(2.0)  # the pattern target: steady phase differences within 2 deg of the biases


@functools.partial(jax.jit, static_argnames=("n",))
def _rollout(params, state, n, dt, signal=None):
    return dyn.rollout(params, state, n, dt, signal)


def run(params, state, n: int, dt: float, signal=None):
    """Jitted :func:`cpgjax.network.dynamics.rollout` (float32), traces as NumPy float64."""
    last, tr = _rollout(as_f32(params), state, int(n), jnp.float32(dt), signal)
    return last, dyn.Trace(*(np.asarray(a, np.float64) for a in tr))


def start(params, q) -> dyn.NetState:
    """A state at joint-space point q [sum D] (demo units), every filter at its target."""
    s = build.init(params)
    return s._replace(x=dyn.to_state_x(params, s, jnp.asarray(q, jnp.float32)))


def simulate(net, x0, duration: float, dt: float) -> np.ndarray:
    """Rollouts [B, n + 1, sum D] (demo units) from starts x0 [B, sum D], n = round(duration / dt)."""
    x0 = np.atleast_2d(np.asarray(x0, np.float64))
    d = sum(net.dims)
    if x0.shape[1] != d or not np.all(np.isfinite(x0)):
        raise InputError(f"starts must be a finite [B, {d}] array (every unit's joints in order), got shape {x0.shape}")
    if not (np.isfinite(dt) and dt >= net.period * 1e-6):
        raise InputError(f"dt {dt:g} s is under a millionth of the period ({net.period:.4g} s); use e.g. {net.period / 200:.4g}")
    steps = duration / dt
    if not steps <= MAX_STEPS:
        raise InputError(f"duration {duration:g} / dt {dt:g} is {steps:.3g} steps per start, over {MAX_STEPS:.0e}")
    n = int(round(steps))
    if n < 1:
        raise InputError(f"duration {duration} is shorter than one step of dt {dt}")
    p = as_f32(net.params)
    one = lambda q: dyn.rollout(p, start(p, q), n, jnp.float32(dt))[1].q  # noqa: E731
    traj = np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(x0, jnp.float32)))
    if not np.all(np.isfinite(traj)):
        raise InputError(f"the network's rollout diverged at dt = {dt}; use a smaller dt (e.g. {net.period / 200:.4g})")
    return traj


class View(NamedTuple):
    """The network as a sweep sees a model: its params, its locked cycle (demo units) and period."""

    params: dyn.NetParams
    cycle: cyc.Cycle

    @property
    def dim(self) -> int:
        return int(self.cycle.coef.shape[1])

    @property
    def period(self) -> float:
        return float(self.cycle.period)


def locked_cycle(net, n: int = 256, periods: float = 6.0) -> cyc.Cycle:
    """The locked pattern's cycle: from the target pattern, ``periods`` to settle, then one period of n samples
    fitted by a Fourier series (harmonics by cross-validation, as a demo's)."""
    p = net.params
    T = net.period
    dt = T / n
    last, _ = run(p, build.init(p), int(round(periods * n)), dt)
    _, tr = run(p, last, n - 1, dt)
    coef, _ = cyc.fit_fourier(2 * np.pi * np.arange(n) / n, tr.q, max_harmonics=n // 6)
    return cyc.Cycle(coef=coef, period=T)


def view(net) -> View:
    return View(params=net.params, cycle=locked_cycle(net))


def sweep(net, starts, **kw) -> basin.SweepResult:
    """:func:`cpgjax.basin.sweep` for a network: starts [B, sum D] (demo units), convergence to the locked cycle
    (its ``tol`` a fraction of that cycle's size); keyword options as there (``method`` default "rk4")."""
    kw.setdefault("method", "rk4")
    return basin.sweep(view(net), starts, field=dyn.steady_field, params=net.params, backend="reference", **kw)


def start_offsets(n: int) -> np.ndarray:
    """[n] rad off a pattern, unit 0 on it: a golden-ratio sequence over +-0.8 pi, so no symmetric state
    (a splay, a half-cycle swap: saddles of the coupling) is where a run starts."""
    off = (np.mod(np.arange(n) * 0.6180339887 + 0.5, 1.0) - 0.5) * 1.6 * np.pi
    return off - off[0]


def check(net, periods: float = 6.0, dt_frac: float = 1 / 200) -> dict:
    """JSON-able figures of a network: units, pattern, and a run from phases off the pattern
    (:func:`start_offsets`): lock time, steady pattern error, each unit's shape error against its own
    cycle, its largest step against its steady cycle's (over every alignment, ``measure.steady_step``)."""
    p = net.params
    T = net.period
    dt = T * dt_frac
    theta0 = np.asarray(p.biases[0], np.float64) + start_offsets(net.n)
    last, tr = run(p, build.init(p, theta0), int(round(periods / dt_frac)), dt)
    err = measure.pattern_error(tr.theta, p.biases)
    tail = tr.t >= tr.t[-1] - T
    steady_steps = measure.steady_step(p, dt)
    return {
        "units": [{"name": nm, "dim": int(d), "base": m.base_name, "period_s": float(2 * np.pi / float(u.natural))}
                  for nm, d, m, u in zip(net.names, net.dims, net.models, p.units)],
        "period_s": T,
        "biases_deg": np.degrees(np.asarray(p.biases, np.float64)).round(6).tolist(),
        "weights": np.asarray(p.weights, np.float64).tolist(),
        "lock": {
            "start_offsets_deg": np.degrees(start_offsets(net.n)).tolist(),
            "time_periods": measure.settle_time(tr.t, err, LOCK_TOL) / T,
            "steady_error_deg": float(np.degrees(err[tail].max())) if net.n > 1 else 0.0,
            "locked": bool(err[tail].max() <= LOCK_TOL),
        },
        "shape_nrmse": measure.shape_error(p, tr.q[tail]).tolist(),
        "largest_step_ratio": (measure.max_steps(p, tr.q) / steady_steps).tolist(),
    }
