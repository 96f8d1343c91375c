"""Making room for a basin at a sharp turn: the rounding the learned cycle takes.

A smooth limit cycle cannot follow a cusp, and the band around the desired
cycle (``cpgjax.margins``) has no room where the path turns sharper than the
band is wide. Two kinds of turn need different treatment:

- a **corner or cusp** (the nearest other point of the path is on the bend
  itself): the band thins to a floor there (``margins.build(floor=...)``) and
  the learned cycle rounds the tip, by far less than the floor; nothing is
  changed in the desired cycle;
- a **doubling back** (a spike or a hairpin: the path runs out and back along
  itself, strokes closer than the band is wide): rounding the tip alone would
  cut the whole spike off, so its two strokes are *spread* apart, each moved
  away from the other until they are ``2 radius`` apart, the smallest change
  that leaves the band room between them.

In 2-D a sharp turn made noisy can also cross itself in a tiny loop (noise at
a zero-speed tip makes the strokes cross just before it); the loop is undone
first: mirrored so each stroke is back on its own side, or, where that does
not undo it, cut out (its phases wait at the crossing point). The phase stays
the demo's own throughout, so it stays well defined where the demo's speed
falls to zero.

The result is a new desired cycle (Fourier coefficients, the same phase) and
a :class:`Rounding` record of where and by how much it moved, in fractions of
the cycle's size, which the fit stores in the model and ``cpgjax check``
reports. Distances are in the coefficients' units throughout.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import proximity

RADIUS = 0.01  # strokes closer than 2 x this fraction of the size are spread to it (the fit's default round_radius)
_N = 2048  # phase samples the rounding works on
_CHECK_N = 512  # samples of the fit's planar check (demonstration.check_planar_simple's default n)
_ITERS = 4  # spreading passes (each re-measures the strokes' gaps)
_MIN_HARMONICS = 24  # a rounded turn is sharper than a smooth loop: refits keep at least this many harmonics
_GROW = 2  # ... and this many times the harmonics they had (2-D: more where a rounded tip rings without them)


class Rounding(NamedTuple):
    """Where the desired cycle was changed to leave the band room (fractions of its size; phases in radians)."""

    radius: float  # the strokes' half-gap it spread to
    max_shift: float  # the largest move of a point of the cycle
    phase: float  # where that move is
    rms_shift: float  # over the whole cycle
    spread_fraction: float  # share of the phase where strokes were spread
    loops_cut: int  # tiny 2-D loops undone at a turn (mirrored or cut out)

    def describe(self) -> str:
        parts = []
        if self.loops_cut:
            parts.append(f"{self.loops_cut} tiny loop{'s' if self.loops_cut > 1 else ''} at a sharp turn undone")
        if self.spread_fraction > 0:
            parts.append(f"strokes that double back spread to {2 * self.radius:.2%} apart over {self.spread_fraction:.1%} of the loop")
        return (f"rounded by up to {self.max_shift:.2%} of the size near phase {self.phase:.2f} rad "
                f"(rms {self.rms_shift:.3%}): " + "; ".join(parts))


def describe(record: dict) -> str:
    """One line for a model file's ``info.rounding`` record (a Rounding as JSON)."""
    try:
        return Rounding(**record).describe()
    except (TypeError, ValueError):
        return f"recorded, but not readable by this cpgjax ({record!r:.80})"


def _size(pts: np.ndarray) -> float:
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def _crossing(pts: np.ndarray):
    """The first proper crossing of the closed polyline [N, 2] as (i, j, point), i < j, or None."""
    a, d = pts, np.roll(pts, -1, axis=0) - pts
    n = len(pts)

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    for lo in range(0, n, 256):  # row blocks: the pair grid of a dense loop does not fit at once
        i = np.arange(lo, min(n, lo + 256))
        den = cross(d[i, None], d[None])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = cross(a[None] - a[i, None], d[None]) / den
            u = cross(a[None] - a[i, None], d[i, None]) / den
        sep = np.abs(i[:, None] - np.arange(n)[None])
        sep = np.minimum(sep, n - sep)
        hit = (den != 0) & (s > 0) & (s < 1) & (u > 0) & (u < 1) & (sep > 1)
        if hit.any():
            r, j = np.argwhere(hit)[0]
            return int(i[r]), int(j), a[i[r]] + s[r, j] * d[i[r]]
    return None


def _cut_loops(pts: np.ndarray, coef: np.ndarray, phase: np.ndarray, max_loops: int = 8):
    """Undo the tiny loops of a sampled 2-D cycle [N, 2] at its sharp turns.

    Noise at a pointed tip makes the two strokes cross just before it, so the tip becomes a thin loop.
    The loop is mirrored about the line from the crossing to its farthest point, which puts each
    stroke back on its own side (the tip keeps its length; the strokes then touch at the crossing and
    ``_spread_points`` parts them). A loop that mirroring does not undo (a round curl) is cut out: its
    points wait at the crossing. Other crossings (a figure eight) are left for
    ``demonstration.check_planar_simple`` to refuse. Returns (points, loops undone)."""
    pts = pts.copy()
    n = len(pts)
    for undone in range(max_loops):
        hit = _crossing(pts)
        if hit is None or not proximity.is_turn(coef, phase[hit[0]], phase[hit[1]]):
            return pts, undone
        i, j, x = hit
        inner = np.arange(i + 1, j + 1) if j - i <= n - (j - i) else np.r_[j + 1:n, 0:i + 1]
        rel = pts[inner] - x
        axis = rel[np.argmax(np.sum(rel * rel, 1))]
        axis = axis / max(float(np.linalg.norm(axis)), 1e-300)
        mirrored = pts.copy()
        mirrored[inner] = x + 2 * (rel @ axis)[:, None] * axis - rel
        again = _crossing(mirrored)
        if again is not None and min(abs(again[0] - i), n - abs(again[0] - i)) <= 2:  # the same crossing: cut instead
            pts[inner] = x
        else:
            pts = mirrored
    return pts, max_loops


def _gaps(c: np.ndarray, t: np.ndarray, arc: np.ndarray, length: float, local: float, radius: float):
    """Per point: the reach of the tube [N] counting only other strokes (arc separation > ``local``), where it
    is below ``radius`` (inf elsewhere), and the unit direction away from the point that sets it [N, D].

    The reach |d|^2 / (2 |d across the tangent|) is at least |d| / 2, so only pairs closer than 2 radius
    can set one below it: those pairs are found first, in row blocks, and only they are measured."""
    m = len(c)
    rows, cols = [], []
    for lo in range(0, m, 512):
        i = np.arange(lo, min(m, lo + 512))
        dist2 = np.sum((c[None, :, :] - c[i, None, :]) ** 2, -1)
        sep = np.abs(arc[i, None] - arc[None])
        r, j = np.nonzero((dist2 < (2 * radius) ** 2) & (np.minimum(sep, length - sep) > local))
        rows.append(i[r])
        cols.append(j)
    i, j = np.concatenate(rows), np.concatenate(cols)
    reach = np.full(m, np.inf)
    away = np.zeros_like(c)
    if len(i) == 0:
        return reach, away
    d = c[j] - c[i]
    pn = d - np.sum(d * t[i], 1)[:, None] * t[i]
    perp = np.linalg.norm(pn, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(perp > 1e-12, np.sum(d * d, 1) / (2 * perp), np.inf)
    order = np.lexsort((r, i))  # per point i, its smallest reach first
    first = order[np.r_[True, i[order][1:] != i[order][:-1]]]
    reach[i[first]] = r[first]
    p = pn[first]
    away[i[first]] = -p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-300)
    return reach, away


def _spread_points(pts: np.ndarray, radius: float, iters: int = _ITERS):
    """Move the strokes of a sampled cycle [N, D] that double back apart until their half-gap is ``radius``.

    Each pass resamples the loop evenly by arclength (radius / 4 apart), measures at every point the gap to
    the nearest *other* stroke (further along the path than a half turn of that radius), moves the point
    away from it by what the gap lacks, smooths the moves along the path (a Gaussian of radius / 2) and
    carries them back to the phase samples by arclength. Returns (points, fraction of the phase moved)."""
    n = len(pts)
    moved = np.zeros(n, bool)
    for _ in range(iters):
        seg = np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        length = float(s[-1])
        m = int(np.clip(np.ceil(4 * length / radius), 64, 8192))
        su = length * np.arange(m) / m
        closed = np.concatenate([pts, pts[:1]])
        q = np.stack([np.interp(su, s, closed[:, k]) for k in range(pts.shape[1])], 1)
        t = np.roll(q, -1, 0) - np.roll(q, 1, 0)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
        reach, away = _gaps(q, t, su, length, np.pi * radius, radius)
        need = np.maximum(radius - reach, 0.0)
        if need.max() < 0.05 * radius:
            break
        h = length / m  # Gaussian smoothing along the arc: a circular convolution on the even samples
        off = np.arange(-int(np.ceil(2 * radius / h)), int(np.ceil(2 * radius / h)) + 1)
        ker = np.exp(-0.5 * (off * h / (0.5 * radius)) ** 2)
        ker /= ker.sum()
        dq = need[:, None] * away
        dq = sum(w * np.roll(dq, -o, 0) for o, w in zip(off, ker))
        sp = s[:-1]
        closed_d = np.concatenate([dq, dq[:1]])
        su_c = np.append(su, length)
        delta = np.stack([np.interp(sp, su_c, closed_d[:, k]) for k in range(pts.shape[1])], 1)
        moved |= np.linalg.norm(delta, axis=1) > 0.05 * radius
        pts = pts + delta
    return pts, float(moved.mean())


def _refit(pts: np.ndarray, phase: np.ndarray, k: int) -> np.ndarray:
    """The series of ``pts`` [N, D] (even ``phase``) with ``k`` harmonics: a projection (orthogonal columns)."""
    basis = cyc.basis(phase, k)
    return (basis.T @ pts) / np.sum(basis * basis, 0)[:, None]


def round_turns(coef: np.ndarray, radius: float = RADIUS, n: int = _N) -> tuple[np.ndarray, int, float]:
    """Cut a 2-D cycle's tiny loops at its sharp turns, then spread the strokes that double back
    (``radius``: the half-gap, a fraction of the size); refit the series, with at least
    ``_MIN_HARMONICS`` harmonics and twice as many as it had (a corner rounded to a small radius
    needs more). In 2-D a series too short for a rounded tip rings into a tiny loop there: where the
    last pass's still has one that the fit's planar check would refuse, its harmonics double (up to
    n / 8) until it has none. Returns (coef, loops
    cut, fraction of the phase spread)."""
    phase = 2 * np.pi * np.arange(n) / n
    pts = cyc.evaluate(coef, phase)
    r = radius * _size(pts)
    planar = coef.shape[1] == 2
    k = min(max(_GROW * cyc.n_harmonics(coef), _MIN_HARMONICS), n // 8)
    cut, frac, out = 0, 0.0, coef
    for _ in range(3):  # a refit may ring a cut corner into a new tiny loop: undo and spread again
        c = 0
        if planar:
            pts, c = _cut_loops(pts, coef, phase)
        cut += c
        pts, f = _spread_points(pts, r)
        frac = max(frac, f)
        if not c and f == 0.0:
            break
        out = _refit(pts, phase, k)
        if not planar:
            break
        rounded, pts = pts, cyc.evaluate(out, phase)
    else:  # three passes and the refit may still ring: more harmonics for the last pass's points, where
        # the fit's planar check (demonstration.check_planar_simple, _CHECK_N samples) would see a loop
        seen = 2 * np.pi * np.arange(_CHECK_N) / _CHECK_N
        while k < n // 8 and _crossing(cyc.evaluate(out, seen)) is not None:
            k = min(2 * k, n // 8)
            out = _refit(rounded, phase, k)
    return out, cut, frac


def measure(before: np.ndarray, after: np.ndarray, radius: float, loops_cut: int, spread_fraction: float) -> Rounding | None:
    """The record of a rounding from the coefficients before and after it (None where nothing changed)."""
    if not loops_cut and spread_fraction == 0.0:
        return None
    phase = 2 * np.pi * np.arange(_N) / _N
    b = cyc.evaluate(before, phase)
    size = _size(b)
    shift = np.linalg.norm(cyc.evaluate(after, phase) - b, axis=1) / size
    i = int(np.argmax(shift))
    return Rounding(radius=float(radius), max_shift=float(shift[i]), phase=float(phase[i]),
                    rms_shift=float(np.sqrt(np.mean(shift**2))), spread_fraction=float(spread_fraction), loops_cut=int(loops_cut))
