"""Playing the fitted CPG on the imitator (seed, Section III-C): its output
at the camera rate as servo commands, from starts in the CPG's band, filmed
or projected exactly."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cpg
from cpgjax.basin import in_band, tube_starts
from cpgjax.orbit import as_f32
from cpgjax.errors import InputError
from cpgjax.imitation import progress
from cpgjax.imitation.video import film as film_run
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


def band_starts(model, n: int, key, key_more) -> np.ndarray:
    """``n`` random starts [n, D] in the CPG's band: Halton points on its
    tube, topped up from a slightly narrower tube where too few fall inside."""
    starts = tube_starts(model, n, key, radius=1.0)
    starts = starts[in_band(model, starts)]
    if len(starts) < n:  # Halton points on the margin may round outside it
        more = tube_starts(model, 4 * n, key_more, radius=0.9)
        starts = np.vstack([starts, more[in_band(model, more)]])[:n]
    return starts


def cpg_targets(model, q0, n_frames: int, rate: float, substeps: int) -> np.ndarray:
    """The CPG's output [n_frames, D] at the camera rate from q0 (row 0 = q0),
    ``substeps`` RK4 steps per frame."""
    params = as_f32(model.params)
    run = jax.jit(lambda q: cpg.rollout(params, q, (n_frames - 1) * substeps, jnp.float32(1.0 / (rate * substeps)), "rk4"))
    q = np.asarray(run(jnp.asarray(q0, jnp.float32)), np.float64)[::substeps]
    if not np.all(np.isfinite(q)):
        raise InputError("the fitted CPG diverged when played: refit with more --fit-steps or another --seed")
    return q


def play(env, model, q0, n_frames: int, substeps: int, on_frame=None):
    """Reset the puppet to the servo command q0, play the CPG from q0
    (``on_frame(data)`` after each frame, for filming).
    Returns (servo targets [T, k], exact palm pixels [T, 2n])."""
    rate = 1.0 / env.config.control_dt
    q = cpg_targets(model, q0, n_frames, rate, substeps)
    q = np.clip(q, env.config.low, env.config.high)
    full = np.tile(np.asarray(env.commands(q[0]), np.float64), (len(q), 1))
    full[:, list(env.config.active)] = q
    d = menv.mj_reset_to(env, full[0])
    if on_frame is not None:
        on_frame(d)
    uv = np.vstack([puppet.project_markers(env.mj_model, d, env.config.markers)[None], menv.mj_replay(env, d, full[1:], on_frame=on_frame)])
    return q, uv


def film(env, model, q0, n_frames: int, substeps: int, video: str, show_progress: bool = True):
    """``play`` filmed by the puppet's camera into ``video``; returns what ``play`` does."""
    bar = progress.bar("imitator: playing the CPG and filming", n_frames, show_progress)
    try:
        return film_run(env, lambda on_frame: play(env, model, q0, n_frames, substeps, on_frame), video, progress=bar)
    finally:
        bar.close()
