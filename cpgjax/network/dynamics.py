"""A network of learned CPGs coupled in phase: params and state pytrees, one field, one step, rollouts.

Unit i (any dimension) has state x_i (normalised) and phase theta_i (:mod:`.units`). The network moves it by

    dx_i/dt = s_i g_i(x_i),   s_i = clip(r_i / Omega_i, slowest * w_i / Omega_i, cap_i(x_i) * w_i / Omega_i)
    r_i     = w_i + sum_j W_ij sin(theta_j - theta_i - b_ij) + K_i sin(theta_F + lead_i - theta_i) + rate * debt_i

so on its cycle d theta_i / dt = r_i: the Kuramoto/Righetti phase equation, with w_i the unit's
frequency, W the weights, b the biases, the last two terms entrainment and phase reset
(:mod:`.feedback`). Coupling only rescales time, so each unit keeps its learned orbits; the clip
keeps every unit moving forward (``slowest``) and never faster than its steady cycle (``cap``).

Everything a user changes online goes through the state, so outputs stay continuous:

- w (frequency), a (amplitude) and o (offset) follow their targets in ``NetParams`` through a
  critically damped second-order filter of time constant ``tau``: value and rate continuous, a
  step settles to 2 % in 5.83 tau;
- the biases b follow ``NetParams.biases`` at rate 1 / ``tau_gait`` along a consistent path
  (:func:`bias_rate`), so a gait change never parks the network on the saddle of an exact
  half-cycle swap.

The output of unit i is q_i = center_i + o_i + a_i scale_i x_i (demo units).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import solvers
from cpgjax.network import units as un

MARGIN = 0.01  # speed-ups stop this fraction under the steady cycle's peak speed (see coupled_field)


class Entrain(NamedTuple):
    """How the network follows an external periodic signal (see :mod:`cpgjax.network.feedback`)."""

    on: jax.Array  # [] 1: every unit's frequency is the estimator's, 0: the signal is ignored
    gain: jax.Array  # [N] rad/s: pull of each unit's phase toward the signal's (0: none)
    lead: jax.Array  # [N] rad: the phase each unit keeps ahead of the signal's fundamental
    band: jax.Array  # [] the estimator's damping k (its band is k * omega wide)
    gamma: jax.Array  # [] frequency-locking gain (normalised: rates in units of omega)
    dc: jax.Array  # [] offset-tracking gain (normalised)


class NetParams(NamedTuple):
    units: tuple  # (Unit, ...) one per CPG, each any dimension
    weights: jax.Array  # [N, N] rad/s: W_ij, how hard unit j pulls unit i's phase (diagonal unused)
    biases: jax.Array  # [N, N] rad: target phi_ij, the lead theta_j - theta_i the network locks to
    omega: jax.Array  # [N] rad/s: target frequency of each unit
    amplitude: jax.Array  # [N] target amplitude, a factor on the learned one
    offset: jax.Array  # [sum D] target offset of each joint, demo units
    origin: jax.Array  # [N] rad: where each unit's phase 0 lies on its learned cycle
    tau: jax.Array  # [] s: time constant of the modulation filters
    tau_gait: jax.Array  # [] s: time constant of a bias change
    slowest: jax.Array  # [] least speed factor, a fraction of the steady speed (> 0: a unit never stops)
    reset_rate: jax.Array  # [] 1/s: how fast a phase reset's debt is paid
    entrain: Entrain


class Filter(NamedTuple):
    value: jax.Array  # the filtered quantity, shape of its target
    rate: jax.Array  # its time derivative


class Sense(NamedTuple):
    """The entrainment estimator: an adaptive resonator on the signal (a second-order generalised integrator)."""

    v: jax.Array  # [] in-phase estimate of the signal's fundamental
    q: jax.Array  # [] its quadrature (a quarter period behind)
    dc: jax.Array  # [] the signal's offset
    omega: jax.Array  # [] rad/s: its frequency estimate


class NetState(NamedTuple):
    x: jax.Array  # [sum D] every unit's state, normalised, units concatenated in order
    omega: Filter  # [N] frequency w, rad/s
    amplitude: Filter  # [N] amplitude a
    offset: Filter  # [sum D] offset o, demo units
    bias: jax.Array  # [N, N] rad: the biases the coupling uses now
    debt: jax.Array  # [N] rad: phase still to make up after a phase reset
    sense: Sense
    t: jax.Array  # [] s


def dims(params: NetParams) -> tuple[int, ...]:
    return tuple(un.dim(u) for u in params.units)


def bounds(params: NetParams) -> list[tuple[int, int]]:
    """[(start, stop)] of each unit's slice of a concatenated vector (static)."""
    edges = np.concatenate([[0], np.cumsum(dims(params))])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def split(params: NetParams, v):
    """Per-unit pieces [D_i] of a concatenated vector [sum D] (the last axis)."""
    return [v[..., a:b] for a, b in bounds(params)]


def joint_unit(params: NetParams) -> np.ndarray:
    """[sum D] the unit each joint belongs to (static)."""
    return np.repeat(np.arange(len(params.units)), dims(params))


def center(params: NetParams):
    return jnp.concatenate([u.cpg.center for u in params.units])


def scale(params: NetParams):
    return jnp.concatenate([u.cpg.scale for u in params.units])


def natural(params: NetParams):
    """[N] Omega_i, each unit's learned angular frequency (rad/s)."""
    return jnp.stack([u.natural for u in params.units])


def output(params: NetParams, state: NetState):
    """q [sum D] (demo units): center + o + a * scale * x."""
    a = state.amplitude.value[joint_unit(params)]
    return center(params) + state.offset.value + a * scale(params) * state.x


def to_state_x(params: NetParams, state: NetState, q):
    """The normalised x whose output (at the state's amplitude and offset) is q."""
    a = state.amplitude.value[joint_unit(params)]
    return (q - center(params) - state.offset.value) / (a * scale(params))


def phases(params: NetParams, x):
    """theta [N] of every unit (rad, [0, 2 pi)), each measured from its origin."""
    th = jnp.stack([un.phase(u, xi) for u, xi in zip(params.units, split(params, x))])
    return jnp.mod(th - params.origin, 2 * jnp.pi)


def coupling(weights, bias, theta):
    """[N] sum_j W_ij sin(theta_j - theta_i - b_ij) (rad/s); the diagonal takes no part."""
    n = theta.shape[0]
    d = theta[None, :] - theta[:, None] - bias
    return jnp.sum(weights * (1 - jnp.eye(n, dtype=weights.dtype)) * jnp.sin(d), axis=1)


def coupled_field(params: NetParams, x, omega, bias, extra=None, paid=None):
    """(dx/dt [sum D], theta [N], s [N], achieved [N]) at x for frequencies omega [N] and biases b.

    ``extra(theta)`` adds phase rates [N] (rad/s) that depend on the phases (entrainment); ``paid`` [N]
    (rad/s) is a phase reset's rate, of which ``achieved`` is what the speed limits let through: every
    unit pays the same fraction of its rate (the least any can), so equal debts keep the pattern."""
    gs, th = zip(*(un.field_and_phase(u, xi) for u, xi in zip(params.units, split(params, x))))
    theta = jnp.mod(jnp.stack(th) - params.origin, 2 * jnp.pi)
    rate = omega + coupling(params.weights, bias, theta) + (0.0 if extra is None else extra(theta))
    nat = natural(params)
    ratio = omega / nat
    lo = params.slowest * ratio
    cap = jnp.stack([un.speed_cap(u, g) for u, g in zip(params.units, gs)])
    # The steady speed is always allowed where it is under the peak (cap >= 1: the cycle itself is untouched);
    # a speed-up stops MARGIN under the peak, so a step at the limit stays under the steady cycle's largest
    # step as sampled (a step averages the speed near the peak: lower than it by ~(w dt)^2 / 24 x its curvature).
    hi = ratio * jnp.maximum(jnp.minimum(cap, 1.0), (1.0 - MARGIN) * cap)
    clip = lambda r: jnp.minimum(jnp.maximum(r / nat, lo), hi)  # noqa: E731 - the cap wins over the floor
    if paid is None:
        s = clip(rate)
        return jnp.concatenate([si * g for si, g in zip(s, gs)]), theta, s, jnp.zeros_like(s)
    free = clip(rate)
    owing = jnp.abs(paid) > 0
    frac = jnp.where(owing, (clip(rate + paid) - free) * nat / jnp.where(owing, paid, 1.0), 1.0)
    share = jnp.clip(jnp.min(frac), 0.0, 1.0)
    s = clip(rate + share * paid)
    achieved = (s - free) * nat
    return jnp.concatenate([si * g for si, g in zip(s, gs)]), theta, s, achieved


def filter_rate(f: Filter, target, tau) -> Filter:
    """d/dt of a critically damped second-order filter: v'' = (target - v) / tau^2 - 2 v' / tau."""
    return Filter(f.rate, (target - f.value) / tau**2 - 2.0 * f.rate / tau)


def wrap(a):
    """Angles to [-pi, pi], odd-symmetric: rint rounds half to even either side, so wrap(-a) == -wrap(a)."""
    return a - 2 * jnp.pi * jnp.rint(a / (2 * jnp.pi))


def bias_rate(bias, target, tau_gait):
    """d b/dt toward the target along a consistent path: each unit's share d_j = wrap(phi_0j - b_0j), so the
    change d_j - d_i keeps a consistent pattern consistent (an exact half-cycle swap of two units would
    otherwise be a tie the elementwise wrap breaks both ways); any inconsistent rest moves elementwise."""
    delta = wrap(target - bias)
    d = delta[0]
    path = d[None, :] - d[:, None]
    return (path + wrap(delta - path)) / tau_gait


def sense_rate(ent: Entrain, sense: Sense, signal):
    """The estimator (SOGI-FLL): v' = w (k e - q), q' = w v, dc' = k_dc w e, w' = -gamma w^2 k e q / (v^2 + q^2),
    e = signal - v - dc. A linear resonator tuned to w: a sinusoid at w drives v, q to A cos, A sin with no
    ripple, so its phase atan2(q, v) is the signal's; the w update is the resonator's frequency-locking loop,
    normalised by the fundamental's power so its rate is the same at any amplitude."""
    w = sense.omega
    e = signal - sense.v - sense.dc
    n2 = sense.v**2 + sense.q**2 + 1e-12
    dw = -ent.gamma * w * w * ent.band * e * sense.q / n2
    return Sense(w * (ent.band * e - sense.q), w * sense.v, ent.dc * w * e, dw * ent.on)


def state_rate(params: NetParams, state: NetState, signal=0.0) -> NetState:
    """d state / dt (a NetState of rates)."""
    ent = params.entrain
    omega = jnp.where(ent.on > 0, state.sense.omega, state.omega.value)
    theta_f = jnp.arctan2(state.sense.q, state.sense.v)

    def extra(theta):
        return ent.on * ent.gain * jnp.sin(theta_f + ent.lead - theta)

    dx, _, _, achieved = coupled_field(params, state.x, omega, state.bias, extra, params.reset_rate * state.debt)
    return NetState(
        x=dx,
        omega=filter_rate(state.omega, params.omega, params.tau),
        amplitude=filter_rate(state.amplitude, params.amplitude, params.tau),
        offset=filter_rate(state.offset, params.offset, params.tau),
        bias=bias_rate(state.bias, params.biases, params.tau_gait),
        debt=-achieved,
        sense=sense_rate(ent, state.sense, signal),
        t=jnp.ones_like(state.t),
    )


def step(params: NetParams, state: NetState, dt, signal=0.0) -> NetState:
    """One RK4 step of dt seconds (``cpgjax.solvers``). ``signal``: the external signal at the step's middle
    (entrainment), held over it."""
    return solvers.rk4(lambda s: state_rate(params, s, signal), state, dt)


class Trace(NamedTuple):
    t: jax.Array  # [n + 1] s
    q: jax.Array  # [n + 1, sum D] outputs, demo units
    theta: jax.Array  # [n + 1, N] phases, rad
    omega: jax.Array  # [n + 1, N] the frequency each unit runs at, rad/s (the estimator's where entrained)


def observe(params: NetParams, state: NetState):
    omega = jnp.where(params.entrain.on > 0, state.sense.omega, state.omega.value)
    return state.t, output(params, state), phases(params, state.x), jnp.broadcast_to(omega, state.omega.value.shape)


def rollout(params: NetParams, state: NetState, n: int, dt, signal=None) -> tuple[NetState, Trace]:
    """n steps from ``state``: (final state, Trace of n + 1 rows, row 0 the start). ``signal`` [n] or None."""
    sig = jnp.zeros((n,), jnp.float32) if signal is None else jnp.asarray(signal, jnp.float32)

    def body(s, f):
        s1 = step(params, s, dt, f)
        return s1, observe(params, s1)

    last, rows = jax.lax.scan(body, state, sig, length=n)
    first = observe(params, state)
    trace = Trace(*(jnp.concatenate([a[None], b]) for a, b in zip(first, rows)))
    return last, trace


def steady_field(params: NetParams, q):
    """dq/dt [sum D] of the network at its targets (frequency, amplitude, offset, biases; no signal, no reset):
    the autonomous field a basin sweep rolls out (``field(params, q)``, as :func:`cpgjax.cpg.vector_field`)."""
    a = params.amplitude[joint_unit(params)] * scale(params)
    x = (q - center(params) - params.offset) / a
    dx = coupled_field(params, x, params.omega, params.biases)[0]
    return a * dx
