"""The measures every method is judged by, against one reference: the demo's loop as cpgjax's
extractor gives it (``demonstration.extract_cycle(...).cycle``).

- orbital nRMSE and Hausdorff distance: cpgjax's own definitions (``report.orbital_error``): the
  reproduced cycle's points against the reference sampled at 2048 phases, as closed polylines,
  over the reference's size (bounding-box diagonal), so a cpgjax row equals ``cpgjax check``;
- discrete Frechet distance and DTW (``similaritymeasures``) between the two closed curves, each
  resampled to ``n`` points uniform in arc length, started at the point nearest the reference's
  phase 0 and closed (first point repeated); Frechet over the size, DTW's summed cost over
  (n + 1) x size (the mean matched distance);
- perturbation recovery: states pushed 2/5/10 % of the size along a normal of the reference at
  a few phases (both sides), in normalised coordinates (per joint, centred and scaled by the
  cycle's half-range, as ``cpgjax check`` measures recovery); the time until the output stays
  within ``tol`` (1 % of the size) of the method's own reproduced cycle, as a fraction of the
  period, and whether it does so for the last ``hold`` periods of the horizon at all.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc


def orbital(points: np.ndarray, reference: cyc.Cycle) -> dict:
    """nRMSE and Hausdorff of a reproduced cycle [n, D] against the reference cycle (``orbit.orbital_error``'s measures)."""
    demo = cyc.sample(reference, 2048)
    size = cyc.size(reference)
    d_ld = cyc.polyline_distance(points, demo)
    return {"nrmse": float(np.sqrt(np.mean(d_ld**2)) / size), "hausdorff": cyc.hausdorff(points, demo) / size}


def resample_closed(points: np.ndarray, n: int) -> np.ndarray:
    """A closed curve [m, D] resampled to n points uniform in arc length (starting at its first point)."""
    p = np.asarray(points, float)
    closed = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(p[:1], n, axis=0)
    su = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(su, s, closed[:, d]) for d in range(p.shape[1])], axis=1)


def align(points: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The closed curve rolled so that its first point is the one nearest ``start``."""
    i = int(np.argmin(np.linalg.norm(points - start, axis=1)))
    return np.roll(points, -i, axis=0)


def frechet_dtw(points: np.ndarray, reference: cyc.Cycle, n: int = 200) -> dict:
    import similaritymeasures as sm  # optional (the bench extra), needed only for these two measures

    size = cyc.size(reference)
    ref = resample_closed(cyc.sample(reference, 2048), n)
    own = resample_closed(align(np.asarray(points, float), ref[0]), n)
    ref_c, own_c = np.vstack([ref, ref[:1]]), np.vstack([own, own[:1]])
    fr = float(sm.frechet_dist(own_c, ref_c))
    dtw, _ = sm.dtw(own_c, ref_c)
    return {"frechet": fr / size, "dtw": float(dtw) / ((n + 1) * size)}


class Normaliser(NamedTuple):
    center: np.ndarray
    scale: np.ndarray

    def to(self, q):
        return (np.asarray(q, float) - self.center) / self.scale

    def back(self, x):
        return np.asarray(x, float) * self.scale + self.center


class Perturbations(NamedTuple):
    phase: np.ndarray  # [B] phases on the reference (rad)
    point: np.ndarray  # [B, D] the reference points there (demo units)
    delta: np.ndarray  # [B, D] the push (demo units)
    magnitude: np.ndarray  # [B] fraction of the (normalised) size
    side: np.ndarray  # [B] +1 / -1


def perturbations(reference: cyc.Cycle, norm: Normaliser, magnitudes=(0.02, 0.05, 0.10), phases: int = 8,
                  seed: int = 0) -> Perturbations:
    """Pushes along a normal of the reference at ``phases`` evenly spaced phases, both sides, of each magnitude
    (fractions of the size, in normalised coordinates). 2-D: the normal; N-D: one random direction normal to
    the tangent per phase (seeded)."""
    rng = np.random.default_rng(seed)
    ph = 2 * np.pi * (np.arange(phases) + 0.25) / phases
    c_n = norm.to(cyc.evaluate(reference, ph))
    t_n = cyc.evaluate(reference, ph, 1) / norm.scale
    t_n /= np.linalg.norm(t_n, axis=1, keepdims=True)
    size_n = cyc.size(norm.to(cyc.sample(reference, 512)))
    if c_n.shape[1] == 2:
        nrm = np.stack([-t_n[:, 1], t_n[:, 0]], axis=1)
    else:
        nrm = rng.standard_normal(t_n.shape)
        nrm -= np.sum(nrm * t_n, axis=1, keepdims=True) * t_n
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    rows = [(k, m, s) for m in magnitudes for k in range(phases) for s in (1.0, -1.0)]
    k = np.array([r[0] for r in rows])
    mag = np.array([r[1] for r in rows])
    side = np.array([r[2] for r in rows])
    delta_n = (side * mag * size_n)[:, None] * nrm[k]
    return Perturbations(phase=ph[k], point=norm.back(c_n[k]), delta=delta_n * norm.scale, magnitude=mag, side=side)


def nearest_index(cycle_points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """For each target [B, D], the index of the nearest row of cycle_points [n, D]."""
    d = np.linalg.norm(cycle_points[None] - targets[:, None], axis=-1)
    return np.argmin(d, axis=1)


def distance_to_cycle(tracks: np.ndarray, cycle_points: np.ndarray, upsample: int = 8) -> np.ndarray:
    """Distance of every track point [B, n, D] to the closed curve [m, D] (nearest vertex of the curve
    upsampled ``upsample`` x by linear interpolation: within a small fraction of its spacing of the exact
    polyline distance)."""
    from scipy.spatial import cKDTree  # SciPy's spatial module only when tracks are measured

    c = np.asarray(cycle_points, float)
    nxt = np.roll(c, -1, axis=0)
    w = np.arange(upsample)[:, None, None] / upsample
    dense = ((1 - w) * c[None] + w * nxt[None]).transpose(1, 0, 2).reshape(-1, c.shape[1])
    tree = cKDTree(dense)
    flat = np.asarray(tracks, float).reshape(-1, c.shape[1])
    d, _ = tree.query(flat)
    return d.reshape(tracks.shape[:-1])


def recovery(dist: np.ndarray, dt: float, period: float, tol: float, hold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Per track [B, n + 1] of distances: (returned [B] bool, time [B] in periods; inf where not returned).

    The time is when the track last leaves the ``tol`` band (it stays within from then on); a track returns
    when it stays within for at least the last ``hold`` periods."""
    over = dist > tol
    n = dist.shape[1]
    any_over = over.any(axis=1)
    last = np.where(any_over, n - 1 - np.argmax(over[:, ::-1], axis=1), -1)
    returned = (n - 1 - last) * dt >= hold * period
    t = np.where(returned, (last + 1) * dt / period, np.inf)
    return returned, t


def summarise_recovery(returned: np.ndarray, time: np.ndarray, magnitude: np.ndarray) -> dict:
    out = {}
    for m in np.unique(magnitude):
        sel = magnitude == m
        r = returned[sel]
        t = time[sel][r]
        out[f"{int(round(m * 100))}%"] = {
            "starts": int(sel.sum()), "returned_fraction": float(r.mean()),
            "median": float(np.median(t)) if t.size else None, "max": float(np.max(t)) if t.size else None}
    out["all_returned"] = bool(np.all(returned))
    return out
