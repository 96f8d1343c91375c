"""The recordings every peer is run on: the shapes, the iflow loops, the mocap walking loops and the user's files.

- the shapes (the smooth ellipse, bean and heart, and ``shapes.CORNER_SHAPES``): noisy 5-loop recordings with a
  start-up transient;
- the iflow loops: demo 0 of each file, as recorded;
- the mocap walking loops: one gait cycle tiled 5 times, 0.5 % noise, a settling start-up transient;
- any ``.npy`` / ``.csv`` the user passes (``user_demo``).
"""
from __future__ import annotations

import json
import os
import re
from typing import NamedTuple

import numpy as np

from cpgjax import demonstration, shapes

SMOOTH_SHAPES = ("ellipse", "bean", "heart")
SHAPE_NOISE = 0.01  # smooth shapes: sensor noise, fraction of the size
CORNER_NOISE = 0.005  # corner shapes: half that, so the corners are not lost in the noise
IFLOW = ("IShape", "OShape", "RShape", "SShape", "Drums")
MOCAP = (("walk2d", "humanoid3d_walk", (0, 1)), ("walk3d", "humanoid3d_walk", (0, 1, 2)),
         ("walk6d", "humanoid3d_walk", (0, 1, 2, 3, 4, 5)),
         ("laikago8d", "laikago_walk", (1, 2, 4, 5, 7, 8, 10, 11)), ("laikago12d", "laikago_walk", tuple(range(12))))
MOCAP_LOOPS = 5
MOCAP_NOISE = 0.005
QUICK = ("heart", "IShape0", "walk2d")
QUICK_FALLBACK = ("heart", "star", "teardrop")
QUICK_VDP = ("heart",)  # ``--quick`` runs the Van der Pol base on its first demo only (two fits fewer: ~30 s on 2 cores)


class Demo(NamedTuple):
    name: str
    x: np.ndarray  # [T, D]
    rate: float
    source: str  # shape | iflow | mocap | user
    note: str = ""
    path: str | None = None  # the user's file
    period: float | None = None  # the known period (s), where the source states one (mocap clips)


def data_dir() -> str:
    """$CPGJAX_DATA, else the shared data folder beside the repository (``../shared/data``)."""
    env = os.environ.get("CPGJAX_DATA")
    if env:
        return env
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # cpgjax/
    return os.path.normpath(os.path.join(root, "..", "..", "shared", "data"))


def shape_demo(name: str, seed: int) -> Demo:
    noise = SHAPE_NOISE if name in SMOOTH_SHAPES else CORNER_NOISE
    x = shapes.make_demo(name, loops=5, noise=noise, seed=seed)
    return Demo(name, x, 100.0, "shape", f"5 loops of {name}, {noise:.1%} noise, start-up transient, 2 % loop-to-loop period jitter")


def mocap_demo(name: str, path: str, cols, seed: int) -> Demo:
    loop = np.load(path)[:, list(cols)].astype(float)
    with open(os.path.splitext(path)[0] + ".json") as f:
        meta = json.load(f)
    rate = float(meta["rate_hz"])
    rng = np.random.default_rng(seed)
    x = np.tile(loop, (MOCAP_LOOPS, 1))
    size = float(np.linalg.norm(loop.max(0) - loop.min(0)))
    t = np.arange(len(x), dtype=float)
    off = rng.standard_normal(loop.shape[1])
    off = 0.3 * size * off / np.linalg.norm(off)
    x = x + off * np.exp(-t / (0.5 * len(loop) / 3.0))[:, None]  # starts 30 % of the size off, settles in ~half a loop
    x = x + MOCAP_NOISE * size * rng.standard_normal(x.shape)
    return Demo(name, x, rate, "mocap", f"{os.path.basename(path)} columns {list(cols)}: one gait cycle tiled {MOCAP_LOOPS}x, "
                                        f"{MOCAP_NOISE:.1%} noise, start-up transient", None,
                float(meta.get("period_s", len(loop) / rate)))


def iflow_demos(data: str, notes: list[str]) -> list[Demo]:
    """Demo 0 of each iflow file under ``data/iflow``; what is missing is noted in ``notes``."""
    iflow = os.path.join(data, "iflow")
    if not os.path.isdir(iflow):
        notes.append(f"iflow data not found at {iflow}: the iflow demos are skipped")
        return []
    demos = []
    for name in IFLOW:
        p = os.path.join(iflow, f"{name}.npy")
        if os.path.exists(p):
            demos.append(Demo(f"{name}0", np.load(p)[0].astype(float), 100.0, "iflow", f"iflow {name}.npy demo 0, as recorded", p))
        else:
            notes.append(f"iflow {name}.npy not found in {iflow}: skipped")
    return demos


def mocap_demos(data: str, seed: int, notes: list[str]) -> list[Demo]:
    """The mocap walking loops under ``data/mocap``; what is missing is noted in ``notes``."""
    mocap = os.path.join(data, "mocap")
    if not os.path.isdir(mocap):
        notes.append(f"mocap data not found at {mocap}: the mocap demos are skipped")
        return []
    demos = []
    for k, (name, stem, cols) in enumerate(MOCAP):
        p = os.path.join(mocap, f"{stem}.npy")
        if os.path.exists(p) and os.path.exists(os.path.join(mocap, f"{stem}.json")):
            demos.append(mocap_demo(name, p, cols, seed=200 + seed + k))
        else:
            notes.append(f"mocap {stem}.npy/.json not found in {mocap}: {name} skipped")
    return demos


def quick_pick(demos: list[Demo], notes: list[str]) -> list[Demo]:
    """The ``--quick`` three: ``QUICK`` where available, shapes of ``QUICK_FALLBACK`` standing in."""
    have = {d.name: d for d in demos}
    pick = [have[n] for n in QUICK if n in have]
    for n in QUICK_FALLBACK:
        if len(pick) >= 3:
            break
        if n in have and have[n] not in pick:
            pick.append(have[n])
    if len(pick) < len(QUICK):
        notes.append(f"--quick: {', '.join(n for n in QUICK if n not in have)} not available; shapes stand in")
    return pick


def suite(quick: bool = False, data: str | None = None, seed: int = 0) -> tuple[list[Demo], list[str]]:
    """The default demos (``quick``: 3 of them) and notes on what was skipped."""
    data = data or data_dir()
    notes: list[str] = []
    demos = [shape_demo(s, seed=100 + seed + k) for k, s in enumerate(SMOOTH_SHAPES + tuple(shapes.CORNER_SHAPES))]
    demos += iflow_demos(data, notes)
    demos += mocap_demos(data, seed, notes)
    if quick:
        demos = quick_pick(demos, notes)
    return demos, notes


def user_demo(path: str, rate: float) -> Demo:
    rec = demonstration.read(path)
    r = rec.rate or rate
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", os.path.splitext(os.path.basename(path))[0]) or "demo"
    note = f"{path}, {r:g} Hz" + (f" ({rec.source})" if rec.source else ("" if rec.rate else " (--rate)"))
    return Demo(name, rec.data, float(r), "user", note, path)
