"""Build a network from fitted models, start it, and change what it should do (pure: params in, params out).

    net = couple([fr, fl, rr, rl], "trot", names=gaits.LEGS)
    state = init(net.params)                        # every unit on its cycle, in the trot pattern
    state, trace = rollout(net.params, state, 400, net.period / 200)
    params = with_gait(net.params, "bound")         # the state moves there at 1 / tau_gait
    params = modulate(params, omega=2 * params.omega, amplitude=1.2)

Defaults, from the dynamics (``T`` the mean learned period, ``w`` = 2 pi / T):

- weights W_ij = w / N for every pair: at a lock the phase differences then relax at rate
  N W = w, one e-fold per radian of the cycle (T / 2 pi), and |coupling| < w keeps the
  requested speed within (0, 2) x the steady one before the clip;
- frequency: every unit at the mean w (locked units share one frequency; a unit whose own
  frequency differs runs at it by its speed factor, so the lock is exact);
- tau = T / 14: a modulation step settles to 2 % in 5.83 tau = 0.42 T, within one period of the
  new rhythm for frequencies up to x 2;
- tau_gait = T / (2 pi): a half-cycle bias change is within 5 deg after ln(180 / 5) tau_gait = 0.57 T;
- slowest = 0.2 (a unit slows to a fifth at most, never stops); reset_rate = w (a reset's debt
  e-folds in T / 2 pi);
- entrainment off; its estimator's defaults (band 0.7, gamma 0.2, dc 0.3) are in :mod:`.feedback`.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from cpgjax.errors import InputError
from cpgjax.network import gaits
from cpgjax.network import units as un
from cpgjax.network.dynamics import Entrain, Filter, NetParams, NetState, Sense, dims

BAND, GAMMA, DC = 0.7, 0.2, 0.3  # entrainment estimator (see feedback.py for why)


class Network(NamedTuple):
    params: NetParams  # the pytree every function takes
    models: tuple  # the fitted Model of each unit (what a network file stores beside the params)
    names: tuple  # a name per unit

    @property
    def n(self) -> int:
        return len(self.models)

    @property
    def period(self) -> float:
        """2 pi / the mean target frequency (s)."""
        return float(2 * np.pi / np.mean(np.asarray(self.params.omega)))

    @property
    def dims(self) -> tuple[int, ...]:
        return dims(self.params)


def _matrix(value, n, what):
    m = np.broadcast_to(np.asarray(value, np.float64), (n, n)) if np.ndim(value) == 0 else np.asarray(value, np.float64)
    if m.shape != (n, n) or not np.all(np.isfinite(m)) or np.any(m < 0):
        raise InputError(f"{what} must be a non-negative number or an {n} x {n} matrix of them (rad/s), got shape {m.shape}")
    return m


def _vector(value, n, what, positive=True):
    v = np.broadcast_to(np.asarray(value, np.float64), (n,)) if np.ndim(value) == 0 else np.asarray(value, np.float64)
    if v.shape != (n,) or not np.all(np.isfinite(v)) or (positive and np.any(v <= 0)):
        kind = "positive" if positive else "finite"
        raise InputError(f"{what} must be a {kind} number or {n} of them, got {np.asarray(value).tolist()!r}")
    return v


def couple(models, gait=None, *, names=None, weight=None, omega=None, origin=None, tau=None, tau_gait=None,
           slowest: float = 0.2, units=None, phase="auto") -> Network:
    """A network of the fitted ``models`` (any dimensions), locked to ``gait`` (a preset's name, an N x N bias
    matrix in radians, or None: all in phase). ``weight`` (rad/s, scalar or N x N), ``omega`` (rad/s),
    ``origin`` (rad, each unit's phase 0 on its learned cycle), ``tau`` and ``tau_gait`` (s) override the
    defaults above; ``units`` passes prebuilt :class:`~cpgjax.network.units.Unit` tables (same order), else
    they are built with ``phase`` ("auto", "angle" or "nearest", one for all or one per unit)."""
    models = tuple(models)
    n = len(models)
    if n < 1:
        raise InputError("a network needs at least one unit")
    names = tuple(names) if names is not None else tuple(f"unit{i}" for i in range(n))
    if len(names) != n or len(set(names)) != n:
        raise InputError(f"give {n} distinct unit names, got {list(names)}")
    methods = [phase] * n if isinstance(phase, str) else list(phase)
    if len(methods) != n:
        raise InputError(f"give one phase method or {n}, got {len(methods)}")
    units = tuple(units) if units is not None else tuple(un.make_unit(m, nm, phase=ph)
                                                         for m, nm, ph in zip(models, names, methods))
    nat = np.array([float(u.natural) for u in units])
    w = float(np.mean(nat))
    period = 2 * np.pi / w
    phi = np.zeros((n, n)) if gait is None else gaits.biases(gait, n)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    if not 0 < slowest <= 1:
        raise InputError(f"slowest must be in (0, 1], got {slowest}")
    for what, v in (("tau", tau), ("tau_gait", tau_gait)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise InputError(f"{what} must be a positive number of seconds, got {v}")
    params = NetParams(
        units=units,
        weights=f32(_matrix(w / n if weight is None else weight, n, "weight")),
        biases=f32(phi),
        omega=f32(_vector(w if omega is None else omega, n, "omega")),
        amplitude=f32(np.ones(n)),
        offset=f32(np.zeros(sum(un.dim(u) for u in units))),
        origin=f32(np.mod(_vector(0.0 if origin is None else origin, n, "origin", positive=False), 2 * np.pi)),
        tau=f32(period / 14 if tau is None else tau),
        tau_gait=f32(period / (2 * np.pi) if tau_gait is None else tau_gait),
        slowest=f32(slowest),
        reset_rate=f32(w),
        entrain=Entrain(on=f32(0.0), gain=f32(np.zeros(n)), lead=f32(np.zeros(n)), band=f32(BAND), gamma=f32(GAMMA),
                        dc=f32(DC)),
    )
    return Network(params=params, models=models, names=names)


def init(params: NetParams, theta=None) -> NetState:
    """Every unit on its learned cycle at phase ``theta`` [N] (rad, from its origin; default: the target
    pattern, unit 0 at 0), every filter at its target, the biases at theirs."""
    n = len(params.units)
    if theta is None:
        th = jnp.asarray(params.biases[0], jnp.float32)  # traceable: init runs inside jit and vmap too
    else:
        th = jnp.asarray(_vector(theta, n, "theta", positive=False), jnp.float32)
    x = jnp.concatenate([un.on_cycle(u, th[i] + params.origin[i]) for i, u in enumerate(params.units)])
    still = lambda v: Filter(jnp.asarray(v, jnp.float32), jnp.zeros_like(jnp.asarray(v, jnp.float32)))  # noqa: E731
    w = jnp.mean(params.omega)
    return NetState(x=x, omega=still(params.omega), amplitude=still(params.amplitude), offset=still(params.offset),
                    bias=jnp.asarray(params.biases, jnp.float32), debt=jnp.zeros((n,), jnp.float32),
                    sense=Sense(v=jnp.float32(0), q=jnp.float32(0), dc=jnp.float32(0), omega=jnp.asarray(w, jnp.float32)),
                    t=jnp.float32(0))


def with_gait(params: NetParams, gait) -> NetParams:
    """The same network locking to another pattern (a preset's name or a bias matrix, radians)."""
    return params._replace(biases=jnp.asarray(gaits.biases(gait, len(params.units)), jnp.float32))


def modulate(params: NetParams, *, omega=None, amplitude=None, offset=None) -> NetParams:
    """New targets: ``omega`` [N] rad/s, ``amplitude`` [N] (factor on the learned), ``offset`` [sum D] (demo
    units); scalars broadcast. The state's filters carry the outputs there continuously."""
    n = len(params.units)
    out = params
    if omega is not None:
        out = out._replace(omega=jnp.asarray(_vector(np.asarray(omega), n, "omega"), jnp.float32))
    if amplitude is not None:
        out = out._replace(amplitude=jnp.asarray(_vector(np.asarray(amplitude), n, "amplitude"), jnp.float32))
    if offset is not None:
        d = int(params.offset.shape[0])
        out = out._replace(offset=jnp.asarray(_vector(np.asarray(offset), d, "offset", positive=False), jnp.float32))
    return out
