"""Van der Pol oscillator.

    x' = y
    y' = mu*(1 - x^2)*y - x

Its one stable limit cycle has no closed form: it is integrated once per mu
(RK4, NumPy), its period found from successive upward crossings of y = 0 at
x > 0, and it is stored as a Fourier series in time-uniform phase (phase 0 at
the maximum of x). mu = 1 gives a period of about 6.6633.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from cpgjax import solvers
from cpgjax.oscillators.base import Oscillator, eval_fourier_table, field_from_planar, fourier_table


class VanDerPolParams(NamedTuple):
    mu: float  # nonlinearity (damping) strength


def init(mu: float = 1.0) -> VanDerPolParams:
    return VanDerPolParams(mu=float(mu))


def planar(params: VanDerPolParams, x, y):
    return y, params.mu * (1.0 - x * x) * y - x


vector_field = field_from_planar(planar)


@functools.lru_cache(maxsize=16)
def _limit_cycle(mu: float, n_samples: int = 1024):
    params = VanDerPolParams(mu=mu)
    dt = 4e-3  # RK4 error per unit time ~1e-9 at this step: far below any use of the cycle
    s = np.array([2.0, 0.0])

    def rk4(s):
        return solvers.rk4(lambda s: np.array(planar(params, s[0], s[1])), s, dt)

    # Settle onto the cycle (it attracts at a rate ~mu per unit time; 20 units is ample for mu >= 0.5).
    for _ in range(int(20.0 / max(min(mu, 1.0), 0.5) / dt)):
        s = rk4(s)
    # Record until three crossings of the section x' = y = 0 from above with x > 0 (max of x).
    ts, xs, crossings = [0.0], [s.copy()], []
    t = 0.0
    while len(crossings) < 3:
        s_new = rk4(s)
        t += dt
        if s[1] > 0.0 >= s_new[1] and s[0] > 0:
            frac = s[1] / (s[1] - s_new[1])
            crossings.append(t - dt + frac * dt)
        s = s_new
        ts.append(t)
        xs.append(s.copy())
    ts, xs = np.array(ts), np.array(xs)
    t0, t1 = crossings[1], crossings[2]
    per = t1 - t0
    grid = t0 + per * np.arange(n_samples) / n_samples
    samples = np.stack([np.interp(grid, ts, xs[:, i]) for i in range(2)], axis=-1)
    return per, fourier_table(samples), n_samples


def cycle(params: VanDerPolParams, phase):
    _, coef, n = _limit_cycle(float(params.mu))
    return eval_fourier_table(coef, n, phase)


def period(params: VanDerPolParams) -> float:
    return float(_limit_cycle(float(params.mu))[0])


OSCILLATOR = Oscillator(name="vanderpol", init=init, vector_field=vector_field, cycle=cycle, period=period, planar=planar)
