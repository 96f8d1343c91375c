"""Gaits: the phase patterns a network locks to, as bias matrices.

The network's bias ``phi[i, j]`` is the phase unit j leads unit i by once locked,
theta_j - theta_i (radians), the convention of Righetti and Ijspeert's coupling
d theta_i/dt = omega_i + sum_j w_ij sin(theta_j - theta_i - phi_ij). A gait is written here
as each unit's *lag* L_i: the fraction of a cycle by which unit i follows unit 0, so
theta_i = theta_0 - 2 pi L_i and phi_ij = 2 pi (L_i - L_j).

Four legs are ordered as the Laikago columns: FR, FL, RR, RL (front right, front left,
rear right, rear left). The lags are footfall timings (Hildebrand's gait diagrams):

- walk: lateral-sequence walk, each hind foot followed by the fore foot on its side
  (LH, LF, RH, RF a quarter cycle apart);
- trot: diagonal pairs together (FR with RL, FL with RR), half a cycle apart;
- pace: lateral pairs together (FR with RR, FL with RL);
- bound: front pair together, hind pair half a cycle later;
- gallop: transverse gallop, the hind pair then the fore pair, each pair's feet 0.1 apart.

Two units: inphase (0, 0), antiphase (0, 0.5).

A bias matrix locks exactly only where it is *consistent*: phi_ij = psi_j - psi_i (mod 2 pi)
for some unit phases psi, i.e. the differences add up around every loop. :func:`biases`
takes any N x N matrix and refuses in one line one that is not antisymmetric and consistent.
"""
from __future__ import annotations

import numpy as np

from cpgjax.errors import InputError

LEGS = ("fr", "fl", "rr", "rl")

LAGS = {  # fraction of a cycle each unit follows unit 0 by
    "inphase": (0.0, 0.0),
    "antiphase": (0.0, 0.5),
    "walk": (0.0, 0.5, 0.75, 0.25),
    "trot": (0.0, 0.5, 0.5, 0.0),
    "pace": (0.0, 0.5, 0.0, 0.5),
    "bound": (0.0, 0.0, 0.5, 0.5),
    "gallop": (0.0, 0.9, 0.5, 0.4),
}

CONSISTENT_TOL = 1e-4  # rad: float32 round-off of biases written in degrees and converted back


def names(n: int) -> tuple[str, ...]:
    """The presets for n units."""
    return tuple(k for k, v in LAGS.items() if len(v) == n)


def from_lags(lags) -> np.ndarray:
    """phi [N, N] (rad) from lags L [N] (fractions of a cycle): phi_ij = 2 pi (L_i - L_j), wrapped to (-pi, pi]."""
    lag = np.asarray(lags, np.float64)
    return wrap(2 * np.pi * (lag[:, None] - lag[None, :]))


def wrap(a):
    """Angles to [-pi, pi], odd-symmetric (wrap(-a) == -wrap(a) exactly: an antisymmetric matrix stays antisymmetric)."""
    a = np.asarray(a, np.float64)
    return a - 2 * np.pi * np.rint(a / (2 * np.pi))


def preset(name: str, n: int) -> np.ndarray:
    """The bias matrix of a preset gait for n units."""
    if name not in LAGS:
        raise InputError(f"unknown gait {name!r}; use one of {', '.join(LAGS)} or give an N x N bias matrix in radians")
    if len(LAGS[name]) != n:
        fits = names(n)
        raise InputError(f"gait {name!r} is for {len(LAGS[name])} units, the network has {n}; "
                         + (f"use one of {', '.join(fits)}" if fits else "give an N x N bias matrix in radians"))
    return from_lags(LAGS[name])


def lags(phi) -> np.ndarray:
    """The lags L [N] (fractions of a cycle, unit 0 at 0) of a consistent bias matrix."""
    phi = np.asarray(phi, np.float64)
    return np.mod(-phi[0] / (2 * np.pi), 1.0)


def inconsistency(phi) -> float:
    """Largest |phi_ij - (psi_j - psi_i)| (rad, wrapped) for psi = phi[0]: 0 for a lockable pattern."""
    phi = np.asarray(phi, np.float64)
    psi = phi[0]
    return float(np.abs(wrap(phi - (psi[None, :] - psi[:, None]))).max())


def biases(spec, n: int) -> np.ndarray:
    """A bias matrix [n, n] (rad) from a preset's name or any matrix, checked: finite, antisymmetric, consistent."""
    if isinstance(spec, str):
        return preset(spec, n)
    phi = np.asarray(spec, np.float64)
    if phi.shape != (n, n):
        raise InputError(f"the bias matrix has shape {phi.shape}; the network of {n} units needs {n} x {n} (radians)")
    if not np.all(np.isfinite(phi)):
        raise InputError("the bias matrix has NaN or inf entries; give finite phases in radians")
    if np.abs(wrap(phi + phi.T)).max() > CONSISTENT_TOL or np.abs(wrap(np.diag(phi))).max() > CONSISTENT_TOL:
        raise InputError("the bias matrix is not antisymmetric (phi[j, i] must be -phi[i, j], the diagonal 0): "
                         "phi[i, j] is the phase unit j leads unit i by")
    bad = inconsistency(phi)
    if bad > CONSISTENT_TOL:
        raise InputError(f"the bias matrix's phase differences do not add up around a loop (off by {np.degrees(bad):.3g} deg): "
                         "no phase pattern satisfies it, so the network could not lock; give phi[i, j] = psi[j] - psi[i]")
    return wrap(phi)
