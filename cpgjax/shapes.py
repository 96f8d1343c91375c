"""Closed paths for experiments and tests, and synthetic demonstrations.

Each shape is a function phase [K] -> points [K, D] (one loop, time-uniform
phase). ``make_demo`` turns a shape into what a recording looks like: several
loops, a start off the cycle that settles in, loop-to-loop variation and
sensor noise.
"""
from __future__ import annotations

import numpy as np

from cpgjax.errors import InputError


def ellipse(phase):
    return np.stack([1.0 * np.cos(phase), 0.6 * np.sin(phase)], -1)


def bean(phase):
    """Smooth and non-convex: a kidney bean (the seed's Fig. 5 free shapes are of this kind)."""
    r = 1.0 + 0.18 * np.cos(2 * phase) + 0.22 * np.sin(phase) ** 3
    return np.stack([r * np.cos(phase), 0.75 * r * np.sin(phase) - 0.25 * np.cos(2 * phase) * 0.5], -1)


def _rounded_heart_coef(k_keep: int = 7, n: int = 2048):
    # The classic heart (x = 16 sin^3 t, y = 13 cos t - 5 cos 2t - 2 cos 3t - cos 4t) has a cusp and a
    # notch; resampled at uniform arc length and low-passed in that parametrisation, both get rounded.
    t = 2 * np.pi * np.arange(n) / n
    x = 16 * np.sin(t) ** 3
    y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
    pts = np.stack([x, y], -1) / 16.0
    seg = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    su = np.linspace(0, s[-1], n, endpoint=False)
    closed = np.vstack([pts, pts[:1]])
    pts = np.stack([np.interp(su, s, closed[:, i]) for i in range(2)], -1)
    f = np.fft.rfft(pts, axis=0)
    k = np.arange(f.shape[0])
    f *= np.exp(-0.5 * (k / k_keep) ** 2)[:, None]
    return f / n


_HEART = _rounded_heart_coef()


def heart(phase):
    """The seed's Fig. 8 heart with its cusp and notch rounded (non-convex), drawn at near-uniform speed."""
    phase = np.asarray(phase, float)
    k = np.arange(_HEART.shape[0])
    w = np.where(k == 0, 1.0, 2.0)
    e = np.exp(1j * np.outer(phase.ravel(), k))
    return np.real(e @ (_HEART * w[:, None])).reshape(phase.shape + (2,))


def trefoil3d(phase):
    """A 3-D joint-space cycle (a trefoil knot: closed, never crossing itself in 3-D)."""
    return 0.35 * np.stack([np.sin(phase) + 2 * np.sin(2 * phase), np.cos(phase) - 2 * np.cos(2 * phase), -np.sin(3 * phase)], -1)


def limbs4d(phase):
    """A 4-D cycle: two limbs, the second a phase-shifted, rescaled echo of the first."""
    a = ellipse(phase)
    b = bean(phase + 1.2)
    return np.concatenate([a, 0.7 * b], -1)


# -- shapes with the corners people draw and record (sharp turns, cusps, a zero-speed tip, a narrow waist) --

def superellipse(phase, n: float = 100.0):
    """A rounded square |x|^n + |y|^n = 1: four tight corners (curvature radius ~0.5 % of the size at n = 100)."""
    c, s = np.cos(phase), np.sin(phase)
    r = (np.abs(c) ** n + np.abs(s) ** n) ** (-1.0 / n)  # polar form: drawn at a moderate, varying speed
    return np.stack([r * c, r * s], -1)


def teardrop(phase, m: float = 3.0):
    """x = cos t, y = sin t |sin(t/2)|^m: a pointed tip at (1, 0) where the motion stops dead (zero speed)."""
    phase = np.asarray(phase, float)
    return np.stack([np.cos(phase), np.sin(phase) * np.abs(np.sin(phase / 2)) ** m], -1)


def heart_cusps(phase):
    """The classic heart with both its cusps kept: the notch and the tip, each a zero-speed point."""
    phase = np.asarray(phase, float)
    x = 16 * np.sin(phase) ** 3
    y = 13 * np.cos(phase) - 5 * np.cos(2 * phase) - 2 * np.cos(3 * phase) - np.cos(4 * phase)
    return np.stack([x, y], -1) / 16.0


def star(phase, points: int = 5, depth: float = 0.5):
    """A star with pointed tips (true corners: zero curvature radius) and round inner bends."""
    phase = np.asarray(phase, float)
    r = 1.0 - depth * (1.0 - (1.0 - np.abs(np.sin(points * phase / 2))) ** 2)
    return np.stack([r * np.cos(phase), r * np.sin(phase)], -1)


def waist(phase, gap: float = 0.06):
    """Two lobes joined by a narrow waist: the two sides of the neck stay ``gap`` of the size apart."""
    phase = np.asarray(phase, float)
    # The size (bounding-box diagonal) is sqrt(2^2 + 1.2^2) ~ 2.33; the neck's full width is 2 * 0.6 * w.
    w = gap * np.hypot(2.0, 1.2) / 1.2
    return np.stack([np.cos(phase), 0.6 * np.sin(phase) * (w + (1 - w) * np.cos(phase) ** 2) / 1.0], -1)


def gait(phase):
    """A hip-knee loop shaped like human walking (degrees): hip flexion swings 30 deg while the knee bends a little
    at loading and 60 deg in swing, then extends fully just before heel strike: a sharp turn (vertical tangent)."""
    phase = np.asarray(phase, float) % (2 * np.pi)
    hip = 15.0 + 18.0 * np.cos(phase)
    u = np.clip((phase - np.pi) / np.pi, 0.0, 1.0)  # swing: phase pi .. 2 pi
    swing = np.where(phase > np.pi, 2.2 * u * (1.0 - u) ** 0.35, 0.0)
    load = np.exp(-(((phase - 0.7) / 0.35) ** 2))
    knee = 4.0 + 60.0 * swing + 14.0 * load
    return np.stack([hip, knee], -1)


SHAPES = {"ellipse": ellipse, "bean": bean, "heart": heart, "trefoil3d": trefoil3d, "limbs4d": limbs4d,
          "superellipse": superellipse, "teardrop": teardrop, "heart_cusps": heart_cusps, "star": star, "waist": waist,
          "gait": gait}
CORNER_SHAPES = ("superellipse", "teardrop", "heart_cusps", "star", "waist", "gait")


def get(name: str):
    if name not in SHAPES:
        raise InputError(f"unknown shape {name!r}; use one of {', '.join(SHAPES)}")
    return SHAPES[name]


def make_demo(shape, *, loops: float = 5.0, period: float = 2.0, rate: float = 100.0, noise: float = 0.01,
              transient: float = 0.5, jitter: float = 0.02, seed: int = 0, scale=1.0, offset=0.0) -> np.ndarray:
    """A noisy multi-loop recording [T, D] of ``shape`` (a name or function).

    noise: Gaussian sensor noise, std as a fraction of the path's size (bounding-box diagonal);
    transient: the first ``transient`` periods start ``0.3 x size`` off the cycle and settle in exponentially;
    jitter: loop-to-loop variation of the period (relative std).
    """
    f = get(shape) if isinstance(shape, str) else shape
    rng = np.random.default_rng(seed)
    n = int(round(loops * period * rate))
    t = np.arange(n) / rate
    # Phase advances at a rate that varies slightly from loop to loop.
    n_loops = int(np.ceil(loops)) + 1
    rates = 1.0 + jitter * rng.standard_normal(n_loops)
    dphase = 2 * np.pi / period * rates[np.minimum((t / period).astype(int), n_loops - 1)] / rate
    phase = np.cumsum(dphase) - dphase[0]
    pts = f(phase)
    ref = f(np.linspace(0, 2 * np.pi, 256, endpoint=False))
    size = float(np.linalg.norm(ref.max(0) - ref.min(0)))
    if transient > 0:
        off = rng.standard_normal(pts.shape[1])
        off = 0.3 * size * off / np.linalg.norm(off)
        pts = pts + off * np.exp(-t / (transient * period / 3.0))[:, None]
    pts = pts + noise * size * rng.standard_normal(pts.shape)
    return np.asarray(scale) * pts + np.asarray(offset)
