"""Margins around the desired cycle (seed IV.C), as a tube table.

Along the cycle (normalised coordinates) we tabulate, at M phases, the point
c, its phase derivatives c' and c'', an orthonormal frame N of the normal
space (2-D: the outward normal; N-D: a parallel-transported frame with its
holonomy spread evenly over the loop, so the frame is smooth and closes), and
the band's inner and outer half-widths.

Widths adapt to the shape: the *reach* along a normal is how far one can go
before another part of the cycle is nearer than the start point
(min_j |d_ij|^2 / (2 n_i . d_ij), d_ij = c_j - c_i over n_i . d_ij > 0): it
is the curvature radius on convex bends and the half-gap across a notch.
Pairs joined by an arc whose tangent turns less than SHALLOW are left out: the
ringing of a truncated series next to a corner makes shallow wiggles whose
curvature radius would otherwise thin the band to a sliver (2-D only: in
N-D it widened the tube at a tight bend of the Drums, which the fit then cut). On a smooth bend
the reach then comes from points SHALLOW of turning away, the curvature radius
averaged over that arc rather than its minimum: alpha keeps the margins inside
the bend wherever the radius varies by less than 1 / alpha over it. A
half-width is a fraction ``alpha < 1/2`` of the reach, capped at ``band``,
then smoothed by a min-filter followed by a box filter of the same window
(never larger than the unsmoothed value). So margins never cross each other
or the cycle, also in the heart's notch (past a shallow wiggle they may fold
by its few samples: the targets there differ by less than SHALLOW).

For D > 2 the tables' widths are those of the worst normal direction (what
the report calls the band); training also uses the reach along each normal
direction (``directional_obstacles``), which is far larger in most
directions where a tight bend or a near pass narrows the tube on one side.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import proximity
from cpgjax.errors import InputError


class Band(NamedTuple):
    phase: np.ndarray  # [M] radians
    c: np.ndarray  # [M, D] cycle, normalised units
    dc: np.ndarray  # [M, D] dc/dphase
    ddc: np.ndarray  # [M, D] d2c/dphase2
    frame: np.ndarray  # [M, D, D-1] orthonormal normal frame (2-D: outward normal)
    inner: np.ndarray  # [M] half-width inside (2-D) / tube radius (N-D)
    outer: np.ndarray  # [M] half-width outside (2-D) / tube radius (N-D)
    reach_in: np.ndarray  # [M] reach inside (2-D) / in any normal direction (N-D)
    reach_out: np.ndarray  # [M]
    # N-D: the tube's reach along each normal direction nu (frame coordinates) is
    # 1 / max_k (nu . obstacles[i, :, k]) (D = 2: zeros [M, 1, 1], unused).
    obstacles: np.ndarray  # [M, D-1, K]


def _fractional_power(h: np.ndarray, s: float) -> np.ndarray:
    """h^s for an orthogonal matrix h (principal branch), real part."""
    w, v = np.linalg.eig(h)
    return np.real(v @ np.diag(np.exp(s * np.log(w.astype(complex)))) @ np.linalg.inv(v))


def normal_frame(dc: np.ndarray) -> np.ndarray:
    """Smooth closed orthonormal frames [M, D, D-1] of the normal spaces."""
    m, d = dc.shape
    t = dc / np.linalg.norm(dc, axis=1, keepdims=True)
    if d == 2:
        n = np.stack([t[:, 1], -t[:, 0]], axis=1)  # right-hand normal; made outward by the caller
        return n[:, :, None]
    q, _ = np.linalg.qr(np.concatenate([t[0][:, None], np.eye(d)], axis=1))
    frame = [q[:, 1:d] * np.sign(q[:, 0] @ t[0])]
    for i in range(1, m + 1):
        ti = t[i % m]
        f = frame[-1] - np.outer(ti, ti @ frame[-1])
        u, _, vt = np.linalg.svd(f, full_matrices=False)  # nearest orthonormal frame: minimal rotation
        frame.append(u @ vt)
    hol = frame[0].T @ frame[m]  # transported frame after one loop = frame0 @ hol
    frames = np.stack(frame[:m])
    fix = [_fractional_power(hol.T, i / m) for i in range(m)]
    return np.einsum("mdk,mkl->mdl", frames, np.stack(fix))


def signed_area(c) -> float:
    """Shoelace area of a closed 2-D loop [M, 2]: > 0 counter-clockwise."""
    x, y = c[:, 0], c[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# Radians: a wiggle whose tangent turns less than this does not bound the reach (see shallow_pairs). A
# truncated series overshoots a jump by 9 % (Gibbs), so the tangent of one truncated at a corner that turns by
# up to pi wiggles by at most 2 x 0.09 x pi ~ 0.56 on either side of it.
SHALLOW = 0.56


def shallow_pairs(t: np.ndarray, theta: float = SHALLOW) -> np.ndarray:
    """[M, M] True where c_j is reached from c_i along an arc whose tangent never turns more than theta from t_i.

    Such a pair bounds the reach only through a shallow wiggle: the ringing a
    truncated Fourier series leaves next to a corner (Gibbs), or a small bump.
    Offsetting the band past the wiggle's curvature radius folds it there, but
    the fold is harmless: the tube coordinates it confuses differ by less than
    theta in direction and by the wiggle's few samples in phase, so the two
    targets there nearly agree. Pairs are judged along the shorter arc in
    phase: a contact (another part of the loop) always turns by more."""
    m = len(t)
    ang = np.arccos(np.clip(t @ t.T, -1.0, 1.0))
    off = (np.arange(m)[:, None] + np.arange(m)[None]) % m  # off[i, o] = i + o
    fwd = np.maximum.accumulate(np.take_along_axis(ang, off, 1), axis=1)  # max turning over i .. i + o
    bwd = np.maximum.accumulate(np.take_along_axis(ang, (np.arange(m)[:, None] - np.arange(m)[None]) % m, 1), axis=1)
    o = (np.arange(m)[None] - np.arange(m)[:, None]) % m  # o[i, j] = j - i
    turn = np.where(o <= m // 2, np.take_along_axis(fwd, o, 1), np.take_along_axis(bwd, (m - o) % m, 1))
    return turn < theta


def reach(c: np.ndarray, dirs: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """Distance along unit directions dirs [M, D] from c [M, D] to the medial axis (shallow wiggles of tangents t ignored)."""
    d = c[None, :, :] - c[:, None, :]  # d[i, j] = c_j - c_i
    proj = np.einsum("ijd,id->ij", d, dirs)
    dd = np.sum(d * d, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(proj > 1e-12, dd / (2.0 * proj), np.inf)
    np.fill_diagonal(r, np.inf)
    if t is not None:
        r[shallow_pairs(t)] = np.inf
    return r.min(1)


def tube_reach(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Reach in the worst normal direction: min_j |d|^2 / (2 |P_N d|)."""
    d = c[None, :, :] - c[:, None, :]
    along = np.einsum("ijd,id->ij", d, t)
    perp = np.sqrt(np.maximum(np.sum(d * d, -1) - along**2, 0.0))
    dd = np.sum(d * d, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(perp > 1e-12, dd / (2.0 * perp), np.inf)
    np.fill_diagonal(r, np.inf)
    return r.min(1)


OBSTACLES = 64  # bisector planes kept per phase: the reach they give is at most ~10 % long (99 %: < 0.5 %)
_DIRECTIONS = 1024  # probe directions that pick them


def directional_obstacles(c: np.ndarray, frame: np.ndarray, k: int = OBSTACLES, seed: int = 0) -> np.ndarray:
    """Bisector planes that bound the reach along each normal direction, [M, D-1, K] (the K planes
    innermost: the sum over D-1 then runs along contiguous K; a training step at 3-D and 12-D ran 20 %
    faster than with K outermost, to the same bits).

    Along nu (unit, frame coordinates) from c_i, c_j becomes nearer than c_i at
    t = |d_ij|^2 / (2 nu . P_ij) (P_ij: d_ij in frame i), so the reach is
    1 / max_j nu . a_ij with a_ij = 2 P_ij / |d_ij|^2: the support function of
    the points a_ij. Only its hull matters: keep the K points that are the
    maximum for the most of _DIRECTIONS probe directions."""
    m, d = c.shape
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((_DIRECTIONS, d - 1))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = np.zeros((m, k, d - 1))
    for lo in range(0, m, 32):
        i = np.arange(lo, min(m, lo + 32))
        dd = c[None, :, :] - c[i, None, :]  # [b, M, D]
        p = np.einsum("bjd,bdk->bjk", dd, frame[i])
        n2 = np.sum(dd * dd, -1)
        n2[np.arange(len(i)), i] = np.inf
        a = 2.0 * p / n2[..., None]
        score = np.matmul(dirs.astype(np.float32), a.astype(np.float32).transpose(0, 2, 1))  # [b, dirs, M]
        arg = score.argmax(2)
        hit = np.take_along_axis(score, arg[..., None], 2)[..., 0] > 0
        for r in range(len(i)):
            js, cnt = np.unique(arg[r][hit[r]], return_counts=True)
            js = js[np.argsort(-cnt, kind="stable")][:k]
            out[i[r], :len(js)] = a[r, js]
    return out.transpose(0, 2, 1).copy()


def directional_reach(obstacles, nu, xp=np):
    """Reach along unit normal directions nu [N, D-1] at the phases whose obstacles [N, D-1, K] are given."""
    h = xp.max(xp.sum(nu[:, :, None] * obstacles, axis=1), axis=1)  # a fused loop, not N tiny matmuls
    return 1.0 / xp.maximum(h, 1e-6)


def _smooth_below(w: np.ndarray, window: int) -> np.ndarray:
    """Periodic min-filter then box filter of the same window: smooth and <= w."""
    m = len(w)
    idx = (np.arange(m)[:, None] + np.arange(-(window // 2), window // 2 + 1)[None]) % m
    lo = w[idx].min(1)
    return lo[idx].mean(1)


def build(coef_norm: np.ndarray, *, n: int = 512, band: float = 0.12, alpha: float = 0.45, floor: float = 0.0,
          name: str = "demo") -> Band:
    """Tabulate the band of the cycle given by normalised Fourier coefficients.

    band: largest half-width as a fraction of the cycle's size (bounding-box
    diagonal); alpha: largest half-width as a fraction of the local reach;
    floor: smallest half-width (fraction of the size) where a sharp turn
    leaves less: there the margins may cut the turn's own tip, and the learned
    cycle rounds it (``cpgjax.rounding``). With floor 0 a band narrower than
    0.1 % of the size is refused with the reason. Callers refuse contacts
    first (``cpgjax.proximity``): the floor is for turns only.
    """
    phase = 2 * np.pi * np.arange(n) / n
    c = cyc.evaluate(coef_norm, phase)
    dc = cyc.evaluate(coef_norm, phase, 1)
    ddc = cyc.evaluate(coef_norm, phase, 2)
    speed = np.linalg.norm(dc, axis=1)
    size = float(np.linalg.norm(c.max(0) - c.min(0)))
    if speed.min() < 1e-6 * size:
        raise InputError(f"{name}: the averaged cycle stops dead at phase {phase[int(np.argmin(speed))]:.2f} rad; the motion must keep moving along its loop")
    t = dc / speed[:, None]
    d = c.shape[1]
    frame = normal_frame(dc)
    if d == 2:
        if signed_area(c) < 0:  # clockwise: the right-hand normal points inward
            frame = -frame
        n_out = frame[:, :, 0]
        r_out, r_in = reach(c, n_out, t), reach(c, -n_out, t)
    else:
        r_out = r_in = tube_reach(c, t)
    cap = band * size
    window = max(3, n // 32) | 1
    w_out = _smooth_below(np.minimum(cap, alpha * r_out), window)
    w_in = _smooth_below(np.minimum(cap, alpha * r_in), window)
    w_out, w_in = np.maximum(w_out, floor * size), np.maximum(w_in, floor * size)
    w_min = min(w_out.min(), w_in.min())
    if w_min < 0.001 * size:
        i = int(np.argmin(np.minimum(w_out, w_in)))
        raise InputError(_no_room(coef_norm, c, phase, i, n_out if d == 2 and w_out[i] <= w_in[i] else
                                  (-n_out if d == 2 else t), d, name))
    obstacles = np.zeros((n, 1, 1)) if d == 2 else directional_obstacles(c, frame)
    return Band(phase=phase, c=c, dc=dc, ddc=ddc, frame=frame, inner=w_in, outer=w_out, reach_in=r_in, reach_out=r_out,
                obstacles=obstacles)


def _no_room(coef_norm, c, phase, i, direction, d, name) -> str:
    """The one-line refusal where the band has no room at table point i: a sharp turn or a contact (cpgjax.proximity)."""
    dd = c - c[i]
    n2 = np.sum(dd * dd, -1)
    if d == 2:
        proj = dd @ direction[i]
    else:  # the worst normal direction: the part of dd across the tangent
        proj = np.sqrt(np.maximum(n2 - (dd @ direction[i]) ** 2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(proj > 1e-12, n2 / (2.0 * proj), np.inf)
    r[i] = np.inf
    j = int(np.argmin(r))
    dc = cyc.evaluate(coef_norm, phase[i:i + 1], 1)[0]
    ddc = cyc.evaluate(coef_norm, phase[i:i + 1], 2)[0]
    v = float(np.linalg.norm(dc))
    kappa = float(np.sqrt(max(np.dot(ddc, ddc) * v * v - np.dot(dc, ddc) ** 2, 0.0))) / max(v, 1e-300) ** 3
    size = float(np.linalg.norm(c.max(0) - c.min(0)))
    radius = (1.0 / kappa if kappa > 0 else np.inf) / size
    return proximity.narrow_message(name, coef_norm, float(phase[i]), float(phase[j]), float(np.sqrt(n2[j])) / size, radius)


def margin_curves(b: Band):
    """Inner and outer margin curves [M, D] (2-D) in normalised units."""
    n = b.frame[:, :, 0]
    return b.c - b.inner[:, None] * n, b.c + b.outer[:, None] * n
