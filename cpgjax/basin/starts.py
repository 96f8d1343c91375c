"""Where a sweep starts: a grid (2-D), quasi-random points in a box or in the
margin tube (any D), and the band test.

Boxes are flat sequences ``(lo_0, hi_0, lo_1, hi_1, ...)`` in demo units, as
matplotlib's ``extent`` is for 2-D. The default box is the demo cycle's
bounding box with each half-width grown by ``grow`` (0.5: 50 % larger).
"""
from __future__ import annotations

import numpy as np
from scipy.special import ndtri

import jax
import jax.numpy as jnp

from cpgjax import cycle as cyc
from cpgjax import margins
from cpgjax.errors import InputError

_MARGIN_SAMPLES = 1024


def default_box(model, grow: float = 0.5) -> np.ndarray:
    """[2, D] (lo, hi) rows: the demo cycle's bounding box, half-widths times (1 + grow)."""
    if not np.isfinite(grow) or grow < 0:
        raise InputError(f"box growth must be a number >= 0, got {grow!r}")
    pts = cyc.sample(model.cycle, _MARGIN_SAMPLES)
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * (1.0 + grow)
    # A flat cycle (one joint still) still gets a box of non-zero width.
    half = np.maximum(half, 1e-3 * max(float(np.max(half)), 1e-12))
    return np.stack([mid - half, mid + half])


def parse_box(box, dim: int) -> np.ndarray:
    """A user's flat (lo_0, hi_0, ...) box as [2, D], or InputError."""
    b = np.asarray(box, float).reshape(-1)
    if b.size != 2 * dim:
        raise InputError(f"box needs {2 * dim} numbers (lo hi per joint) for a {dim}-D model, got {b.size}")
    b = b.reshape(dim, 2).T
    if not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
        raise InputError("box must be finite with each lo < hi (order: lo_0 hi_0 lo_1 hi_1 ...)")
    return b


def _box(model, grow, box):
    return default_box(model, grow) if box is None else parse_box(box, model.dim)


def grid_axes(model, n: int, grow: float = 0.5, box=None):
    """The grid's x and y coordinates (for imshow / contour)."""
    if model.dim != 2:
        raise InputError(f"a grid sweep needs a 2-D model (this one is {model.dim}-D); use box or tube starts")
    if int(n) < 2:
        raise InputError(f"grid size must be >= 2, got {n}")
    b = _box(model, grow, box)
    return np.linspace(b[0, 0], b[1, 0], int(n)), np.linspace(b[0, 1], b[1, 1], int(n))


def grid_starts(model, n: int, grow: float = 0.5, box=None) -> np.ndarray:
    """[n*n, 2] float32 grid; row i*n + j is (x_j, y_i), so ``.reshape(n, n)`` of a
    per-start result is an image with y along rows (``imshow(origin="lower")``)."""
    xs, ys = grid_axes(model, n, grow, box)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)


def _seed(key) -> int:
    if key is None:
        return 0
    if isinstance(key, (int, np.integer)):
        return int(key)
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return int(np.asarray(data, np.uint64).ravel().sum() % (2 ** 63))


def _halton(n: int, d: int, key) -> np.ndarray:
    if int(n) < 1:
        raise InputError(f"number of starts must be >= 1, got {n}")
    from scipy.stats import qmc  # scipy.stats takes ~0.6 s to import: only where Halton starts are drawn

    return qmc.Halton(d, scramble=True, seed=np.random.default_rng(_seed(key))).random(int(n))


def box_starts(model, n: int, grow: float = 0.5, box=None, key=None) -> np.ndarray:
    """[n, D] scrambled-Halton starts filling the box (any D)."""
    b = _box(model, grow, box)
    u = _halton(n, model.dim, key)
    return (b[0] + u * (b[1] - b[0])).astype(np.float32)


class _Band:
    """The desired cycle in normalised units, its frame and its margins, densely sampled."""

    def __init__(self, model, m: int = _MARGIN_SAMPLES):
        p = model.params
        self.center = np.asarray(p.center, float)
        self.scale = np.asarray(p.scale, float)
        self.phase = 2 * np.pi * np.arange(m) / m
        self.c = (cyc.evaluate(model.cycle, self.phase) - self.center) / self.scale
        tan = cyc.evaluate(model.cycle, self.phase, deriv=1) / self.scale
        mp = np.asarray(model.margins["phase"], float)
        order = np.argsort(np.mod(mp, 2 * np.pi))
        mp = np.mod(mp, 2 * np.pi)[order]
        self.inner = np.interp(self.phase, mp, np.asarray(model.margins["inner"], float)[order], period=2 * np.pi)
        self.outer = np.interp(self.phase, mp, np.asarray(model.margins["outer"], float)[order], period=2 * np.pi)
        # The normal frame the margins were built with (2-D: the outward normal).
        self.frame = margins.normal_frame(tan)
        if model.dim == 2:
            if margins.signed_area(self.c) < 0:
                self.frame = -self.frame
            self.normal = self.frame[:, :, 0]


def _nearest_index(c: np.ndarray, x: np.ndarray) -> np.ndarray:
    @jax.jit
    def nn(c, x):
        d2 = jnp.sum(x * x, 1)[:, None] - 2 * x @ c.T + jnp.sum(c * c, 1)[None]
        return jnp.argmin(d2, axis=1)

    out = np.empty(len(x), np.int64)
    cj = jnp.asarray(c, jnp.float32)
    for i in range(0, len(x), 8192):
        blk = x[i : i + 8192]
        pad = np.zeros((8192, x.shape[1]), np.float32)
        pad[: len(blk)] = blk
        out[i : i + len(blk)] = np.asarray(nn(cj, jnp.asarray(pad)))[: len(blk)]
    return out


def in_band(model, starts) -> np.ndarray:
    """[N] bool: inside the margin band of the desired cycle.

    2-D: the signed offset along the outward normal of the nearest cycle point
    lies in [-inner, outer]. N-D: the distance to the cycle is at most
    min(inner, outer) (a tube). All in normalised units x = (q - center) / scale.
    """
    starts = np.asarray(starts, float)
    if starts.ndim != 2 or starts.shape[1] != model.dim:
        raise InputError(f"starts must be [N, {model.dim}], got shape {starts.shape}")
    band = _Band(model)
    x = (starts - band.center) / band.scale
    i = _nearest_index(band.c, x.astype(np.float32))
    r = x - band.c[i]
    if model.dim == 2:
        s = np.sum(r * band.normal[i], axis=1)
        return (s >= -band.inner[i]) & (s <= band.outer[i])
    return np.linalg.norm(r, axis=1) <= np.minimum(band.inner[i], band.outer[i])


def tube_starts(model, n: int, key=None, radius: float = 1.0) -> np.ndarray:
    """[n, D] scrambled-Halton starts in the margin tube around the desired cycle.

    Phase is uniform; 2-D: the normal offset is uniform in
    [-radius * inner, radius * outer]; N-D: uniform in the (D-1)-ball of
    radius radius * min(inner, outer) normal to the cycle. radius > 1 samples
    the surroundings of the band as well.
    """
    if not np.isfinite(radius) or radius <= 0:
        raise InputError(f"tube radius must be > 0, got {radius!r}")
    band = _Band(model)
    d = model.dim
    # 2-D: (phase, offset); N-D: (phase, radius, D-1 Gaussian coordinates of the direction).
    u = _halton(n, 2 if d == 2 else d + 1, key)
    i = np.minimum((u[:, 0] * len(band.phase)).astype(int), len(band.phase) - 1)
    if d == 2:
        s = radius * (-band.inner[i] + u[:, 1] * (band.inner[i] + band.outer[i]))
        x = band.c[i] + s[:, None] * band.normal[i]
    else:
        g = ndtri(np.clip(u[:, 2:], 1e-12, 1 - 1e-12))
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        rad = radius * np.minimum(band.inner[i], band.outer[i]) * u[:, 1] ** (1.0 / (d - 1))
        x = band.c[i] + np.einsum("nij,nj->ni", band.frame[i], g * rad[:, None])
    return (band.center + band.scale * x).astype(np.float32)
