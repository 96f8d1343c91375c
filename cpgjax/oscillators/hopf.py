"""Hopf oscillator, seed eq. (9) with its mu and omega as parameters.

    x' = -omega*y + x*(mu - (x^2 + y^2))
    y' =  omega*x + y*(mu - (x^2 + y^2))

One stable limit cycle: the circle of radius sqrt(mu), period 2*pi/omega
(mu = omega = 1 is eq. 9 exactly).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax.oscillators.base import Oscillator, field_from_planar


class HopfParams(NamedTuple):
    mu: float  # squared radius of the limit cycle
    omega: float  # angular frequency, rad per unit B-time


def init(mu: float = 1.0, omega: float = 1.0) -> HopfParams:
    return HopfParams(mu=float(mu), omega=float(omega))


def planar(params: HopfParams, x, y):
    g = params.mu - (x * x + y * y)
    return -params.omega * y + x * g, params.omega * x + y * g


vector_field = field_from_planar(planar)


def cycle(params: HopfParams, phase):
    r = np.sqrt(params.mu)
    phase = np.asarray(phase, float)
    return np.stack([r * np.cos(phase), r * np.sin(phase)], axis=-1)


def period(params: HopfParams) -> float:
    return float(2.0 * np.pi / params.omega)


OSCILLATOR = Oscillator(name="hopf", init=init, vector_field=vector_field, cycle=cycle, period=period, planar=planar)
