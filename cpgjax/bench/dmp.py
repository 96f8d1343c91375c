"""The rhythmic DMP peer: ``pydmps.DMPs_rhythmic`` (Ijspeert, Nakanishi, Schaal; pydmps by
T. DeWolf), handed one period of the recording cut by cpgjax's own period estimate.

The DMP is clocked: its canonical system is a phase that advances at a fixed rate (one period =
2 pi canonical time units = the demo's period in seconds); per joint a critically damped spring
(ay = 25, by = ay / 4, pydmps' defaults) pulls y towards the goal (the period's mid-range) and a
forcing term, a normalised sum of ``n_bfs`` von Mises basis functions of the phase, is fitted to
the period by ``imitate_path`` (pydmps, unchanged). A push of y decays through the spring and the
output returns to its *time-indexed* trajectory: the phase never learns of the push.

``imitate_path`` is used as pydmps ships it: it differentiates the period numerically with a zero
velocity prepended at its first sample (a kink where the period starts; the recording's loops are
not smoothed or averaged first), which is part of what the peer is.

Rollouts for the cycle and the steps-per-second figure go through pydmps' own ``step``. The
perturbed tracks (many starts) use :func:`step_batch`, the same update vectorised over starts
(tested equal to pydmps' ``step`` to 1e-12).
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from cpgjax.errors import InputError


def _pydmps():
    try:
        from pydmps.dmp_rhythmic import DMPs_rhythmic  # optional peer (the bench extra): refused in one line if missing
    except ImportError:
        raise InputError("the DMP peer needs pydmps: pip install -e '.[bench]'") from None
    return DMPs_rhythmic


class DMPFit(NamedTuple):
    dmp: object  # the fitted pydmps.DMPs_rhythmic
    period: float  # seconds per canonical 2 pi
    steps: int  # DMP steps per period
    dt: float  # seconds per DMP step
    seconds: float  # imitate_path wall time
    cut: tuple  # (first, last) sample of the recording handed in


def fit(x: np.ndarray, rate: float, period: float, t0: int, n_bfs: int, steps_per_period: int = 200) -> DMPFit:
    """Fit DMPs_rhythmic(n_dmps=D, n_bfs) to one period of recording x [T, D]: samples t0 .. t0 + round(period
    * rate) (both ends, so the period closes), stretched over the canonical 2 pi (= ``period`` seconds)."""
    cls = _pydmps()
    x = np.asarray(x, float)
    p = int(round(period * rate))
    if p < 4:
        raise InputError(f"one period is only {p} samples; the DMP needs more")
    if t0 + p >= len(x):
        t0 = max(0, len(x) - p - 1)
    seg = x[t0 : t0 + p + 1]
    # pydmps steps int(2 pi / dt) times per period: nudge dt so that the float division lands on steps.
    dt_c = 2 * np.pi / steps_per_period * (1 - 1e-12)
    dmp = cls(n_dmps=x.shape[1], n_bfs=int(n_bfs), dt=dt_c)
    if dmp.timesteps != steps_per_period:  # pragma: no cover - float rounding guard
        raise RuntimeError(f"pydmps took {dmp.timesteps} steps a period, not {steps_per_period}")
    t = time.perf_counter()
    dmp.imitate_path(y_des=seg.T.copy())
    secs = time.perf_counter() - t
    return DMPFit(dmp=dmp, period=float(period), steps=steps_per_period, dt=float(period) / steps_per_period,
                  seconds=secs, cut=(int(t0), int(t0 + p)))


class DMPTrack(NamedTuple):
    y: np.ndarray  # [n + 1, D] positions (row 0: the start)
    dy: np.ndarray  # [n + 1, D] canonical-time velocities
    x: np.ndarray  # [n + 1] canonical phase


def rollout(f: DMPFit, n: int) -> DMPTrack:
    """n steps of pydmps' own ``step`` from its reset state (y0, dy = 0, phase 1.0 as pydmps starts)."""
    d = f.dmp
    d.reset_state()
    ys, dys, xs = [d.y.copy()], [d.dy.copy()], [d.cs.x]
    for _ in range(int(n)):
        y, dy, _ = d.step()
        ys.append(y.copy())
        dys.append(dy.copy())
        xs.append(d.cs.x)
    return DMPTrack(np.array(ys), np.array(dys), np.array(xs))


def steps_per_second(f: DMPFit, n: int = 2000) -> float:
    """pydmps' ``step`` (one start, Python), steps per second."""
    d = f.dmp
    d.reset_state()
    t = time.perf_counter()
    for _ in range(int(n)):
        d.step()
    return n / (time.perf_counter() - t)


def step_batch(f: DMPFit, y: np.ndarray, dy: np.ndarray, x: np.ndarray):
    """pydmps' ``DMPs.step`` (tau = 1, no error coupling, no external force) for many states at once:
    y, dy [B, D], x [B] -> the next (y, dy, x)."""
    d = f.dmp
    x = x + d.dt  # CanonicalSystem.step_rhythmic
    psi = np.exp(d.h[None, :] * (np.cos(x[:, None] - d.c[None, :]) - 1.0))  # DMPs_rhythmic.gen_psi
    force = (psi @ d.w.T) / np.sum(psi, axis=1, keepdims=True)  # front term 1 (rhythmic)
    ddy = d.ay * (d.by * (d.goal - y) - dy) + force
    dy = dy + ddy * d.dt
    y = y + dy * d.dt
    return y, dy, x


def run_batch(f: DMPFit, y: np.ndarray, dy: np.ndarray, x: np.ndarray, n: int) -> np.ndarray:
    """Positions [B, n + 1, D] of n steps from many states (row 0: the starts)."""
    out = np.empty((len(y), int(n) + 1, y.shape[1]))
    out[:, 0] = y
    for k in range(int(n)):
        y, dy, x = step_batch(f, y, dy, x)
        out[:, k + 1] = y
    return out
