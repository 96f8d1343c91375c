"""The mentor: a scripted puppeteer who moves the hand-held control so the
puppet's palm draws a closed path, filmed by the puppet's camera (seed Fig. 1,
"a human puppeteer moves the marionette freely").

The puppeteer watches the palm (the marker's exact projection stands in for
the puppeteer's eyes; the camera video is what the imitator gets) and plays
the control like a person does: it lifts, shifts and tilts the cross bar
(``x``, ``z`` and a roll about the camera axis), each frame looking a moment
ahead on a copy of the physics (a receding-horizon visual servo,
``imitation.puppeteer``), so the drawn loop keeps the path's shape at the
path's pace.

The path is placed where the imitator can follow it (``imitation.placement``):
``reachable_region`` films the palm at the borders of the imitator's active
servo range, and ``place_path`` scales and centres the shape inside that
region with a margin. The imitator's servos stay reeled out (slack) while the
mentor plays.

Two limbs: the puppeteer holds a control in each hand, one per arm (the
right one is the left one's mirror image). The right palm draws the mirror
image of the left palm's path (``place_paths``), ``lag`` of a period behind,
and every frame one Gauss-Newton step over both controls' poses aims both
palms at once. Where the controls cannot place the palms exactly, the film
shows what they really drew, and that is what the imitator copies.

The performance is filmed to mp4 by ``imitation.video``.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from cpgjax.errors import InputError
from cpgjax.imitation.mentor_config import MentorConfig, default_config
# The pieces, under the names callers have always used.
from cpgjax.imitation.placement import mirror_u, place_path, place_paths, reachable_region, shape_loop  # noqa: F401
from cpgjax.imitation.puppeteer import Puppeteer, mirror_pose
from cpgjax.imitation.video import VideoWriter, film  # noqa: F401
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


class Performance(NamedTuple):
    """n limbs: palm pixels are (u, v) per limb, concatenated in limb order."""

    uv: np.ndarray  # [T, 2n] exact palm pixels of each filmed frame
    target: np.ndarray  # [T, 2n] the path points the puppeteer aimed at
    control: np.ndarray  # [T, 5n] each control's (x, y, z, roll, yaw) per frame
    path: np.ndarray  # [M, 2n] one loop of the placed paths, px
    rate: float  # frames per second


def path_point(path: np.ndarray, period: float, t: float) -> np.ndarray:
    """The loop ``path`` [M, 2n] at time t (s), interpolated linearly and
    periodically; before the loop starts (t < 0), its first point."""
    n_path = len(path)
    s = max(t, 0.0) / period * n_path
    i = int(np.floor(s))
    f = s - i
    return (1 - f) * path[i % n_path] + f * path[(i + 1) % n_path]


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
    dt = env.config.control_dt
    rate = 1.0 / dt
    active = list(env.config.active)
    command = np.asarray(env.commands(np.zeros(len(active))), np.float64)  # imitator's strings reeled out
    command[active] = 0.0
    data = menv.mj_reset_to(env, command)
    start = np.asarray(config.bar_start, np.float64)
    c = np.concatenate([start if limb.side > 0 else mirror_pose(start) for limb in limbs])
    pup = Puppeteer(env, config, command, limbs)
    c = pup.take_up_slack(data, c)
    n_lead = int(round(config.lead_in * rate))
    n_film = int(round(config.loops * config.period * rate))
    h = config.horizon
    uv, tg, ctl = [], [], []
    for k in range(-n_lead, n_film):
        t = k * dt
        c = pup.act(data, c, path_point(path, config.period, t + max(1, h // 2) * dt), path_point(path, config.period, t + h * dt))
        pup.frame(data, c)
        if k >= 0:
            uv.append(pup.palms(data))
            tg.append(path_point(path, config.period, t + dt))
            ctl.append(c.copy())
            if on_frame is not None:
                on_frame(data)
    uv = np.asarray(uv)
    if not np.all(np.isfinite(uv)):
        raise InputError("the mentor's puppet went unstable (non-finite palm position): use a slower period or a smaller path")
    return Performance(uv, np.asarray(tg), np.asarray(ctl), path, rate)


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
