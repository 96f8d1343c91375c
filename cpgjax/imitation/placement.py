"""Where the mentor's palm draws: one loop of the shape, the region of the image the imitator's servos
can put the palm in (``reachable_region``), and the path scaled and centred inside it with a margin
(``place_path``; for two limbs the right palm's path is the left one's mirror image, ``place_paths``)."""
from __future__ import annotations

import os
from typing import Callable

import numpy as np

from cpgjax import demonstration, shapes
from cpgjax.cycle import polyline_distance
from cpgjax.errors import InputError
from cpgjax.imitation.mentor_config import MentorConfig
from cpgjax.marionette import env as menv


def shape_loop(shape: str, n: int = 512) -> np.ndarray:
    """One loop [n, 2] of a named 2-D shape or of a points file, time-uniform,
    in y-up units (any scale)."""
    phase = 2 * np.pi * np.arange(n) / n
    if os.path.splitext(str(shape))[1].lower() in (".npy", ".csv"):
        pts = demonstration.load(str(shape))
        if pts.shape[1] != 2:
            raise InputError(f"path file {shape!r} has {pts.shape[1]} columns: give [M, 2] points of one closed loop")
        closed = np.vstack([pts, pts[:1]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        t = np.linspace(0, s[-1], n, endpoint=False)
        return np.stack([np.interp(t, s, closed[:, i]) for i in range(2)], 1)
    fn = shapes.get(shape)
    pts = np.asarray(fn(phase))
    if pts.shape[1] != 2:
        raise InputError(f"shape {shape!r} is {pts.shape[1]}-D: the palm draws 2-D paths (heart, bean, ellipse or a [M, 2] file)")
    return pts


def _settle(env: menv.Env, command, frames: int = 20) -> np.ndarray:
    d = menv.mj_reset_to(env, command)
    return menv.mj_replay(env, d, np.tile(command, (frames, 1)))[-1]


def reachable_region(env: menv.Env, n: int = 10, on_point: Callable | None = None) -> np.ndarray:
    """The palm pixels [4n, 2] at the border of the active servo box
    (walked around its four edges): the outline of where the imitator's
    servos can put the palm."""
    if len(env.config.active) != 2:
        raise InputError(f"the reachable region needs exactly 2 active servos, the env has {len(env.config.active)}")
    lo, hi = np.asarray(env.config.low), np.asarray(env.config.high)
    t = np.linspace(0, 1, n, endpoint=False)
    edge = [np.stack([lo[0] + t * (hi[0] - lo[0]), np.full(n, lo[1])], 1),
            np.stack([np.full(n, hi[0]), lo[1] + t * (hi[1] - lo[1])], 1),
            np.stack([hi[0] - t * (hi[0] - lo[0]), np.full(n, hi[1])], 1),
            np.stack([np.full(n, lo[0]), hi[1] - t * (hi[1] - lo[1])], 1)]
    out = []
    for c in np.concatenate(edge):
        full = np.asarray(env.commands(c), np.float64)
        out.append(_settle(env, full))
        if on_point is not None:
            on_point()
    return np.asarray(out)


def _inside(poly, pts):
    from matplotlib.path import Path  # matplotlib (its point-in-polygon test) only when a path is placed

    return Path(poly).contains_points(pts)


def _largest(p: np.ndarray, c, region, margin: float) -> float:
    """The largest scale (px, to within the bisection's 20 halvings) at which the unit path ``p``, centred
    at ``c``, stays inside ``region`` and ``margin`` px clear of its border; 0 where even 1 px does not."""
    def fits(s):
        q = c + s * p
        return bool(np.all(_inside(region, q)) and polyline_distance(q, region).min() >= margin)

    if not fits(1.0):
        return 0.0
    a, b = 1.0, 400.0
    for _ in range(20):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if fits(mid) else (a, mid)
    return a


def _free_centre(p: np.ndarray, region, config: MentorConfig) -> tuple[np.ndarray, float, float]:
    """(centre, largest size there, size drawn) where no centre is given: on a grid over the region."""
    lo, hi = region.min(0), region.max(0)
    grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 25), np.linspace(lo[1], hi[1], 25)), -1).reshape(-1, 2)
    grid = grid[_inside(region, grid)]
    sizes = np.array([_largest(p, c, region, config.margin) for c in grid]) if len(grid) else np.zeros(0)
    if not len(sizes) or sizes.max() <= 0:
        raise InputError("the imitator's servos reach too small a region of the image to draw a path in: widen the active servo range")
    best = grid[int(np.argmax(sizes))]
    s_max = float(sizes.max())
    size = config.size if config.size > 0 else min(config.fill * s_max, config.max_size)
    # Of the places the path fits, the one furthest out (+u, away from the
    # body): the bar's two strings are only 8 cm apart, so the puppeteer
    # cannot fold the forearm up while the upper arm hangs, which is the
    # region's inner side.
    ok = sizes >= size
    if not ok.any():
        return best, s_max, size
    score = grid[:, 0] - 0.3 * np.abs(grid[:, 1] - best[1])
    return grid[ok][int(np.argmax(score[ok]))], float(sizes[ok][int(np.argmax(score[ok]))]), size


def unit_path(loop) -> np.ndarray:
    """``loop`` (y-up units) in image orientation (rows grow downwards), centred on its bounding box's
    centre, its longer side 1: a path at centre c and size s is ``c + s * unit_path(loop)``."""
    p = np.asarray(loop, np.float64) * np.array([1.0, -1.0])
    p = p - (p.max(0) + p.min(0)) / 2
    return p / np.max(p.max(0) - p.min(0))


def place_path(loop, region, config: MentorConfig) -> np.ndarray:
    """Scale and move ``loop`` (y-up units) into pixel coordinates inside the
    ``region`` outline, ``config.margin`` px clear of its border."""
    p = unit_path(loop)
    if config.centre:
        c = np.asarray(config.centre, np.float64)
        if c.shape != (2,):
            raise InputError(f"path centre {config.centre!r} is not (u, v): give two pixel numbers")
        s_max = _largest(p, c, region, config.margin)
        size = config.size if config.size > 0 else min(config.fill * s_max, config.max_size)
    else:
        c, s_max, size = _free_centre(p, region, config)
    if s_max <= 0 or size > s_max + 1e-9:
        raise InputError(f"a {size:.0f} px path at {np.round(c).tolist()} leaves the region the imitator's servos reach "
                         f"(at most {s_max:.0f} px there): give a smaller --size or another centre")
    return c + size * p


def mirror_u(pts, width: int) -> np.ndarray:
    """Pixels mirrored about the image's vertical midline, u -> W - 1 - u:
    the camera looks along the puppet's plane of symmetry, so this maps the
    left arm's side of the image onto the right arm's."""
    p = np.array(pts, np.float64)
    p[..., 0] = width - 1 - p[..., 0]
    return p


def place_paths(loop, regions, sides, width: int, config: MentorConfig) -> np.ndarray:
    """One loop per limb, side by side [M, 2n]. The first limb's path is
    placed in its region by ``place_path``; every other limb draws the mirror
    image (``sides``: +1 left, -1 right), at the mirrored place and size
    where its own region allows that, else placed afresh in it, and
    ``config.lag`` of a period behind."""
    placed, first = [], None
    for region, side in zip(regions, sides):
        flip = (lambda q: mirror_u(q, width)) if side < 0 else (lambda q: np.asarray(q, np.float64))
        seen = flip(region)  # the region as the left arm would see it
        if first is None:
            p = place_path(loop, seen, config)
            first = p
        else:
            same = config._replace(centre=tuple((first.max(0) + first.min(0)) / 2), size=float(np.max(first.max(0) - first.min(0))))
            try:
                p = place_path(loop, seen, same)
            except InputError:
                p = place_path(loop, seen, config._replace(centre=()))
            p = np.roll(p, int(round(config.lag * len(p))), axis=0)
        placed.append(flip(p))
    return np.hstack(placed)
