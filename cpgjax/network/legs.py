"""The Laikago leg CPGs: one hip/knee CPG per leg, fitted from the mocap loop (../shared/data/mocap/laikago_walk.npy).

The clip is 21 frames at 16 Hz (1.3125 s) of 12 columns (abduction, hip, knee for FR, FL, RR, RL),
and each leg takes *two* strides in it, not quite alike: the 2-D hip/knee loop of the whole clip
runs round twice and crosses itself, which no autonomous planar CPG can follow (``cpgjax fit``
refuses it). So each leg's demo is made as asked (the loop tiled, 0.5 % noise, extracted at
16 Hz) and its extracted cycle is then *folded*: the even harmonics of the two-stride cycle are
the stride the two have in common (their average), one stride of period 0.656 s, a simple loop
the leg CPG is fitted to (:func:`stride_cycle`).

Phase origins. A unit's phase 0 is where its learned cycle is nearest its demo's phase 0, which
differs from leg to leg; :func:`origins` puts each leg's phase 0 at the same event instead, the
hip's largest angle, so a gait's lags are the legs' lags between like events.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import demonstration, fit
from cpgjax.errors import InputError
from cpgjax.network.gaits import LEGS

RATE = 16.0  # Hz, the clip's frame rate
HIP, KNEE = 1, 2  # column offsets within a leg's (abduct, hip, knee)
DEFAULT_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data", "mocap", "laikago_walk.npy")


class LegFit(NamedTuple):
    model: object  # the leg's fitted Model (hip, knee), one stride
    demo: np.ndarray  # [T, 2] the tiled, noisy two-stride recording it came from (rad)
    cycle_fit: demonstration.CycleFit  # the folded (one-stride) cycle it was fitted to


def read(path: str | None = None) -> np.ndarray:
    """The clip [21, 12] (rad); one line if it is missing or not that array."""
    path = DEFAULT_PATH if path is None else path
    if not os.path.isfile(path):
        raise InputError(f"Laikago loop {path!r} not found; give the path of laikago_walk.npy")
    a = np.load(path, allow_pickle=False)
    if a.ndim != 2 or a.shape[1] != 12 or not np.all(np.isfinite(a)):
        raise InputError(f"{path!r} is not the Laikago loop: expected [frames, 12] finite angles, got {a.shape}")
    return a.astype(np.float64)


def leg_demo(clip: np.ndarray, leg: str, loops: int = 4, noise: float = 0.005, seed: int = 0) -> np.ndarray:
    """[loops * frames, 2]: a leg's hip and knee columns tiled ``loops`` times, Gaussian noise of ``noise``
    x the loop's size (bounding-box diagonal) added."""
    i = LEGS.index(leg)
    loop = clip[:, [3 * i + HIP, 3 * i + KNEE]]
    size = float(np.linalg.norm(loop.max(0) - loop.min(0)))
    rng = np.random.default_rng(seed + i)
    return np.tile(loop, (loops, 1)) + noise * size * rng.standard_normal((loops * len(loop), 2))


def stride_cycle(cf: demonstration.CycleFit, name: str = "leg") -> demonstration.CycleFit:
    """Fold a two-stride cycle into its common stride: the even harmonics, re-indexed, half the period."""
    coef = cf.cycle.coef
    k = cyc.n_harmonics(coef)
    keep = [0] + [j for h in range(2, k + 1, 2) for j in (2 * h - 1, 2 * h)]
    stride = cyc.Cycle(coef=coef[keep], period=cf.cycle.period / 2)
    demonstration.check_planar_simple(stride, name)
    return cf._replace(cycle=stride, loops=2 * cf.loops, harmonics=cyc.n_harmonics(stride.coef))


def fit_leg(clip: np.ndarray, leg: str, config=None, seed: int = 0, loops: int = 4, noise: float = 0.005) -> LegFit:
    demo = leg_demo(clip, leg, loops, noise, seed)
    cf = stride_cycle(demonstration.extract_cycle(demonstration.validate(demo, leg), RATE, leg), leg)
    res = fit.fit_cycle(cf, RATE, config=config, seed=seed, name=leg)
    return LegFit(model=res.model, demo=demo, cycle_fit=cf)


def fit_legs(clip: np.ndarray, config=None, seed: int = 0, loops: int = 4, noise: float = 0.005) -> list[LegFit]:
    """The four leg CPGs, in LEGS order."""
    return [fit_leg(clip, leg, config, seed, loops, noise) for leg in LEGS]


def origins(units) -> np.ndarray:
    """[N] rad: each unit's phase at its hip's largest angle on its learned cycle (the cycle's first column)."""
    out = []
    for u in units:
        hip = np.asarray(u.cycle, np.float64)[:, 0] * float(u.cpg.scale[0])
        out.append(2 * np.pi * int(np.argmax(hip)) / len(hip))
    return np.array(out)


def recorded_lags(clip: np.ndarray) -> np.ndarray:
    """[4] the clip's own stride lags behind FR (fractions of a stride) between hip maxima: the gait recorded."""
    f = np.fft.rfft(clip[:, [3 * i + HIP for i in range(4)]], axis=0)
    # The stride's fundamental is the clip's second harmonic; its phase marks each leg's hip swing.
    ph = np.angle(f[2])
    return np.mod(-(ph - ph[0]) / (2 * np.pi), 1.0)  # a lag L delays the harmonic by 2 pi L
