"""Where a closed path comes near itself, and why: a turn or a contact.

Two points of a path can be near each other for two different reasons:

- a **turn** (local): a tight bend, a corner, a cusp or a hairpin whose two
  strokes run close together. The nearness is the path's own curvature: the
  two points can be slid together along the path, towards the tip, while they
  stay near each other, until they meet.
- a **contact** (non-local): two distinct parts of the path pass near each
  other (a narrow waist, two loops side by side, a crossing). Sliding the two
  points together along the path, they must first move apart.

On the grid of point pairs (i, j) of the path resampled evenly by arclength,
the pairs closer than ``eps`` form regions; the diagonal (i = j) lies in one
of them. A pair in the diagonal's region is a turn. So is a pair whose
shorter arc between them stays within ``LOCAL`` of the size of the two (a
spike whose strokes pinch together below its tip, as a heel strike does in a
hip-knee loop sampled at 30 Hz). Any other pair is a contact. Only a contact leaves no room for a basin between the
two parts that rounding a turn could make; a turn's nearness is a matter of
how sharply the path turns.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc

CONTACT = 0.01  # distinct parts closer than this fraction of the size leave no room for a basin
LOCAL = 0.25  # an excursion within this fraction of the size of where it leaves is part of a turn
_DENSE = 8192  # phase samples the arclength resampling interpolates
_MAX_POINTS = 2048  # resampled points at most (the pair grid is this squared)


class Contact(NamedTuple):
    phase_a: float  # radians, the cycle's own (time-uniform) phase
    phase_b: float
    distance: float  # as a fraction of the cycle's size


def resample(coef: np.ndarray, step: float):
    """Points [N, D] evenly spaced by arclength (about ``step`` apart, in the coefficients' units) and their phases [N]."""
    ph = 2 * np.pi * np.arange(_DENSE) / _DENSE
    pts = cyc.evaluate(coef, ph)
    seg = np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.clip(np.ceil(s[-1] / max(step, 1e-300)), 64, _MAX_POINTS))
    target = s[-1] * np.arange(n) / n
    phase = np.interp(target, s, np.append(ph, 2 * np.pi))
    return cyc.evaluate(coef, phase), phase


def _regions(near: np.ndarray) -> np.ndarray:
    """Labels of the 8-connected regions of a boolean pair grid that wraps around in both indices."""
    from scipy import ndimage  # SciPy's image module only where a path's nearness is judged

    lab, n = ndimage.label(near, structure=np.ones((3, 3), bool))
    parent = np.arange(n + 1)

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a_edge, b_edge in ((lab[0], lab[-1]), (lab[:, 0], lab[:, -1])):
        for shift in (-1, 0, 1):  # the grid's last row (column) touches its first, diagonals included
            b = np.roll(b_edge, shift)
            for x, y in zip(a_edge[(a_edge > 0) & (b > 0)], b[(a_edge > 0) & (b > 0)]):
                rx, ry = root(x), root(y)
                if rx != ry:
                    parent[max(rx, ry)] = min(rx, ry)
    return np.array([root(v) for v in range(n + 1)])[lab]


class Nearness(NamedTuple):
    points: np.ndarray  # [N, D] the path, evenly spaced by arclength
    phase: np.ndarray  # [N] their phases
    dist: np.ndarray  # [N, N] pairwise distances
    region: np.ndarray  # [N, N] region label of each pair closer than eps (0: not that close)
    turn: int  # the diagonal's label
    size: float


def nearness(coef: np.ndarray, eps: float = CONTACT) -> Nearness:
    """The pair regions of the cycle given by Fourier ``coef``; ``eps`` as a fraction of its size."""
    size = cyc.size(cyc.Cycle(coef, 1.0))
    pts, phase = resample(coef, eps * size / 3.0)
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1).astype(np.float32)
    region = _regions(dist < eps * size)
    return Nearness(pts, phase, dist, region, int(region[0, 0]), size)


def _excursion(nr: Nearness, i: int, j: int) -> float:
    """How far the shorter arc between points i and j strays from their midpoint, as a fraction of the size."""
    n = len(nr.points)
    lo, hi = min(i, j), max(i, j)
    arc = np.arange(lo, hi + 1) if hi - lo <= n - (hi - lo) else np.r_[hi:n, 0:lo + 1]
    mid = 0.5 * (nr.points[i] + nr.points[j])
    return float(np.linalg.norm(nr.points[arc] - mid, axis=1).max()) / nr.size


def _pair_is_turn(nr: Nearness, i: int, j: int) -> bool:
    return nr.region[i, j] == nr.turn or _excursion(nr, i, j) <= LOCAL


def contacts(coef: np.ndarray, eps: float = CONTACT) -> list[Contact]:
    """Each place where distinct parts of the cycle come closer than ``eps`` x its size: the closest pair, closest first."""
    nr = nearness(coef, eps)
    out = []
    for label in np.unique(nr.region):
        if label in (0, nr.turn):
            continue
        i, j = np.unravel_index(np.argmin(np.where(nr.region == label, nr.dist, np.inf)), nr.dist.shape)
        if i < j and not _pair_is_turn(nr, i, j):  # the grid is symmetric: each contact shows twice
            out.append(Contact(float(nr.phase[i]), float(nr.phase[j]), float(nr.dist[i, j]) / nr.size))
    return sorted(out, key=lambda c: c.distance)


def pair_is_turn(nr: Nearness, phase_a: float, phase_b: float) -> bool:
    """``is_turn`` on a cycle's ``nearness``, computed once for many pairs."""
    i, j = (int(np.argmin(np.abs(np.angle(np.exp(1j * (nr.phase - p)))))) for p in (phase_a, phase_b))
    return _pair_is_turn(nr, i, j)


def is_turn(coef: np.ndarray, phase_a: float, phase_b: float, eps: float = CONTACT) -> bool:
    """Whether two points of the cycle are near each other because the path turns between them (not a contact)."""
    return pair_is_turn(nearness(coef, eps), phase_a, phase_b)


def contact_message(name: str, c: Contact) -> str:
    return (f"{name}: two distinct parts of the cycle, at phases {c.phase_a:.2f} and {c.phase_b:.2f} rad, come within "
            f"{c.distance:.2%} of its size of each other (a basin between them needs {CONTACT:.0%}); "
            "record the motion with those parts further apart")


def narrow_message(name: str, coef: np.ndarray, i_phase: float, j_phase: float, gap: float, curvature_radius: float) -> str:
    """Why the band has no room between the cycle's points at two phases ``gap`` (fraction of the size) apart."""
    if curvature_radius <= 1.5 * gap:  # the nearest other point is the bend's own: a corner or a cusp
        return (f"{name}: the cycle turns too sharply near phase {i_phase:.2f} rad (radius of curvature "
                f"{curvature_radius:.3%} of its size), leaving no room for a basin there; fit with the default turn floor "
                "(it lets the band thin there and the learned cycle round the turn) or record that turn a little wider")
    if is_turn(coef, i_phase, j_phase):
        return (f"{name}: the cycle doubles back near phase {i_phase:.2f} rad: its strokes there (phases {i_phase:.2f} and "
                f"{j_phase:.2f} rad) run only {gap:.3%} of its size apart, leaving no room for a basin; fit with the default "
                "rounding (it spreads such strokes apart) or record that turn a little wider")
    return contact_message(name, Contact(i_phase, j_phase, gap))
