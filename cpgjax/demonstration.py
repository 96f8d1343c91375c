"""Demonstrations: load a recorded periodic motion and turn it into one cycle.

A real demo is several loops long, noisy, starts off the cycle and its loops
differ. ``extract_cycle`` estimates the period (autocorrelation, then refined
by minimising the one-period-shift mismatch), drops the transient, cuts the
rest into loops at returns to a reference point, gives each loop its own
time-uniform phase (so a slow loop and a fast loop line up) and fits one
Fourier series to all loops at once (harmonics chosen by GCV). The demo's
period in seconds is the mean loop duration.

Long recordings cost about what a 10^4-row one does: the autocorrelation is an
FFT; the spatial-return checks use at most ``_REC_STARTS`` start samples and
``_REC_SHIFTS`` coarse shifts (refined to single samples); a demo with 512+
samples a period is decimated to 512-1023 (cut times are interpolated, and the
period is the mean over all loops, so it loses nothing measurable); the
transient is searched in the first ``_HEAD_ROWS`` rows; the Fourier series is
fitted to a fixed random subset of ``_FIT_SAMPLES`` samples spread over all
loops. Demos below those sizes (and with at most 32 period candidates) go through exactly as before.

Reading files lives in ``cpgjax.recording`` (``read``, ``load``, ``validate``
are re-exported here).
"""
from __future__ import annotations

import sys
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from cpgjax import cycle as cyc
from cpgjax import proximity
from cpgjax.errors import InputError
from cpgjax.recording import Recording, load, read, validate  # noqa: F401 (re-exported)

_REC_STARTS = 5000  # start samples a spatial-return median is taken over (evenly spread)
_REC_SHIFTS = 320  # shifts per 0.85-1.15 lag window searched one by one (lags up to 1066); wider: a coarse grid, refined
_MIN_STARTS = 0.35  # a lag's spatial returns are judged over at least this many starts per sample of lag (estimate_period)
_MAX_PEAKS = 32  # autocorrelation peaks (shortest lags first) tried as the period
_MAX_PERIOD_SAMPLES = 512  # decimate when a period has 2x this many samples or more, to 512-1023
_HEAD_ROWS = 50_000  # rows the transient is searched in (after decimation)
_FIT_SAMPLES = 20_000  # samples the Fourier series is fitted to (a fixed random subset of longer demos)
_PROGRESS_AFTER_S = 3.0  # a progress line on stderr once extraction has taken this long



class CycleFit(NamedTuple):
    cycle: cyc.Cycle  # the averaged smooth cycle, demo units
    loops: int  # complete loops averaged
    transient_s: float  # seconds dropped at the start
    noise: float  # rms residual of the samples around the cycle, as a fraction of its size
    harmonics: int  # Fourier harmonics kept


def _standardise(x):
    mu = x.mean(0)
    sd = x.std(0)
    sd = np.maximum(sd, 1e-3 * sd.max())
    return (x - mu) / sd


def _signal_weights(x: np.ndarray) -> np.ndarray:
    """Per joint, sqrt of the share of its variance above white noise, the noise's variance estimated as half
    the variance of the sample-to-sample differences (exact for white noise; a smooth signal's differences
    are small), floored at 5 % so that no joint is dropped entirely."""
    var = x.var(0)
    noise = 0.5 * np.diff(x, axis=0).var(0)
    share = np.clip(1.0 - noise / np.maximum(var, 1e-300), 0.05, 1.0)
    return np.sqrt(share)


def _sq(v):
    return np.einsum("ij,ij->i", v, v)


def recurrence(y, lag, stride=1, segments=False):
    """Per start t (every ``stride``-th sample): the distance from y(t) to the path between 0.85 and 1.15 lags later.

    Spatial, so loops drawn at different speeds still count as returns. Windows wider than ``_REC_SHIFTS``
    shifts are searched on a coarse grid of shifts, then at every shift within one grid step of each start's
    best (exact where the distance has one minimum per grid step). ``segments``: to the polyline through the
    samples, not to the samples (window of ``_REC_SHIFTS`` shifts or less): a period that is no whole number of
    samples then returns as closely as its multiples do."""
    lo, hi = int(np.floor(0.85 * lag)), int(np.ceil(1.15 * lag))
    n = len(y) - hi - (1 if segments else 0)
    if n < 1:
        return np.array([np.inf])
    y0 = y[:n:stride]
    step = max(1, -(-(hi - lo + 1) // _REC_SHIFTS))
    d = np.full(len(y0), np.inf)
    best = np.full(len(y0), lo)
    for s in range(lo, hi + 1, step):
        ds = _sq(y[s : s + n : stride] - y0)
        if step == 1:
            if segments:  # the segment to the next sample: the foot of the perpendicular, clipped to it
                ab = y[s + 1 : s + 1 + n : stride] - y[s : s + n : stride]
                u = np.clip(np.einsum("ij,ij->i", y0 - y[s : s + n : stride], ab) / np.maximum(_sq(ab), 1e-300), 0.0, 1.0)
                ds = _sq(y[s : s + n : stride] + u[:, None] * ab - y0)
            d = np.minimum(d, ds)
            continue
        better = ds < d
        d = np.where(better, ds, d)
        best = np.where(better, s, best)
    if step > 1:
        idx = np.arange(0, n, stride)
        for o in range(1 - step, step):
            if o:
                d = np.minimum(d, _sq(y[idx + np.clip(best + o, lo, hi)] - y0))
    return np.sqrt(d)


def estimate_period(x: np.ndarray, name: str = "demo") -> float:
    """Rough period in samples: the shortest autocorrelation peak the path spatially returns at. O(T log T).

    The return checks run on the path decimated to 512-1023 samples a (shortest candidate) period, from at most
    ``_REC_STARTS`` evenly spread starts: they only choose among the autocorrelation peaks.
    Each standardised joint counts by its share of variance that is not sample-to-sample noise
    (``_signal_weights``): a joint that only jitters would return equally well at every lag and blur
    a half period's mismatch in the others (a quadruped's abduction joints against its hips and knees)."""
    y = _standardise(x) * _signal_weights(x)
    t = len(y)
    n = 1 << int(np.ceil(np.log2(2 * t)))
    f = np.fft.rfft(y, n, axis=0)
    ac = np.fft.irfft(np.sum(np.abs(f) ** 2, axis=1), n)[:t]
    ac = ac / np.maximum(np.arange(t, 0, -1), 1)
    ac = ac / ac[0]
    # The first dip below zero (or the first minimum) separates the zero-lag peak from the period peak.
    below = np.flatnonzero(ac[1:] < 0.0)
    start = below[0] + 1 if len(below) else int(np.argmin(ac[1 : t // 2])) + 1
    hi = t - max(4, t // 20)
    i = np.arange(max(start, 1), hi - 1)
    peaks = i[(ac[i] >= ac[i - 1]) & (ac[i] >= ac[i + 1]) & (ac[i] >= 0.3)][:_MAX_PEAKS]
    if not len(peaks):
        raise InputError(f"{name}: no detectable period (the signal never repeats); record several full periods of a repeating motion")
    # Sub-harmonic peaks (P/2) do not return to the same place; multiples (2P) return no better than P.
    # A lag is judged only over as many starts as 1.5 periods leave at the period itself (0.35 of it):
    # a 3.5-loop camera track had 3 starts left at 3P, all at rest before the motion, and pixels that
    # repeat exactly made their median 0.
    peaks = peaks[t - np.ceil(1.15 * peaks) >= _MIN_STARTS * peaks]
    if not len(peaks):
        raise InputError(f"{name}: fewer than 1.5 periods recorded; record at least 1.5 (better 4+) loops")
    q = max(1, int(peaks[0] // _MAX_PERIOD_SAMPLES))
    yq = y[::q]
    stride = max(1, -(-len(yq) // _REC_STARTS))
    # The shortest lag whose return is as good as the best's but for noise: the noise floor is in every lag's
    # median (r^2 ~ best^2 + mismatch^2), so what it does not explain, sqrt(r^2 - best^2), is held to 0.6 x
    # best + 0.05. A margin on r itself (1.5 x best) grew with the floor past a quadruped's half-stride mismatch.
    def shortest(segments):
        rec = [float(np.median(recurrence(yq, L / q, stride, segments))) for L in peaks]
        best = min(rec)
        ok = [L for L, r in zip(peaks, rec) if np.sqrt(max(r * r - best * best, 0.0)) <= 0.6 * best + 0.05]
        return ok[0] if ok else peaks[0]  # none: a lag of a sample or two left no segment to return to

    # Returns to the samples first; where they pass over the shortest lag, to the polyline through them: at a
    # period that is no whole number of samples the nearest sample sits up to half a step from the return,
    # and a multiple of the period can return exactly (clean pixel tracks).
    first = shortest(False)
    return float(first if first == peaks[0] else shortest(True))


def _forward_mean(a, w):
    """mean(a[i : i + w]) for each i (no zero padding: edges must not look quiet)."""
    c = np.concatenate([[0.0], np.cumsum(a)])
    i = np.arange(len(a))
    j = np.minimum(i + w, len(a))
    return (c[j] - c[i]) / (j - i)


def _cut_loops(y, t0, p, near=np.inf):
    """Fractional sample times (>= t0) where the path returns closest to a reference state.

    The reference is taken mid-recording, where the path is surely on its cycle, and
    returns are searched forwards and backwards from it, one per loop, as long as the
    path comes back within ``near`` (standardised units)."""
    t_ref = max(t0, (t0 + len(y)) // 2 - int(p) // 2)
    d = _sq(y - y[t_ref])

    def refine(j):
        if 0 < j < len(y) - 1:
            a, b, c = d[j - 1], d[j], d[j + 1]
            den = a - 2 * b + c
            if den > 1e-12:
                return j + float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
        return float(j)

    def best(lo, hi):
        """The return in [lo, hi] clipped to the data; None if it sits on a clipped edge."""
        lo_c, hi_c = max(lo, t0), min(hi, len(y) - 1)
        if hi_c - lo_c < 2:
            return None
        j = lo_c + int(np.argmin(d[lo_c : hi_c + 1]))
        if (j == lo_c and lo_c != lo) or (j == hi_c and hi_c != hi) or d[j] > near**2:
            return None  # no true return there (clipped window, or still settling in)
        return refine(j)

    fwd = [float(t_ref)]
    while (j := best(int(np.floor(fwd[-1] + 0.7 * p)), int(np.ceil(fwd[-1] + 1.3 * p)))) is not None:
        fwd.append(j)
    back = []
    first = fwd[0]
    while (j := best(int(np.floor(first - 1.3 * p)), int(np.ceil(first - 0.7 * p)))) is not None:
        back.append(j)
        first = j
    return np.array(back[::-1] + fwd)


def _fit_loops(x, cuts, t0, drop=None, keep=None):
    """Per-loop time-uniform phases, then one Fourier fit over all loops (over the rows in ``keep``)."""
    durations = np.diff(cuts)
    p_mean = float(durations.mean())
    t = np.arange(len(x), dtype=float)
    phase = np.full(len(x), np.nan)
    k = np.searchsorted(cuts, t, side="right") - 1  # cuts[k] <= t < cuts[k + 1]
    inside = (k >= 0) & (k < len(durations))
    ki = k[inside]
    phase[inside] = 2 * np.pi * (t[inside] - cuts[ki]) / durations[ki]
    tail = np.flatnonzero(t >= cuts[-1])
    frac = (t[tail] - cuts[-1]) / p_mean
    phase[tail[frac < 1.0]] = 2 * np.pi * frac[frac < 1.0]
    head = np.flatnonzero((t < cuts[0]) & (t >= t0))
    frac = (cuts[0] - t[head]) / p_mean
    phase[head[frac < 1.0]] = 2 * np.pi * (1.0 - frac[frac < 1.0])
    use = np.isfinite(phase)
    if drop is not None:
        use &= ~drop
    fit = use if keep is None else use & keep
    coef, rms = cyc.fit_fourier(phase[fit], x[fit], max_harmonics=int(min(40, p_mean / 3)))
    return coef, rms, phase, use


class _Stages:
    """A one-line progress note on stderr, shown only once extraction has taken ``_PROGRESS_AFTER_S``."""

    def __init__(self, name, rows, total):
        self.bar = tqdm(total=total, desc=f"{name}: extracting the cycle from {rows} samples", unit="stage",
                        delay=_PROGRESS_AFTER_S, leave=False, file=sys.stderr, disable=False)

    def __call__(self):
        self.bar.update(1)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.bar.close()


def extract_cycle(x: np.ndarray, rate: float, name: str = "demo") -> CycleFit:
    """Average the loops of a validated demo [T, D] into one smooth cycle."""
    if not (rate > 0 and np.isfinite(rate)):
        raise InputError(f"--rate must be a positive number of samples per second, got {rate}")
    with _Stages(name, len(x), 5) as stage:
        return _extract(x, rate, name, stage)


def _extract(x, rate, name, stage):
    p = estimate_period(x, name)
    stage()
    if p < 8:
        raise InputError(f"{name}: only {p:.1f} samples a period; record at a higher rate (20+ samples a period)")
    q = max(1, int(p // _MAX_PERIOD_SAMPLES))  # decimation: 512-1023 samples a period are plenty
    if q > 1:
        x, p, rate = x[::q], p / q, rate / q
    y = _standardise(x)
    # Transient: the stretch at the start whose state the path does not come back to a loop later.
    e = recurrence(y[: _HEAD_ROWS + int(np.ceil(1.15 * p))], p)
    w = max(1, int(p) // 10)
    e_s = _forward_mean(e, w)
    thr = 2.0 * float(np.median(e_s)) + 0.05
    ok = np.flatnonzero(e_s < thr)
    t0 = int(ok[0]) if len(ok) else 0
    # A return's nearest sample can sit up to half a step from the reference: count that too, or a
    # recording whose spatial recurrence is exact (pixel coordinates from a camera, which repeat
    # exactly, median e 0) but whose samples fall at other phases each loop has no return at all.
    step = float(np.median(np.linalg.norm(np.diff(y, axis=0), axis=1)))
    near = 3.0 * float(np.median(e)) + 0.05 + 0.5 * step
    stage()
    cuts = _cut_loops(y, t0, p, near)
    loops = len(cuts) - 1
    if loops >= 1:  # second pass with the measured mean loop
        cuts = _cut_loops(y, t0, float(np.mean(np.diff(cuts))), near)
        loops = len(cuts) - 1
    p_mean = float(np.mean(np.diff(cuts))) if loops else p
    if len(x) / p_mean < 1.5:
        raise InputError(f"{name}: only {len(x) / p_mean:.2f} periods recorded; record at least 1.5 (better 4+) loops")
    if loops < 1:
        raise InputError(f"{name}: no complete loop after the {t0 / rate:.2f} s transient; record more loops")
    stage()
    keep = None if len(x) <= _FIT_SAMPLES else np.random.default_rng(0).random(len(x)) < _FIT_SAMPLES / len(x)
    coef, rms, phase, use = _fit_loops(x, cuts, t0, keep=keep)
    # The transient's tail and glitches show as outliers of the first fit: drop them and refit.
    w = max(1, int(p_mean) // 10)
    head = min(len(x), int(1.5 * p_mean) + w)
    fitted = use if keep is None else use & keep
    rows = fitted.copy()
    rows[:head] |= use[:head]
    resid = np.full(len(x), np.nan)
    resid[rows] = np.linalg.norm(x[rows] - cyc.evaluate(coef, phase[rows]), axis=1)
    med = np.nanmedian(resid[fitted])
    bad = resid > 3.0 * med
    # Where the smoothed residual stays high in the first loops, the path is still settling in.
    r_s = _forward_mean(np.where(np.isfinite(resid[:head]), resid[:head], 1e6 * med), w)
    settled = np.flatnonzero(r_s[: int(1.5 * p_mean)] <= 2.0 * med)
    lead = int(settled[0]) if len(settled) else 0
    if lead > t0 + 1 and (len(x) - lead) / p_mean >= 1.0:
        t0 = lead
        cuts = _cut_loops(y, t0, p_mean, near)
        loops = len(cuts) - 1
    stage()
    if loops >= 1:
        coef, rms, phase, use = _fit_loops(x, cuts, t0, drop=bad, keep=keep)
        p_mean = float(np.mean(np.diff(cuts)))
    stage()
    c = cyc.Cycle(coef=coef, period=p_mean / rate)
    size = cyc.size(c)
    return CycleFit(cycle=c, loops=loops, transient_s=t0 / rate, noise=rms / size, harmonics=cyc.n_harmonics(coef))


def check_planar_simple(c: cyc.Cycle, name: str = "demo", n: int = 512, allow_turns: bool = False):
    """A 2-D cycle that crosses itself cannot be an autonomous planar limit cycle.

    ``allow_turns``: let pass the crossings of tiny loops at a sharp turn (noise at a pointed tip, which
    ``cpgjax.rounding`` undoes); a true crossing (a figure eight) is refused either way."""
    pts = cyc.sample(c, n)
    a, b = pts, np.roll(pts, -1, axis=0)
    d = b - a
    scale = max(cyc.size(pts), 1e-300)  # the parallel-segment test is relative: any units

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    # Segment i vs segment j: proper intersection test, skipping neighbours.
    ai, di = a[:, None], d[:, None]
    aj, dj = a[None], d[None]
    den = cross(di, dj)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = cross(aj - ai, dj) / den
        u = cross(aj - ai, di) / den
    idx = np.arange(n)
    sep = np.abs(idx[:, None] - idx[None])
    sep = np.minimum(sep, n - sep)
    hit = (np.abs(den) > 1e-15 * scale**2) & (s > 0) & (s < 1) & (u > 0) & (u < 1) & (sep > 1) & (idx[:, None] < idx[None])
    pairs = np.argwhere(hit)
    if not len(pairs):
        return
    nr = proximity.nearness(c.coef)
    turns = [proximity.pair_is_turn(nr, 2 * np.pi * i / n, 2 * np.pi * j / n) for i, j in pairs[:16]]
    k = next((k for k, t in enumerate(turns) if not t), None)
    if k is None and allow_turns:
        return
    i, j = pairs[0 if k is None else k]
    pt = a[i] + s[i, j] * d[i]
    if k is None:
        raise InputError(
            f"{name}: the averaged 2-D cycle makes a tiny loop at a sharp turn near phase {2 * np.pi * i / n:.2f} rad "
            f"({pt[0]:.4g}, {pt[1]:.4g}): its strokes there run closer than the recording's noise and the fit's "
            "rounding could not undo it: record that turn a little wider or with less noise"
        )
    raise InputError(
        f"{name}: the 2-D cycle crosses itself near ({pt[0]:.4g}, {pt[1]:.4g}); a self-crossing path cannot be "
        "the limit cycle of an autonomous planar CPG: record it with a third joint or as separate non-crossing loops"
    )
