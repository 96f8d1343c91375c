"""The mentor: a scripted puppeteer who moves the hand-held control so the
puppet's palm draws a closed path, filmed by the puppet's camera (seed Fig. 1,
"a human puppeteer moves the marionette freely").

The puppeteer watches the palm (the marker's exact projection stands in for
the puppeteer's eyes; the camera video is what the imitator gets) and plays
the control like a person does: it lifts, shifts and tilts the cross bar
(``x``, ``z`` and a roll about the camera axis). Each frame it thinks one
moment ahead: "if I held the bar here for the next ``horizon`` frames, where
would the palm go?", tries that on a copy of the physics for the current pose
and for small nudges of each control, and takes one damped Gauss-Newton step
toward the path's points at mid-horizon and horizon (receding-horizon visual
servoing). Looking ahead compensates the arm's swing lag, so the drawn loop
keeps the path's shape at the path's pace.

The path is placed where the imitator can follow it: ``reachable_region``
films the palm at the borders of the imitator's active servo range, and
``place_path`` scales and centres the shape inside that region with a margin.
The imitator's servos stay reeled out (slack) while the mentor plays.

Two limbs: the puppeteer holds a control in each hand, one per arm (the
right one is the left one's mirror image). The right palm draws the mirror
image of the left palm's path (``place_paths``), ``lag`` of a period behind,
and every frame one Gauss-Newton step over both controls' poses aims both
palms at once. Where the controls cannot place the palms exactly, the film
shows what they really drew, and that is what the imitator copies.
"""
from __future__ import annotations

import os
from typing import Callable, NamedTuple

import mujoco
import numpy as np

from cpgjax import files, shapes
from cpgjax.errors import InputError
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


class MentorConfig(NamedTuple):
    shape: str = "heart"  # a 2-D shape of cpgjax.shapes, or a .npy/.csv file of [M, 2] points of one loop
    period: float = 4.0  # s per loop
    loops: float = 4.5  # loops filmed (after the lead-in)
    lead_in: float = 4.0  # s the puppeteer spends taking up the strings and reaching the path (not filmed)
    size: float = 0.0  # px, longer side of the drawn path; 0: as large as the reachable region allows x fill
    fill: float = 0.75  # fraction of the largest path that fits the region with the margin
    max_size: float = 90.0  # px cap on the automatic size
    margin: float = 8.0  # px the path keeps from the border of the reachable region
    centre: tuple = ()  # (u, v) px; empty: where the largest path fits
    horizon: int = 12 # frames the puppeteer looks ahead
    damping: float = 0.05  # Gauss-Newton damping (relative to the normal matrix's scale)
    max_speed: float = 0.25  # m/s of the bar (and 2.5 rad/s of its roll)
    bar_start: tuple = (0.16, -0.04, 1.0, 0.0, 0.0)  # (x, y, z, roll, yaw) where the lead-in starts: strings slack
    use_depth: bool = True  # the puppeteer also moves the bar toward / away from the camera ...
    use_yaw: bool = True  # ... and turns it about the vertical
    probe: int = 10  # settles per edge of the servo box when probing the reachable region
    lag: float = 0.0  # two limbs: fraction of a period the right palm runs behind the left (0: mirrored, in step)


def default_config(**overrides) -> MentorConfig:
    return MentorConfig()._replace(**overrides)


class Performance(NamedTuple):
    """n limbs: palm pixels are (u, v) per limb, concatenated in limb order."""

    uv: np.ndarray  # [T, 2n] exact palm pixels of each filmed frame
    target: np.ndarray  # [T, 2n] the path points the puppeteer aimed at
    control: np.ndarray  # [T, 5n] each control's (x, y, z, roll, yaw) per frame
    path: np.ndarray  # [M, 2n] one loop of the placed paths, px
    rate: float  # frames per second


# --- the path and where it can go ----------------------------------------------------


def shape_loop(shape: str, n: int = 512) -> np.ndarray:
    """One loop [n, 2] of a named 2-D shape or of a points file, time-uniform,
    in y-up units (any scale)."""
    phase = 2 * np.pi * np.arange(n) / n
    if os.path.splitext(str(shape))[1].lower() in (".npy", ".csv"):
        from cpgjax import demonstration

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
    from matplotlib.path import Path

    return Path(poly).contains_points(pts)


def place_path(loop, region, config: MentorConfig) -> np.ndarray:
    """Scale and move ``loop`` (y-up units) into pixel coordinates inside the
    ``region`` outline, ``config.margin`` px clear of its border."""
    from cpgjax.cycle import polyline_distance

    p = np.asarray(loop, np.float64) * np.array([1.0, -1.0])  # image rows grow downwards
    p = p - (p.max(0) + p.min(0)) / 2
    p = p / np.max(p.max(0) - p.min(0))  # unit longer side

    def fits(c, s):
        q = c + s * p
        return bool(np.all(_inside(region, q)) and polyline_distance(q, region).min() >= config.margin)

    def largest(c):
        if not fits(c, 1.0):
            return 0.0
        a, b = 1.0, 400.0
        for _ in range(20):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if fits(c, mid) else (a, mid)
        return a

    if config.centre:
        c = np.asarray(config.centre, np.float64)
        if c.shape != (2,):
            raise InputError(f"path centre {config.centre!r} is not (u, v): give two pixel numbers")
        s_max = largest(c)
        size = config.size if config.size > 0 else min(config.fill * s_max, config.max_size)
    else:
        lo, hi = region.min(0), region.max(0)
        grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 25), np.linspace(lo[1], hi[1], 25)), -1).reshape(-1, 2)
        grid = grid[_inside(region, grid)]
        sizes = np.array([largest(c) for c in grid]) if len(grid) else np.zeros(0)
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
        if ok.any():
            score = grid[:, 0] - 0.3 * np.abs(grid[:, 1] - best[1])
            c = grid[ok][int(np.argmax(score[ok]))]
            s_max = float(sizes[ok][int(np.argmax(score[ok]))])
        else:
            c = best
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


# --- the puppeteer -----------------------------------------------------------------------


def _bar_pose(config: MentorConfig, c):
    """Bar pose from (x, y, z, roll about the camera axis, yaw about the vertical)."""
    x, y, z, roll, yaw = c
    qr = np.array([np.cos(roll / 2), 0.0, np.sin(roll / 2), 0.0])
    qy = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q = np.empty(4)
    mujoco.mju_mulQuat(q, qy, qr)
    return (x, y, z), q


def _mirror_pose(c):
    """The mirror image (x -> -x) of a control pose (x, y, z, roll, yaw)."""
    x, y, z, roll, yaw = c
    return np.array([-x, y, z, -roll, -yaw])


class _Puppeteer:
    """Receding-horizon visual servo on a copy of the physics, over the poses
    of all the controls it holds (5 numbers each) and all the palms they move."""

    def __init__(self, env: menv.Env, config: MentorConfig, command, limbs):
        self.env, self.config = env, config
        self.m = env.mj_model
        self.scratch = mujoco.MjData(self.m)
        self.command = np.asarray(command, np.float64)
        self.controls = [limb.control for limb in limbs]
        self.sites = [limb.marker for limb in limbs]
        n = len(limbs)
        self.delta = np.tile([0.002, 0.002, 0.002, 0.02, 0.02], n)  # finite-difference nudges: m, m, m, rad, rad
        self.step_max = np.tile(config.max_speed * env.config.control_dt * np.array([1.0, 1.0, 1.0, 10.0, 10.0]), n)
        self.free = np.tile([1.0, float(config.use_depth), 1.0, 1.0, float(config.use_yaw)], n)
        # Entries of palm k in a (mid-horizon, horizon) residual of all palms.
        self.palm_rows = [np.r_[2 * k: 2 * k + 2, 2 * n + 2 * k: 2 * n + 2 * k + 2] for k in range(n)]

    def pose(self, data, c):
        for k, name in enumerate(self.controls):
            menv.set_mentor(self.m, data, *_bar_pose(self.config, c[5 * k: 5 * k + 5]), control=name)

    def palms(self, data):
        return puppet.project_markers(self.m, data, self.sites)

    def _hold(self, data, c, frames):
        """Palm pixels at mid-horizon and horizon if the controls are held at c."""
        m = self.m
        mujoco.mj_copyData(self.scratch, m, data)
        self.pose(self.scratch, c)
        self.scratch.ctrl[:] = self.command
        out = []
        mid = max(1, frames // 2)
        for f in range(1, frames + 1):
            for _ in range(self.env.substeps):
                mujoco.mj_step(m, self.scratch)
            if f == mid or f == frames:
                out.append(self.palms(self.scratch))
        return np.concatenate(out)

    def act(self, data, c, goal_mid, goal_end):
        h = self.config.horizon
        goal = np.concatenate([goal_mid, goal_end])
        r0 = self._hold(data, c, h) - goal
        free = np.flatnonzero(self.free)
        dl = self.delta[free]
        eye = np.eye(len(c))
        jac = np.stack([(self._hold(data, c + eye[i] * self.delta[i], h) - goal - r0) / self.delta[i] for i in free], 1)
        # Scale the controls to their nudges so metres and radians weigh alike.
        js = jac * dl
        a = js.T @ js
        lam = self.config.damping * (np.trace(a) / len(free) + 1e-9)
        step = np.zeros(len(c))
        step[free] = -np.linalg.solve(a + lam * np.eye(len(free)), js.T @ r0) * dl
        step = np.clip(step, -self.step_max, self.step_max)
        # The linearisation breaks where a string goes slack or taut: a step
        # that predicts worse than standing still is halved, then dropped;
        # each control's step is judged by its own palm, so one arm's string
        # going taut does not hold the other arm back.
        before = self._per_palm(r0)
        kept = np.zeros(len(before), bool)
        for _ in range(3):
            kept |= self._per_palm(self._hold(data, c + step, h) - goal) < before
            if kept.all():
                return c + step
            step = np.where(np.repeat(kept, 5), step, 0.5 * step)
        return c + np.where(np.repeat(kept, 5), step, 0.0)

    def _per_palm(self, r):
        return np.array([np.sum(r[rows] ** 2) for rows in self.palm_rows])


def perform(env: menv.Env, path, config: MentorConfig | None = None, on_frame: Callable | None = None,
            limbs=(puppet.LEFT,)) -> Performance:
    """Play ``path`` [M, 2n] (px, one loop per limb side by side,
    time-uniform) ``config.loops`` times on plain MuJoCo, moving the
    controls of ``limbs``; ``on_frame(data)`` sees each filmed frame."""
    config = default_config() if config is None else config
    if not (config.period > 0 and config.loops > 0 and config.lead_in >= 0 and config.horizon >= 2):
        raise InputError("mentor period and loops must be positive, lead_in >= 0 and horizon >= 2 frames")
    path = np.asarray(path, np.float64)
    if path.ndim != 2 or path.shape[1] != 2 * len(limbs):
        raise InputError(f"mentor path has shape {path.shape}: give [M, {2 * len(limbs)}], (u, v) per limb")
    m = env.mj_model
    dt = env.config.control_dt
    rate = 1.0 / dt
    active = list(env.config.active)
    command = np.asarray(env.commands(np.zeros(len(active))), np.float64)  # imitator's strings reeled out
    command[active] = 0.0
    data = menv.mj_reset_to(env, command)
    n_path = len(path)

    def target(t):
        # Periodic linear interpolation of the loop at time t (s); before the
        # loop starts the puppeteer aims at its first point.
        s = max(t, 0.0) / config.period * n_path
        i = int(np.floor(s))
        f = s - i
        return (1 - f) * path[i % n_path] + f * path[(i + 1) % n_path]

    start = np.asarray(config.bar_start, np.float64)
    c = np.concatenate([start if limb.side > 0 else _mirror_pose(start) for limb in limbs])
    pup = _Puppeteer(env, config, command, limbs)

    def frame(c):
        pup.pose(data, c)
        data.ctrl[:] = command
        for _ in range(env.substeps):
            mujoco.mj_step(m, data)

    # Take up the slack first: with slack strings no move of a control shows,
    # so the puppeteer lifts each control until its palm starts to rise.
    hang = pup.palms(data).reshape(-1, 2)
    lift = np.tile([0.0, 0.0, 0.5 * config.max_speed * dt, 0.0, 0.0], (len(limbs), 1))
    slack = np.ones(len(limbs), bool)
    for _ in range(int(round(3.0 * rate))):
        slack &= np.linalg.norm(pup.palms(data).reshape(-1, 2) - hang, axis=1) <= 2.0
        if not slack.any():
            break
        c = c + (lift * slack[:, None]).reshape(-1)
        frame(c)
    n_lead = int(round(config.lead_in * rate))
    n_film = int(round(config.loops * config.period * rate))
    h = config.horizon
    uv, tg, ctl = [], [], []
    for k in range(-n_lead, n_film):
        t = k * dt
        c = pup.act(data, c, target(t + max(1, h // 2) * dt), target(t + h * dt))
        frame(c)
        if k >= 0:
            uv.append(pup.palms(data))
            tg.append(target(t + dt))
            ctl.append(c.copy())
            if on_frame is not None:
                on_frame(data)
    uv = np.asarray(uv)
    if not np.all(np.isfinite(uv)):
        raise InputError("the mentor's puppet went unstable (non-finite palm position): use a slower period or a smaller path")
    return Performance(uv, np.asarray(tg), np.asarray(ctl), path, rate)


# --- video -----------------------------------------------------------------------------


class VideoWriter:
    """An mp4 (mp4v) written to a temporary file beside ``path`` and renamed
    into place on ``close()``, so a failed run leaves no half-written video."""

    def __init__(self, path: str, fps: float, size: tuple[int, int]):
        import cv2

        self._file = files.atomic_path(path)  # entered here, left by close() or abort()
        self.tmp = self._file.__enter__()
        self.path, self.size = path, tuple(size)
        self._w = cv2.VideoWriter(self.tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self._w.isOpened():
            self.abort()
            raise InputError("OpenCV cannot write mp4 video here (no mp4v encoder): install an OpenCV build with FFmpeg")
        self.frames = 0

    def write(self, rgb: np.ndarray):
        if rgb.shape[1::-1] != self.size:
            raise ValueError(f"frame {rgb.shape} does not match the video size {self.size}")
        self._w.write(np.ascontiguousarray(rgb[:, :, ::-1]))
        self.frames += 1

    def close(self):
        self._w.release()
        self._file.__exit__(None, None, None)

    def abort(self):
        self._w.release()
        err = RuntimeError("video aborted")
        self._file.__exit__(RuntimeError, err, None)  # removes the temporary file, leaves the target as it was

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        if exc_type is None:
            self.close()
        else:
            self.abort()


def film(env: menv.Env, run: Callable, video_path: str, fps: float | None = None, frames: int | None = None, progress=None):
    """Render every frame that ``run(on_frame)`` produces into ``video_path``;
    returns what ``run`` returns. ``progress`` (a tqdm bar) is advanced per frame."""
    fps = 1.0 / env.config.control_dt if fps is None else fps
    with puppet.FrameRenderer(env.mj_model) as r, VideoWriter(video_path, fps, puppet.camera_size(env.mj_model)) as w:
        def on_frame(data):
            w.write(r.render(data))
            if progress is not None:
                progress.update(1)

        return run(on_frame)


def record(env: menv.Env, video_path: str, config: MentorConfig | None = None, progress: Callable | None = None,
           limbs=(puppet.LEFT,), limb_envs=None) -> Performance:
    """Place the shape in the imitator's reach, play it and film it to
    ``video_path`` (mp4, the camera's resolution, the control rate).
    ``progress(stage, total)`` returns a tqdm-like bar (or None).
    ``limb_envs``: one env per limb with that limb's servos active (its
    reach is probed there); default ``(env,)`` for one limb."""
    config = default_config() if config is None else config
    limb_envs = (env,) if limb_envs is None else tuple(limb_envs)
    if len(limb_envs) != len(limbs):
        raise ValueError(f"{len(limb_envs)} limb envs for {len(limbs)} limbs")
    loop = shape_loop(config.shape)
    bar = progress("mentor: probing the imitator's reach", 4 * config.probe * len(limbs)) if progress else None
    regions = [reachable_region(e, config.probe, on_point=bar.update if bar else None) for e in limb_envs]
    if bar:
        bar.close()
    path = place_paths(loop, regions, [limb.side for limb in limbs], puppet.camera_size(env.mj_model)[0], config)
    n = int(round(config.loops * config.period / env.config.control_dt))
    bar = progress("mentor: playing and filming", n) if progress else None
    try:
        perf = film(env, lambda on_frame: perform(env, path, config, on_frame, limbs), video_path, progress=bar)
    finally:
        if bar:
            bar.close()
    return perf
