"""A closed cycle in joint space S as a real Fourier series in phase.

    c(phi) = a_0 + sum_k a_k cos(k phi) + b_k sin(k phi),   phi in [0, 2 pi)

``coef`` is [2K+1, D] ordered (a_0, a_1, b_1, ..., a_K, b_K) in the demo's
units. Phase is time-uniform: the demo moves at d phi/dt = 2 pi / period.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Cycle(NamedTuple):
    coef: np.ndarray  # [2K+1, D] Fourier coefficients, demo units
    period: float  # seconds per loop


def n_harmonics(coef) -> int:
    return (np.shape(coef)[0] - 1) // 2


def basis(phase, n_harm: int, deriv: int = 0) -> np.ndarray:
    """Design matrix [..., 2K+1] of the series (or of its deriv-th phase derivative)."""
    phase = np.asarray(phase, float)
    k = np.arange(1, n_harm + 1)
    kp = phase[..., None] * k
    c, s = np.cos(kp), np.sin(kp)
    # d^n/dphi^n cos(k phi) and sin(k phi), by the 4-cycle of derivatives.
    for _ in range(deriv):
        c, s = -k * s, k * c
    const = np.ones(phase.shape + (1,)) if deriv == 0 else np.zeros(phase.shape + (1,))
    inter = np.stack([c, s], axis=-1).reshape(phase.shape + (2 * n_harm,))
    return np.concatenate([const, inter], axis=-1)


def evaluate(cyc: Cycle | np.ndarray, phase, deriv: int = 0) -> np.ndarray:
    coef = cyc.coef if isinstance(cyc, Cycle) else cyc
    return basis(phase, n_harmonics(coef), deriv) @ coef


def sample(cyc: Cycle, n: int = 512, deriv: int = 0) -> np.ndarray:
    return evaluate(cyc, 2 * np.pi * np.arange(n) / n, deriv)


def size(cyc: Cycle | np.ndarray) -> float:
    """The cycle's size: the diagonal of its bounding box (demo units)."""
    pts = sample(cyc) if isinstance(cyc, Cycle) else np.asarray(cyc)
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def fit_fourier(phase, values, max_harmonics: int = 40):
    """Least-squares Fourier fit, number of harmonics chosen by generalised
    cross-validation (GCV = n RSS / (n - p)^2). Returns (coef, rms residual)."""
    phase = np.asarray(phase, float)
    values = np.asarray(values, float)
    n = len(phase)
    kmax = int(max(1, min(max_harmonics, (n - 2) // 6)))
    full = basis(phase, kmax)
    best = None
    for k in range(1, kmax + 1):
        a = full[:, : 2 * k + 1]
        coef, *_ = np.linalg.lstsq(a, values, rcond=None)
        rss = float(np.sum((a @ coef - values) ** 2))
        p = 2 * k + 1
        if n - p <= 0:
            break
        gcv = n * rss / (n - p) ** 2
        if best is None or gcv < best[0]:
            best = (gcv, coef, rss)
    _, coef, rss = best
    return coef, float(np.sqrt(rss / (n * values.shape[1])))


def _segment_distance(p: np.ndarray, a: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """Distance of points p [..., D] to the segments a + t ab, t in [0, 1] (broadcast)."""
    ap = p - a
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-30), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def polyline_distance(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """Distance of each point [N, D] to the closed polyline ``curve`` [M, D].

    Exact, but only segments that can be the nearest are measured: every point of a segment is within
    half its length of one of its ends, so a segment whose nearer end is farther than the nearest
    vertex plus half its length (with a margin for rounding) cannot hold the minimum."""
    points = np.asarray(points, float)
    a = np.asarray(curve, float)
    ab = np.roll(a, -1, axis=0) - a
    half = 0.5 * np.linalg.norm(ab, axis=1)
    aa = np.sum(a * a, 1)
    out = np.empty(len(points))
    for i0 in range(0, len(points), 256):
        p = points[i0 : i0 + 256]
        v = np.sqrt(np.maximum(np.sum(p * p, 1)[:, None] + aa[None] - 2.0 * p @ a.T, 0.0))  # vertex distances
        ends = np.minimum(v, np.roll(v, -1, axis=1))
        bound = v.min(1, keepdims=True)
        slack = 1e-6 * (1.0 + bound + half.max())
        pi, si = np.nonzero(ends - half[None] <= bound + slack)
        d = np.full(len(p), np.inf)
        np.minimum.at(d, pi, _segment_distance(p[pi], a[si], ab[si]))
        out[i0 : i0 + 256] = d
    return out


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Hausdorff distance between two closed polylines [N, D] and [M, D] (vertices to the other's segments, both ways)."""
    return float(max(polyline_distance(a, b).max(), polyline_distance(b, a).max()))
