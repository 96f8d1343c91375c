"""What a network's run shows, measured from its trace (NumPy in, NumPy out): the figures the targets are about.

- :func:`pattern_error`: the largest |theta_j - theta_i - phi_ij| over pairs, per sample;
- :func:`settle_time`: when an error enters a tolerance for good;
- :func:`max_steps`: each unit's largest output step (Euclidean, demo units), and
  :func:`steady_step`: the largest step its steady cycle takes at that dt, over every alignment of
  the samples to the cycle (a sampled steady run sees a step near the peak only at its own alignment);
- :func:`shape_error`: each unit's orbital nRMSE against its own learned cycle (at its amplitude
  and offset): what the coupling does to the shape, apart from the fit's own error;
- :func:`phase_rate`: each unit's phase velocity (rad/s), by central differences of the unwrapped phase.
"""
from __future__ import annotations

import numpy as np

from cpgjax import cycle as cyc
from cpgjax.network import dynamics as dyn
from cpgjax.network.gaits import wrap


def pattern_error(theta, biases) -> np.ndarray:
    """[T] rad: max over pairs i != j of |wrap(theta_j - theta_i - phi_ij)| for theta [T, N], phi [N, N]."""
    th = np.asarray(theta, np.float64)
    d = th[:, None, :] - th[:, :, None] - np.asarray(biases, np.float64)[None]
    return np.abs(wrap(d)).max(axis=(1, 2))


def signal_error(theta, reference, lead=0.0) -> np.ndarray:
    """[T, N] rad: wrap(theta - reference - lead) for theta [T, N] and a reference phase [T]."""
    return wrap(np.asarray(theta, np.float64) - np.asarray(reference, np.float64)[:, None] - np.asarray(lead))


def settle_time(t, err, tol) -> float:
    """The first time after which err <= tol at every later sample (inf if its last sample is over)."""
    t, err = np.asarray(t, np.float64), np.asarray(err, np.float64)
    bad = np.flatnonzero(~(err <= tol))
    if not len(bad):
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return float("inf")
    return float(t[bad[-1] + 1])


def max_steps(params, q) -> np.ndarray:
    """[N] each unit's largest step |q(t + dt) - q(t)| (demo units) over a trace q [T, sum D]."""
    q = np.asarray(q, np.float64)
    return np.array([np.linalg.norm(np.diff(q[:, a:b], axis=0), axis=1).max() for a, b in dyn.bounds(params)])


def steady_step(params, dt: float, omega=None, amplitude=None, fine: int = 8192) -> np.ndarray:
    """[N] the largest |q(t + dt) - q(t)| on each unit's steady cycle (at frequency ``omega`` [N], default the
    target), over ``fine`` alignments: the learned cycle's samples interpolated spectrally (a smooth periodic
    curve), chords over the phase window omega dt."""
    w = np.asarray(params.omega if omega is None else omega, np.float64) * np.ones(len(params.units))
    out = []
    for u, ref, wi in zip(params.units, own_cycles(params, amplitude), w):
        spec = np.fft.rfft(ref, axis=0)
        m = len(ref)
        phase = 2 * np.pi * np.arange(fine) / fine
        k = np.arange(spec.shape[0])
        weight = np.where((k == 0) | ((m % 2 == 0) & (k == m // 2)), 1.0, 2.0)[:, None] / m
        at = lambda ph: np.real(np.exp(1j * np.outer(ph, k)) @ (spec * weight))  # noqa: E731
        out.append(np.linalg.norm(at(phase + wi * dt) - at(phase), axis=1).max())
    return np.array(out)


def own_cycles(params, amplitude=None, offset=None) -> list[np.ndarray]:
    """Each unit's learned cycle in demo units [M, D_i] (at the given amplitude [N] and offset [sum D])."""
    n = len(params.units)
    amp = np.ones(n) if amplitude is None else np.asarray(amplitude, np.float64)
    off = np.zeros(sum(dyn.dims(params))) if offset is None else np.asarray(offset, np.float64)
    out = []
    for u, a, (lo, hi) in zip(params.units, amp, dyn.bounds(params)):
        c, s = np.asarray(u.cpg.center, np.float64), np.asarray(u.cpg.scale, np.float64)
        out.append(c + off[lo:hi] + a * s * np.asarray(u.cycle, np.float64))
    return out


def shape_error(params, q, amplitude=None, offset=None) -> np.ndarray:
    """[N] orbital nRMSE of each unit's outputs q [T, sum D] against its own learned cycle: the RMS of the
    samples' distances to that closed curve over the curve's size (bounding-box diagonal)."""
    q = np.asarray(q, np.float64)
    out = []
    for ref, (a, b) in zip(own_cycles(params, amplitude, offset), dyn.bounds(params)):
        d = cyc.polyline_distance(q[:, a:b], ref)
        out.append(np.sqrt(np.mean(d**2)) / cyc.size(ref))
    return np.array(out)


def phase_rate(t, theta) -> np.ndarray:
    """[T, N] rad/s: d theta / dt by central differences of the unwrapped phases (one-sided at the ends)."""
    th = np.unwrap(np.asarray(theta, np.float64), axis=0)
    return np.gradient(th, np.asarray(t, np.float64), axis=0)


def distance_to_own(params, q, amplitude=None, offset=None) -> np.ndarray:
    """[T, N] each unit's distance to its own learned cycle, as a fraction of the cycle's size."""
    q = np.asarray(q, np.float64)
    cols = []
    for ref, (a, b) in zip(own_cycles(params, amplitude, offset), dyn.bounds(params)):
        cols.append(cyc.polyline_distance(q[:, a:b], ref) / cyc.size(ref))
    return np.stack(cols, axis=1)
