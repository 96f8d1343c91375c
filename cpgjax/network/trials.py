"""The feedback trials of the entrainment experiment, one function each: a run, its trace and its figures.

- :func:`entrain_run`: the network entrained to a signal at ``ratio`` x its frequency, a sinusoid
  or the FR hip's own stride (harmonics, an offset); the phase error is against the signal's
  fundamental, whose phase is known in closed form;
- :func:`reset_run`: an event asks FR to jump ahead by ``cfg.reset``; the whole pattern pays it;
- :func:`hold_run`: a hand grips FR (and drags it ``away`` x its size off its cycle, straight out
  from the cycle's centre, over a tenth of a period), holds it, and lets go.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cycle as cyc
from cpgjax.network import analysis, feedback, measure
from cpgjax.network import dynamics as dyn
from cpgjax.network.gaits import wrap
from cpgjax.orbit import as_f32

LOCK_TOL, RESET_TOL = np.radians(5.0), np.radians(2.0)
RESUME_TOL = 0.01  # back on its own cycle: within 1 % of its size


class Trial(NamedTuple):
    figures: dict  # JSON-able
    t: np.ndarray  # [T] s, from the trial's start
    curves: dict  # name -> [T] or [T, k] arrays for the figure


def _signal(kind: str, leg_fit, w_e: float, t):
    """(signal values at t, the fundamental's phase at t)."""
    if kind == "sine":
        return np.cos(w_e * t), w_e * t
    coef = leg_fit.cycle_fit.cycle.coef[:, 0]  # the FR hip's stride, rad, as a Fourier series in its phase
    phase = w_e * t
    values = cyc.evaluate(coef[:, None], phase)[:, 0]
    return values, phase - np.arctan2(coef[2], coef[1])  # a1 cos + b1 sin = A cos(phase - atan2(b1, a1))


def entrain_run(net, state, ratio: float, kind: str, leg_fit, cfg) -> Trial:
    p = feedback.entrain(net.params)
    T = net.period
    w_e = ratio * 2 * np.pi / T
    dt = T / cfg.steps_per_period
    n = int(np.ceil(cfg.periods * 2 * np.pi / w_e / dt))
    mid = float(state.t) + dt * (np.arange(n) + 0.5)
    values, _ = _signal(kind, leg_fit, w_e, mid)
    first, _ = _signal(kind, leg_fit, w_e, np.array([float(state.t)]))
    _, tr = analysis.run(p, feedback.listen(p, state, first[0]), n, dt, values)
    _, ref = _signal(kind, leg_fit, w_e, tr.t)
    err = np.abs(measure.signal_error(tr.theta, ref, np.asarray(p.entrain.lead))).max(axis=1)
    T_e = 2 * np.pi / w_e
    t = tr.t - tr.t[0]
    tail = t >= t[-1] - 2 * T_e
    figures = {"kind": kind, "ratio": ratio, "lock_periods": measure.settle_time(t, err, LOCK_TOL) / T_e,
               "steady_error_deg": float(np.degrees(err[tail].max())),
               "frequency_error": float(np.abs(tr.omega[tail, 0] / w_e - 1).max())}
    return Trial(figures, t, {"error_deg": np.degrees(err), "omega_ratio": tr.omega[:, 0] / w_e, "T_e": T_e})


def reset_run(net, state, cfg) -> Trial:
    p = net.params
    T, dt = net.period, net.period / cfg.steps_per_period
    n = int(3 * cfg.steps_per_period)
    th0 = np.asarray(dyn.phases(p, state.x), np.float64)
    _, free = analysis.run(p, state, n, dt)
    _, tr = analysis.run(p, feedback.reset_phase(p, state, 0, th0[0] + cfg.reset), n, dt)
    shift = wrap(tr.theta[:, 0] - free.theta[:, 0])
    t = tr.t - tr.t[0]
    steady = measure.steady_step(p, dt)
    figures = {"jump_deg": float(np.degrees(cfg.reset)),
               "done_periods": measure.settle_time(t, np.abs(shift - cfg.reset), RESET_TOL) / T,
               "pattern_error_deg": float(np.degrees(measure.pattern_error(tr.theta, p.biases).max())),
               "largest_step_ratio": float((measure.max_steps(p, tr.q) / steady).max())}
    return Trial(figures, t, {"shift_deg": np.degrees(shift), "q": tr.q})


def _hand(net, state, cfg, away, n_grab, n_drag, n_release, n):
    """The hand's path [n, sum D] and grip [n, sum D]: FR gripped from n_grab to n_release, dragged out first."""
    p = net.params
    a, b = dyn.bounds(p)[0]
    _, free = analysis.run(p, state, n_grab, net.period / cfg.steps_per_period)
    grab = free.q[-1, a:b]
    own = measure.own_cycles(p)[0]
    out = grab - own.mean(axis=0)
    size = cyc.size(own)
    target = grab + away * size * out / np.linalg.norm(out)
    hand = np.zeros((n, sum(net.dims)))
    ramp = np.clip((np.arange(n) - n_grab) / max(n_drag, 1), 0.0, 1.0)[:, None]
    hand[:, a:b] = grab + ramp * (target - grab)
    grip = np.zeros((n, sum(net.dims)), bool)
    grip[n_grab:n_release, a:b] = True
    return hand, grip


@jax.jit
def _hand_loop(params, state, hand, grip, dt):
    return feedback.hand_rollout(params, state, hand, grip, dt)


def hold_run(net, state, cfg, away: float) -> Trial:
    p = as_f32(net.params)
    T, spp = net.period, cfg.steps_per_period
    dt = T / spp
    n_grab, n_drag = int(0.25 * spp), int(0.1 * spp) if away > 0 else 0
    n_release = n_grab + int(cfg.held * spp)
    n = n_release + 2 * spp
    hand, grip = _hand(net, state, cfg, away, n_grab, n_drag, n_release, n)
    last, tr = _hand_loop(p, state, jnp.asarray(hand, jnp.float32), jnp.asarray(grip), jnp.float32(dt))
    q, theta = np.asarray(tr.q, np.float64), np.asarray(tr.theta, np.float64)
    t = np.arange(n + 1) * dt
    dist = measure.distance_to_own(p, q)[:, 0]
    err = measure.pattern_error(theta, p.biases)
    after = slice(n_release + 1, None)
    a, b = dyn.bounds(p)[0]
    steady = measure.steady_step(p, dt)
    figures = {"away": away, "held_periods": cfg.held,
               "resume_periods": measure.settle_time(t[after] - t[n_release], dist[after], RESUME_TOL) / T,
               "pattern_periods": measure.settle_time(t[after] - t[n_release], err[after], LOCK_TOL) / T,
               "largest_step_ratio": float((measure.max_steps(p, q) / steady).max()),
               "release_step_ratio": float(np.linalg.norm(np.diff(q[n_release:n_release + 2, a:b], axis=0)) / steady[0])}
    return Trial(figures, t, {"q": q, "hand": hand, "grip": grip[:, 0], "distance": dist, "release": t[n_release]})

