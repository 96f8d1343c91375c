"""Imitation end to end (seed Fig. 1): from a camera video of the mentor's
puppet to a CPG that makes the imitator's palm draw the same loop.

    summary = imitate("mentor.mp4", default_config(), "out/")

``limbs="both"`` does the same for both palms at once: each palm carries a
marker of its own colour, the visual path is 4-D (left u, v, right u, v),
each arm babbles and learns its own inverse model (the arms hang from a
fixed torso and do not interact), and one 4-D CPG drives all four servos.
Every stage below runs once per limb or once over all limbs' columns.

Stages (each with a progress bar):
1. track the palm marker(s) in the video (one colour prototype per marker
   from 50 renders of the imitator's own marker under random lighting, as
   the seed does);
2. extract and average the periodic visual path (``demonstration.extract_cycle``);
3. per arm, babble along its palm's path on a batch of MJX puppets and train
   the inverse model of the best finished trail (``babbling``);
4. map one period of the visual path, time-uniform, to servo commands and fit
   the CPG on a few loops of it (``fit.fit``);
5. reset the imitator to a random start in the CPG's band and play the CPG's
   output at the camera rate, filming it; track that video and compare its
   settled loop and period with the mentor's;
6. replay from ``basin_starts`` more random band starts (no filming: exact
   projection) and count how many settle within one period.

Outputs in ``out_dir``: ``cpg.npz``, ``inverse.npz`` (``inverse_right.npz``
too for both limbs), ``report.json``, ``report.md``, ``fig8.png``,
``babbling.png``, ``mentor.mp4``, ``imitator.mp4`` and ``side_by_side.mp4``.
Nothing is cached between runs.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab
from cpgjax.imitation import mentor as mt


class PipelineConfig(NamedTuple):
    puppet: str | None = None  # MJCF of the imitator (and of the filmed mentor); None: the built-in marionette
    marker_rgb: tuple = (0.85, 0.05, 0.05)  # the (left) palm marker's colour (a saturated colour found nowhere else)
    marker_rgb_right: tuple = (0.05, 0.15, 0.9)  # the right palm marker's colour (limbs "both")
    limbs: str = "left"  # the limbs that imitate: "left" (the seed's left arm) or "both" arms
    colour_samples: int = 50  # renders of the marker under random lighting for the colour prototype
    max_missing: float = 0.25  # largest fraction of frames the marker may be missing from
    babble: bab.BabbleConfig = bab.BabbleConfig(batch=8, trials=700)
    inverse_candidates: int = 2  # finished trails whose inverse models are tried; the best reprojection wins
    inverse_width: int = 32
    inverse_steps: int = 3000
    motor_loops: int = 5  # loops of the motor path the CPG is fitted on
    motor_harmonics: int = 8  # the motor loop is low-passed to this many Fourier harmonics
    fit_width: int = 64
    fit_steps: int = 3000
    cpg_substeps: int = 4  # RK4 steps of the CPG per camera frame
    imitator_loops: float = 4.5  # loops filmed from the random start
    basin_starts: int = 10  # further random band starts checked for settling
    basin_loops: float = 3.0  # loops each of those is played
    settle_tol: float = 0.05  # a loop has settled once the palm stays this close (fraction of path size) to the steady loop
    frame_every: float = 0.4  # s between the Fig. 8 shots
    seed: int = 0
    progress: bool = True  # tqdm bars on stderr


def default_config(**overrides) -> PipelineConfig:
    return PipelineConfig()._replace(**overrides)


# --- small helpers at the edges ----------------------------------------------------------


def _bar(config: PipelineConfig, desc: str, total: int | None):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not config.progress, file=sys.stderr, leave=True, dynamic_ncols=True)


def save_inverse(path: str, inv: bab.InverseModel):
    """The inverse model as .npz: standardisation and the MLP's float32 layers."""
    arrays = {k: np.asarray(getattr(inv, k), np.float64) for k in ("x_mean", "x_std", "y_mean", "y_std")}
    for layer, p in inv.params.items():
        for name, a in p.items():
            arrays[f"params/{layer}/{name}"] = np.asarray(a, np.float32)
    with files.atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def load_inverse(path: str) -> bab.InverseModel:
    if not os.path.isfile(path):
        raise InputError(f"inverse model file {path!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        params: dict = {}
        for k, v in arrays.items():
            if k.startswith("params/"):
                _, layer, name = k.split("/")
                params.setdefault(layer, {})[name] = v
        return bab.InverseModel(params, arrays["x_mean"], arrays["x_std"], arrays["y_mean"], arrays["y_std"])
    except Exception as e:
        raise InputError(f"inverse model file {path!r} is unreadable or incomplete ({type(e).__name__}): run the pipeline again") from None


def check_video(video: str, expect_size) -> int:
    """Fail fast on a video the pipeline cannot use; returns its frame count."""
    import cv2

    if not os.path.isfile(video):
        raise InputError(f"no video file at {video}: pass the path of a recorded video")
    cap = cv2.VideoCapture(str(video))
    try:
        ok, bgr = cap.read() if cap.isOpened() else (False, None)
        if not ok:
            raise InputError(f"OpenCV cannot read a frame of {video}: is it a video in a format FFmpeg reads?")
        if bgr.shape[1::-1] != tuple(expect_size):
            raise InputError(f"{video} is {bgr.shape[1]}x{bgr.shape[0]} but the imitator's camera is "
                             f"{expect_size[0]}x{expect_size[1]}: film the mentor with the same camera")
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def track(video: str, prototypes, expect_size, config: PipelineConfig, desc: str) -> np.ndarray:
    """Track [T, 2n] of n markers in a video, one colour prototype each
    ((u, v) per marker, side by side), NaN pairs where one was not found."""
    import cv2

    from cpgjax.vision import marker

    if not os.path.isfile(video):
        raise InputError(f"no video file at {video}: pass the path of a recorded video")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(f"OpenCV cannot open {video}: is it a video in a format FFmpeg reads?")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    out = []
    bar = _bar(config, desc, n)
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            if bgr.shape[1::-1] != tuple(expect_size):
                raise InputError(f"{video} is {bgr.shape[1]}x{bgr.shape[0]} but the imitator's camera is "
                                 f"{expect_size[0]}x{expect_size[1]}: film the mentor with the same camera")
            rgb = bgr[:, :, ::-1]
            row = []
            for proto in prototypes:
                uv = marker.detect(rgb, proto)
                row.extend((np.nan, np.nan) if uv is None else uv)
            out.append(row)
            bar.update(1)
    finally:
        bar.close()
        cap.release()
    if not out:
        raise InputError(f"{video} holds no readable frames: is it a video file? record it again")
    return np.asarray(out, np.float64)


_RGB_OPTION = {"left": "--marker-rgb", "right": "--marker-rgb-right"}


def fill_gaps(uv: np.ndarray, video: str, max_missing: float, names=("left",)) -> np.ndarray:
    """Linear interpolation over the frames where a marker was not found
    (marker k: columns 2k, 2k + 1; ``names`` the limbs in that order)."""
    t = np.arange(len(uv))
    out = np.empty((len(uv), 2 * len(names)))
    for k, name in enumerate(names):
        pair = uv[:, 2 * k: 2 * k + 2]
        bad = ~np.all(np.isfinite(pair), axis=1)
        what = "palm marker" if len(names) == 1 else f"{name} palm marker"
        if bad.all():
            hint = "" if len(names) == 1 else " (a video of one palm: imitate it with --limbs left)"
            raise InputError(f"no {what} found in any of the {len(uv)} frames of {video}: "
                             f"check {_RGB_OPTION.get(name, '--marker-rgb')} matches the marker's colour{hint}")
        if bad.mean() > max_missing:
            raise InputError(f"the {what} is missing from {bad.mean():.0%} of the frames of {video} (at most {max_missing:.0%} allowed): film it in view")
        good = ~bad
        out[:, 2 * k: 2 * k + 2] = np.stack([np.interp(t, t[good], pair[good, i]) for i in range(2)], 1)
    return out


def prototypes_of(env, config: PipelineConfig) -> list:
    """One colour prototype per marker the env observes, from renders of the
    imitator's own markers."""
    from cpgjax.marionette import env as menv
    from cpgjax.marionette import puppet
    from cpgjax.vision import marker

    lo, hi = np.asarray(env.config.low), np.asarray(env.config.high)
    d = menv.mj_reset_to(env, np.asarray(env.commands(0.5 * (lo + hi)), np.float64))
    return [marker.prototype_from_samples(puppet.marker_colour_samples(env.mj_model, d, n=config.colour_samples, seed=config.seed, site=s))
            for s in env.config.markers]


def limbs_of(config: PipelineConfig) -> tuple:
    from cpgjax.marionette import puppet

    if config.limbs not in puppet.LIMBS:
        raise InputError(f"--limbs {config.limbs!r} is not available: give one of {', '.join(puppet.LIMBS)}")
    return puppet.LIMBS[config.limbs]


def check_colours(config: PipelineConfig):
    """Two markers need colours the detector tells apart: chromaticities
    further apart than twice its candidate radius."""
    from cpgjax.vision import marker

    chroma = [np.asarray(c, float) / max(float(np.sum(c)), 1e-9) for c in (config.marker_rgb, config.marker_rgb_right)]
    gap, need = float(np.linalg.norm(chroma[0] - chroma[1])), 2 * marker.Detector(np.zeros(3)).max_distance
    if gap < need:
        raise InputError(f"--marker-rgb and --marker-rgb-right are too alike for the detector (chromaticity {gap:.2f} apart, "
                         f"it needs {need:.2f}): give the two palms clearly different colours")


def make_env(config: PipelineConfig, limbs=None):
    """The env over ``limbs`` (default: the config's): their servos active,
    each arm over the default servo range, their palm markers observed."""
    from cpgjax.marionette import env as menv

    limbs = limbs_of(config) if limbs is None else tuple(limbs)
    d = menv.default_config()
    return menv.make(menv.EnvConfig(marker_rgb=tuple(config.marker_rgb), marker_rgb_right=tuple(config.marker_rgb_right),
                                    active=sum((limb.servos for limb in limbs), ()), markers=tuple(limb.marker for limb in limbs),
                                    low=tuple(d.low) * len(limbs), high=tuple(d.high) * len(limbs)), path=config.puppet)


def make_envs(config: PipelineConfig):
    """(limbs, env of all of them, [env of each limb alone]): the imitator
    plays and is filmed on the first, each arm babbles on its own."""
    limbs = limbs_of(config)
    if len(limbs) == 1:
        env = make_env(config, limbs)
        return limbs, env, [env]
    check_colours(config)
    return limbs, make_env(config, limbs), [make_env(config, (limb,)) for limb in limbs]


def limb_cycle(c: cyc.Cycle, k: int) -> cyc.Cycle:
    """Limb k's palm loop out of a cycle of all palms side by side."""
    return cyc.Cycle(c.coef[:, 2 * k: 2 * k + 2], c.period)


def limb_fit(cf, k: int):
    """Limb k's part of a ``CycleFit`` of all palms side by side."""
    return cf._replace(cycle=limb_cycle(cf.cycle, k))


# --- the comparison -----------------------------------------------------------------------


def compare(mentor_cycle: cyc.Cycle, uv: np.ndarray, rate: float, steady_from: int, name: str, fitted=None) -> dict:
    """The imitator's visual path against the mentor's averaged loop: nRMSE
    (RMS distance of the steady samples to the mentor's loop) and Hausdorff
    (both ways between the imitator's averaged loop and the mentor's), as
    fractions of the mentor loop's size (bounding-box diagonal), and the
    period from ``extract_cycle`` on the imitator's path (or from
    ``fitted``, that path's ``CycleFit`` if already extracted)."""
    from cpgjax import demonstration

    ref = cyc.sample(mentor_cycle, 1024)
    size = cyc.size(mentor_cycle)
    steady = uv[steady_from:]
    d = cyc.polyline_distance(steady, ref)
    cf = demonstration.extract_cycle(demonstration.validate(uv, name), rate, name) if fitted is None else fitted
    loop = cyc.sample(cf.cycle, 1024)
    haus = max(cyc.polyline_distance(loop, ref).max(), cyc.polyline_distance(ref, loop).max())
    return {"nrmse": float(np.sqrt(np.mean(d**2)) / size), "hausdorff": float(haus / size),
            "max_distance": float(d.max() / size), "period_s": float(cf.cycle.period),
            "period_error": float(abs(cf.cycle.period - mentor_cycle.period) / mentor_cycle.period),
            "loops": int(cf.loops), "size_px": float(cyc.size(cf.cycle))}


def settle_time(uv: np.ndarray, steady_loop: np.ndarray, tol_px: float, rate: float) -> float:
    """Seconds until the palm stays within ``tol_px`` of the steady loop for
    the rest of the run (inf if it never does)."""
    d = cyc.polyline_distance(uv, steady_loop)
    out = np.flatnonzero(d > tol_px)
    if len(out) == 0:
        return 0.0
    if out[-1] == len(uv) - 1:
        return float("inf")
    return float((out[-1] + 1) / rate)


# --- playing the CPG on the puppet -----------------------------------------------------


def cpg_targets(model, q0, n_frames: int, rate: float, substeps: int) -> np.ndarray:
    """The CPG's output [n_frames, D] at the camera rate from q0 (row 0 = q0)."""
    import jax
    import jax.numpy as jnp

    from cpgjax import cpg
    from cpgjax.basin.reference import as_f32

    params = as_f32(model.params)
    run = jax.jit(lambda q: cpg.rollout(params, q, (n_frames - 1) * substeps, jnp.float32(1.0 / (rate * substeps)), "rk4"))
    q = np.asarray(run(jnp.asarray(q0, jnp.float32)), np.float64)[::substeps]
    if not np.all(np.isfinite(q)):
        raise InputError("the fitted CPG diverged when played: refit with more --fit-steps or another --seed")
    return q


def play(env, model, q0, n_frames: int, config: PipelineConfig, on_frame=None):
    """Reset the puppet to the servo command q0, play the CPG from q0.
    Returns (servo targets [T, k], exact palm pixels [T, 2n])."""
    from cpgjax.marionette import env as menv

    rate = 1.0 / env.config.control_dt
    q = cpg_targets(model, q0, n_frames, rate, config.cpg_substeps)
    q = np.clip(q, env.config.low, env.config.high)
    full = np.tile(np.asarray(env.commands(q[0]), np.float64), (len(q), 1))
    full[:, list(env.config.active)] = q
    d = menv.mj_reset_to(env, full[0])
    if on_frame is not None:
        on_frame(d)
        uv = np.vstack([mt.puppet.project_markers(env.mj_model, d, env.config.markers)[None], menv.mj_replay(env, d, full[1:], on_frame=on_frame)])
    else:
        uv = np.vstack([mt.puppet.project_markers(env.mj_model, d, env.config.markers)[None], menv.mj_replay(env, d, full[1:])])
    return q, uv


def motor_loop(visual: cyc.Cycle, inverse_models, lows, highs, n_loop: int, harmonics: int) -> np.ndarray:
    """One period of the motor path [n_loop, 2n], time-uniform: each arm's
    inverse model on its palm's part of the visual loop, clipped to the arm's
    servo range, then low-passed to ``harmonics`` Fourier harmonics."""
    phase = 2 * np.pi * np.arange(n_loop) / n_loop
    uv = cyc.evaluate(visual, phase)
    motor = np.hstack([np.clip(bab.predict(inv, uv[:, 2 * k: 2 * k + 2]), lo, hi)
                       for k, (inv, lo, hi) in enumerate(zip(inverse_models, lows, highs))])
    # The MLP can put a small kink where the visual loop turns sharply (the
    # heart's notch): a few harmonics keep the motor loop smooth and its band open.
    coef, _ = cyc.fit_fourier(phase, motor, max_harmonics=harmonics)
    return cyc.evaluate(coef, phase)


# --- figures and the side-by-side video ----------------------------------------------------


def _read_frames(video: str, indices) -> list:
    import cv2

    want = set(int(i) for i in indices)
    cap = cv2.VideoCapture(video)
    out, i = {}, 0
    while want - set(out):
        ok, bgr = cap.read()
        if not ok:
            break
        if i in want:
            out[i] = bgr[:, :, ::-1].copy()
        i += 1
    cap.release()
    return [out[i] for i in sorted(want) if i in out]


def _montage(frames, box, cols: int):
    (u0, v0), (u1, v1) = box
    tiles = [f[v0:v1, u0:u1] for f in frames]
    rows = int(np.ceil(len(tiles) / cols))
    h, w = tiles[0].shape[:2]
    img = np.full((rows * h + (rows - 1) * 3, cols * w + (cols - 1) * 3, 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        img[r * (h + 3): r * (h + 3) + h, c * (w + 3): c * (w + 3) + w] = t
    return img


_SERVO_LABELS = {"lelbow": "left elbow", "lhand": "left hand", "relbow": "right elbow", "rhand": "right hand"}


def fig8(path_png, mentor_video, imitator_video, mentor_start, imitator_start, period, rate, every, box,
         model, q_play, mentor_uv, imitator_uv, names=("left",), servos=((0, 1),)):
    """The seed's Fig. 8: mentor and imitator shots every ``every`` s over one
    period, side by side; below, per limb the palm's loops in the image, the
    motor action played, and per limb the motor action embedded in the CPG
    (its two servos' plane of the CPG's space). ``mentor_uv`` [M, 2n],
    ``imitator_uv`` [T, 2n], ``q_play`` [T, 2n]; ``servos`` per limb the
    actuator indices (for the labels)."""
    import matplotlib.pyplot as plt

    from cpgjax import basin, plots
    from cpgjax.marionette import puppet

    n = len(names)
    many = n > 1
    n_shots = max(2, int(round(period / every)))
    step = every * rate
    m_frames = _read_frames(mentor_video, [mentor_start + round(k * step) for k in range(n_shots)])
    i_frames = _read_frames(imitator_video, [imitator_start + round(k * step) for k in range(n_shots)])
    cols = int(np.ceil(n_shots / (2 * n)))  # more limbs: wider shots, so more rows of them
    width = 2 * (2 * n + 1)  # grid columns: two per bottom panel
    fig = plt.figure(figsize=(14 * (2 * n + 1) / 3, 9.5))
    gs = fig.add_gridspec(2, width, height_ratios=[1.15, 1])
    for j, (frames, title) in enumerate(((m_frames, "mentor (scripted puppeteer)"), (i_frames, "imitator (CPG on the servos)"))):
        ax = fig.add_subplot(gs[0, j * width // 2: (j + 1) * width // 2])
        if frames:
            ax.imshow(_montage(frames, box, cols))
        ax.set_title(f"{title}: shots every {every:g} s", fontsize="medium")
        ax.axis("off")
    labels = [[_SERVO_LABELS.get(puppet.SERVOS[i], puppet.SERVOS[i]) for i in limb] for limb in servos]
    for k, name in enumerate(names):
        ax = fig.add_subplot(gs[1, 2 * k: 2 * k + 2])
        ref_k, im_k = mentor_uv[:, 2 * k: 2 * k + 2], imitator_uv[:, 2 * k: 2 * k + 2]
        ax.plot(*np.vstack([ref_k, ref_k[:1]]).T, color="tab:blue", lw=2, label="mentor (averaged loop)")
        ax.plot(*im_k.T, color="tab:red", lw=0.8, label="imitator (tracked, steady)")
        ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_xlabel("u, px")
        ax.set_ylabel("v, px")
        ax.legend(fontsize="small")
        ax.set_title(f"{name} palm in the camera image" if many else "palm in the camera image")
    ax = fig.add_subplot(gs[1, 2 * n: 2 * n + 2])
    t = np.arange(len(q_play)) / rate
    for i, lab in enumerate([f"{lab} servo" for limb in labels for lab in limb][: q_play.shape[1]]):
        ax.plot(t, 100 * q_play[:, i], label=lab)
    ax.set_xlabel("time from the random start, s")
    ax.set_ylabel("string reeled in, cm")
    ax.legend(fontsize="small")
    ax.set_title("motor action played by the CPG")
    demo = cyc.sample(model.cycle, 512)
    ref = basin.reference_cycle(model)
    for k, name in enumerate(names):
        ax = fig.add_subplot(gs[1, 2 * (n + 1 + k): 2 * (n + 2 + k)])
        a, b = 2 * k, 2 * k + 1
        ax.plot(100 * np.r_[demo[:, a], demo[:1, a]], 100 * np.r_[demo[:, b], demo[:1, b]], color="tab:blue", lw=2, label="motor path (inverse model)")
        ax.plot(100 * ref[:, a], 100 * ref[:, b], color="tab:orange", lw=1.2, label="CPG limit cycle")
        ax.plot(100 * q_play[:, a], 100 * q_play[:, b], color="tab:red", lw=0.7, alpha=0.8, label="from the random start")
        ax.plot(100 * q_play[0, a], 100 * q_play[0, b], "o", color="tab:red", ms=4)
        ax.set_xlabel(f"{labels[k][0]}, cm")
        ax.set_ylabel(f"{labels[k][1]}, cm")
        ax.legend(fontsize="small")
        ax.set_title(f"{name} arm's motor action in the {model.dim}-D CPG" if many else "motor action embedded in the CPG")
    fig.suptitle("cpgjax imitation (seed Fig. 8 analog)" + (f": {' and '.join(names)} palms" if many else ""))
    fig.tight_layout()
    plots.savefig(fig, path_png)


def babbling_figure(path_png, runs):
    """Per arm (a row each): the babbling trails over the puppet's picture,
    and the chosen inverse models' reprojection errors along the path.
    ``runs``: (name, env, log, chosen, errors) per arm."""
    import matplotlib.pyplot as plt

    from cpgjax import plots
    from cpgjax.marionette import env as menv
    from cpgjax.marionette import puppet

    many = len(runs) > 1
    fig, axes = plt.subplots(len(runs), 2, figsize=(13, 5 * len(runs)), squeeze=False)
    for ax, (name, env, log, chosen, errors) in zip(axes, runs):
        cfg = log.config
        n_used = cfg.start_trials + int(log.trials_used[chosen])
        last = log.command[chosen, n_used - 1]
        d = menv.mj_reset_to(env, np.asarray(env.commands(last), np.float64))
        frame = puppet.render(env.mj_model, d)
        ax[0].imshow(frame)
        ax[0].plot(*np.vstack([log.path, log.path[:1]]).T, "c-", lw=2, label="desired visual path")
        for b in range(log.command.shape[0]):
            n_b = cfg.start_trials + int(log.trials_used[b])
            keep = log.accepted[b, cfg.start_trials:n_b]
            trail = np.vstack([log.start_marker[b][None], log.marker[b, cfg.start_trials:n_b][keep]])
            ax[0].plot(*trail.T, "-", lw=1.2 if b == chosen else 0.5, color="y" if b == chosen else ("w" if log.done[b] else "0.5"),
                       label="chosen trail" if b == chosen else None)
            ax[0].plot(*log.start_marker[b], "o", ms=3, color="w")
        allpts = np.vstack([log.path, log.start_marker])
        lo, hi = allpts.min(0) - 30, allpts.max(0) + 30
        ax[0].set_xlim(lo[0], hi[0])
        ax[0].set_ylim(hi[1], lo[1])
        ax[0].legend(loc="lower left", fontsize=8)
        ax[0].set_title(f"{f'{name} arm ' if many else ''}babbling: {int(log.done.sum())}/{len(log.done)} random starts swept the path "
                        f"(chosen: puppet {chosen}, {int(log.trials_used[chosen])} trials)", fontsize="medium")
        for b, e in errors.items():
            ax[1].plot(e, label=f"puppet {b}: mean {e.mean():.2f}, max {e.max():.2f} px")
        ax[1].set_xlabel("path point")
        ax[1].set_ylabel("reprojection error, px")
        ax[1].legend(fontsize=8)
        ax[1].set_title(f"{name} arm's inverse model: path -> servos -> simulated palm" if many else "inverse model: path -> servos -> simulated palm")
    fig.tight_layout()
    plots.savefig(fig, path_png)


def side_by_side(out_path: str, left: str, right: str, labels=("mentor", "imitator")):
    """Both videos frame by frame next to each other (as long as the shorter)."""
    import cv2

    a, b = cv2.VideoCapture(left), cv2.VideoCapture(right)
    fps = a.get(cv2.CAP_PROP_FPS) or 20.0
    writer = None
    try:
        while True:
            oa, fa = a.read()
            ob, fb = b.read()
            if not (oa and ob):
                break
            frame = np.hstack([fa, fb])[:, :, ::-1]
            frame = np.ascontiguousarray(frame)
            for k, lab in enumerate(labels):
                cv2.putText(frame, lab, (10 + k * fa.shape[1], 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
            if writer is None:
                writer = mt.VideoWriter(out_path, fps, (frame.shape[1], frame.shape[0]))
            writer.write(frame)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        a.release()
        b.release()
    if writer is not None:
        writer.close()


# --- the pipeline --------------------------------------------------------------------


def _report_md(s: dict) -> str:
    im, gt, bs = s["imitator_tracked"], s["imitator_exact"], s["basin"]
    t = s["targets"]
    palms = s.get("palms", {})
    ok = lambda b: "met" if b else "NOT met"
    bab_of = s["babbling"] if palms else {"": s["babbling"]}
    loop = "averaged visual loop" + (f" ({' and '.join(palms)} palms, {2 * len(palms)}-D)" if palms else "")
    sizes = "".join(f"; {name} palm loop {p['size_px']:.1f} px" for name, p in s["mentor"].get("palms", {}).items())
    rows = []
    for name, p in palms.items():
        pi, pg = p["imitator_tracked"], p["imitator_exact"]
        rows += [f"| {name} palm: nRMSE (of its loop size) | {pi['nrmse']:.2%} | {pg['nrmse']:.2%} |",
                 f"| {name} palm: period | {pi['period_s']:.3f} s ({pi['period_error']:.2%} off) | {pg['period_s']:.3f} s ({pg['period_error']:.2%} off) |"]
    return "\n".join([
        "# cpgjax imitation report",
        "",
        f"Mentor video `{s['mentor_video']}`: {s['mentor']['frames']} frames at {s['rate']:g} FPS; "
        f"{loop} of {s['mentor']['loops']} loops, period {s['mentor']['period_s']:.3f} s, "
        f"size {s['mentor']['size_px']:.1f} px (bounding-box diagonal){sizes}.",
        *[f"Babbling{f', {name} arm' if name else ''}: {b['finished']}/{b['batch']} random starts swept the path "
          f"within {b['trials']} trials; chosen puppet {b['chosen']} "
          f"(reprojection mean {b['reprojection_mean_px']:.2f} px, max {b['reprojection_max_px']:.2f} px)." for name, b in bab_of.items()],
        f"CPG: {s['cpg']['dim']}-D, period {s['cpg']['period_s']:.3f} s, fitted in {s['cpg']['fit_seconds']:.1f} s.",
        "",
        f"| imitator vs mentor (steady loops{', all palms' if palms else ''}) | tracked in imitator.mp4 | exact projection |",
        "|---|---|---|",
        f"| nRMSE (of mentor loop size) | {im['nrmse']:.2%} | {gt['nrmse']:.2%} |",
        f"| Hausdorff (of size) | {im['hausdorff']:.2%} | {gt['hausdorff']:.2%} |",
        f"| period | {im['period_s']:.3f} s ({im['period_error']:.2%} off) | {gt['period_s']:.3f} s ({gt['period_error']:.2%} off) |",
        *rows,
        "",
        f"Random band starts: {bs['settled']}/{bs['n']} settled within one period "
        f"(settle times, periods: {', '.join('inf' if not np.isfinite(x) else f'{x:.2f}' for x in bs['settle_periods'])}).",
        f"*Settled* means: from that time on the palm{'s' if palms else ''} (exact projection"
        f"{', as one point of the joint path' if palms else ''}) stay{'' if palms else 's'} within {s['settle_tol']:.0%} of the "
        f"mentor loop's size of the imitator's own steady visual loop (its last two loops from the filmed run).",
        "",
        f"Targets: nRMSE <= 5 %{' (all palms and each)' if palms else ''}: {ok(t['nrmse'])}; period within 2 %: {ok(t['period'])}; "
        f">= 9 of 10 starts settle within one period: {ok(t['settle'])}.",
        f"Wall time: {s['seconds']:.0f} s.",
        "",
    ])


class ArmRun(NamedTuple):
    """One arm's babbling and the inverse model chosen from it."""

    log: bab.BabbleLog
    finished: np.ndarray  # puppets that swept the path
    chosen: int  # the puppet whose inverse model reprojects best
    errors: dict  # puppet -> reprojection error along the path [P], px
    inverse: bab.InverseModel


def learn_arm(key, env, visual, config: PipelineConfig, name: str | None = None) -> ArmRun:
    """Babble along the palm's visual path [M, 2] on ``env`` (that arm's
    servos active, its marker observed) and train the inverse models of the
    fastest finished trails; the best reprojection wins."""
    arm = f", {name} arm" if name else ""
    bar = _bar(config, f"babbling{arm} ({config.babble.batch} puppets x {config.babble.trials} trials, MJX)", 1)
    log = bab.babble(key, env, visual, config.babble)
    bar.update(1)
    bar.close()
    finished = np.flatnonzero(log.done)
    if len(finished) == 0:
        raise InputError(f"babbling{f' of the {name} arm' if name else ''} swept the path from none of {config.babble.batch} random starts "
                         f"within {config.babble.trials} trials: raise --babble-trials or --babble-batch")
    cand = finished[np.argsort(log.trials_used[finished], kind="stable")][: max(1, config.inverse_candidates)]
    bar = _bar(config, f"inverse model{arm} (fit + reprojection)", len(cand))
    models, errors = {}, {}
    for b in cand:
        inv = bab.fit_inverse(log, puppet_index=int(b), width=config.inverse_width, steps=config.inverse_steps)
        errors[int(b)] = np.linalg.norm(bab.reprojection(env, inv, log.path, log.config.settle_frames) - log.path, axis=1)
        models[int(b)] = inv
        bar.update(1)
    bar.close()
    chosen = min(errors, key=lambda b: errors[b].mean())
    return ArmRun(log, finished, chosen, errors, models[chosen])


def _babbling_summary(run: ArmRun, config: PipelineConfig) -> dict:
    e = run.errors[run.chosen]
    return {"batch": int(config.babble.batch), "trials": int(config.babble.trials), "finished": int(len(run.finished)),
            "trials_used": run.log.trials_used.tolist(), "chosen": int(run.chosen),
            "reprojection_mean_px": float(e.mean()), "reprojection_max_px": float(e.max()),
            "reprojection_max_pct": float(100 * e.max() / bab.path_size(run.log.path))}


# What `cpgjax imitate` / `cpgjax demo` write into their output folder (inverse*.npz: one inverse model per limb).
OUTPUT_FILES = ("mentor.mp4", "imitator.mp4", "side_by_side.mp4", "fig8.png", "babbling.png", "cpg.npz", "report.json",
                "report.md", "inverse*")


def inverse_file(k: int, name: str) -> str:
    """The first limb's inverse model is ``inverse.npz``, the others' ``inverse_<limb>.npz``."""
    return "inverse.npz" if k == 0 else f"inverse_{name}.npz"


def imitate(video_path: str, config: PipelineConfig | None = None, out_dir: str = "cpgjax-imitation") -> dict:
    """Learn the mentor's palm loop(s) in ``video_path`` and reproduce them
    with a CPG on the imitator; writes everything to ``out_dir`` and returns
    the summary (also ``report.json``)."""
    import jax

    from cpgjax import demonstration, fit, model as model_io
    from cpgjax.basin import in_band, tube_starts
    from cpgjax.marionette import puppet

    config = default_config() if config is None else config
    t_start = time.perf_counter()
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"--out {out_dir!r} is a file: give a folder for the outputs")
    limbs, env, arm_envs = make_envs(config)
    names = [limb.name for limb in limbs]
    many = len(limbs) > 1
    rate = 1.0 / env.config.control_dt
    size_wh = puppet.camera_size(env.mj_model)
    check_video(video_path, size_wh)
    os.makedirs(out_dir, exist_ok=True)
    key = jax.random.PRNGKey(config.seed)
    k_babble, k_start, k_basin = jax.random.split(key, 3)

    bar = _bar(config, "marker colour prototypes" if many else "marker colour prototype", 1)
    protos = prototypes_of(env, config)
    bar.update(1)
    bar.close()
    name = os.path.basename(video_path)
    uv_m = fill_gaps(track(video_path, protos, size_wh, config, "tracking the mentor video"), video_path, config.max_missing, names)
    cf = demonstration.extract_cycle(demonstration.validate(uv_m, name), rate, name)
    visual = cyc.sample(cf.cycle, 256)

    runs = [learn_arm(k_babble if k == 0 else jax.random.fold_in(k_babble, k), e, visual[:, 2 * k: 2 * k + 2], config,
                      limb.name if many else None)
            for k, (limb, e) in enumerate(zip(limbs, arm_envs))]

    bar = _bar(config, "fitting the CPG on the motor path", 1)
    n_loop = int(round(cf.cycle.period * rate))
    motor = motor_loop(cf.cycle, [r.inverse for r in runs], [e.config.low for e in arm_envs], [e.config.high for e in arm_envs],
                       n_loop, config.motor_harmonics)
    res = fit.fit(np.tile(motor, (config.motor_loops, 1)), rate,
                  config=fit.default_config(width=config.fit_width, steps=config.fit_steps), seed=config.seed, name="motor path")
    model = res.model
    bar.update(1)
    bar.close()

    starts = tube_starts(model, 1 + config.basin_starts, k_start, radius=1.0)
    starts = starts[in_band(model, starts)]
    if len(starts) < 1 + config.basin_starts:  # Halton points on the margin may round outside it
        more = tube_starts(model, 4 * (1 + config.basin_starts), k_basin, radius=0.9)
        starts = np.vstack([starts, more[in_band(model, more)]])[: 1 + config.basin_starts]
    q0, others = starts[0], starts[1:]

    mentor_out = os.path.join(out_dir, "mentor.mp4")
    if os.path.abspath(mentor_out) != os.path.abspath(video_path):
        with files.atomic_path(mentor_out) as tmp:
            shutil.copyfile(video_path, tmp)
    imitator_out = os.path.join(out_dir, "imitator.mp4")
    n_frames = int(round(config.imitator_loops * model.period * rate))
    bar = _bar(config, "imitator: playing the CPG and filming", n_frames)
    q_play, uv_gt = mt.film(env, lambda on_frame: play(env, model, q0, n_frames, config, on_frame), imitator_out, progress=bar)
    bar.close()
    uv_i = fill_gaps(track(imitator_out, protos, size_wh, config, "tracking the imitator video"), imitator_out, config.max_missing, names)

    per_frames = int(round(model.period * rate))
    steady_from = max(per_frames, len(uv_i) - 2 * per_frames)
    fit_i = demonstration.extract_cycle(demonstration.validate(uv_i, "imitator video"), rate, "imitator video")
    fit_gt = demonstration.extract_cycle(demonstration.validate(uv_gt, "imitator (exact)"), rate, "imitator (exact)")
    im = compare(cf.cycle, uv_i, rate, steady_from, "imitator video", fit_i)
    gt = compare(cf.cycle, uv_gt, rate, steady_from, "imitator (exact)", fit_gt)
    palms = {}
    if many:
        # Each palm against its own part of the mentor's loop; the loops are
        # cut from the joint path (one CPG, one period for all palms).
        for k, limb_name in enumerate(names):
            cols, ref = slice(2 * k, 2 * k + 2), limb_cycle(cf.cycle, k)
            palms[limb_name] = {"imitator_tracked": compare(ref, uv_i[:, cols], rate, steady_from, "", limb_fit(fit_i, k)),
                                "imitator_exact": compare(ref, uv_gt[:, cols], rate, steady_from, "", limb_fit(fit_gt, k))}

    size = cyc.size(cf.cycle)
    steady_loop = uv_gt[steady_from:]
    bar = _bar(config, "random band starts: do they settle?", len(others))
    settle = []
    n_basin = int(round(config.basin_loops * model.period * rate))
    for q in others:
        _, uv = play(env, model, q, n_basin, config)
        settle.append(settle_time(uv, steady_loop, config.settle_tol * size, rate) / model.period)
        bar.update(1)
    bar.close()
    settle = np.asarray(settle)

    bar = _bar(config, "writing figures, models, side-by-side video, report", 5)
    model_io.save(os.path.join(out_dir, "cpg.npz"), model)
    for k, (limb_name, run) in enumerate(zip(names, runs)):
        save_inverse(os.path.join(out_dir, inverse_file(k, limb_name)), run.inverse)
    bar.update(1)
    pts = np.vstack([visual.reshape(-1, 2), uv_i.reshape(-1, 2)])
    box_lo = np.floor(pts.min(0) - 70).astype(int)
    box_hi = np.ceil(pts.max(0) + 50).astype(int)
    box = (tuple(np.clip(box_lo, 0, None)), (min(int(box_hi[0]), size_wh[0]), min(int(box_hi[1]), size_wh[1])))
    t0_m = int(round(cf.transient_s * rate)) + per_frames
    t0_m = min(t0_m, max(0, len(uv_m) - per_frames))
    fig8(os.path.join(out_dir, "fig8.png"), video_path, imitator_out, t0_m, steady_from, model.period, rate,
         config.frame_every, box, model, q_play, visual, uv_i[steady_from:], names, [limb.servos for limb in limbs])
    bar.update(1)
    babbling_figure(os.path.join(out_dir, "babbling.png"),
                    [(limb_name, e, r.log, r.chosen, r.errors) for limb_name, e, r in zip(names, arm_envs, runs)])
    bar.update(1)
    side_by_side(os.path.join(out_dir, "side_by_side.mp4"), video_path, imitator_out)
    bar.update(1)

    babbling = [_babbling_summary(r, config) for r in runs]
    files = [("cpg", "cpg.npz"), ("inverse", "inverse.npz")]
    files += [(f"inverse_{limb_name}", inverse_file(k, limb_name)) for k, limb_name in enumerate(names) if k > 0]
    files += [("report_json", "report.json"), ("report_md", "report.md"), ("fig8", "fig8.png"), ("babbling", "babbling.png"),
              ("mentor_video", "mentor.mp4"), ("imitator_video", "imitator.mp4"), ("side_by_side", "side_by_side.mp4")]
    summary = {
        "mentor_video": os.path.abspath(video_path), "out_dir": os.path.abspath(out_dir), "rate": rate,
        "mentor": {"frames": int(len(uv_m)), "loops": int(cf.loops), "period_s": float(cf.cycle.period),
                   "size_px": float(size), "transient_s": float(cf.transient_s), "noise": float(cf.noise)},
        "babbling": dict(zip(names, babbling)) if many else babbling[0],
        "cpg": {"dim": int(model.dim), "period_s": float(model.period), "fit_seconds": float(res.seconds), "loss": float(res.loss),
                "start": np.asarray(q0, float).tolist()},
        "imitator_tracked": im, "imitator_exact": gt,
        "basin": {"n": int(len(others)), "settled": int(np.sum(settle <= 1.0)), "settle_periods": settle.tolist()},
        "settle_tol": float(config.settle_tol),
        "files": {k: os.path.join(os.path.abspath(out_dir), f) for k, f in files},
    }
    if many:
        summary["limbs"] = names
        summary["mentor"]["palms"] = {limb_name: {"size_px": float(cyc.size(limb_cycle(cf.cycle, k)))} for k, limb_name in enumerate(names)}
        summary["palms"] = palms
    checks = [im] + [p["imitator_tracked"] for p in palms.values()]
    summary["targets"] = {"nrmse": all(c["nrmse"] <= 0.05 for c in checks), "period": all(c["period_error"] <= 0.02 for c in checks),
                          "settle": summary["basin"]["settled"] >= int(np.ceil(0.9 * max(1, len(others))))}
    summary["seconds"] = float(time.perf_counter() - t_start)
    js = json.dumps(summary, indent=2, default=float)
    md = _report_md(summary)
    files.write_text(os.path.join(out_dir, "report.json"), js)
    files.write_text(os.path.join(out_dir, "report.md"), md)
    bar.update(1)
    bar.close()
    return summary


def format_summary(s: dict) -> str:
    im, gt = s["imitator_tracked"], s["imitator_exact"]
    palms = s.get("palms", {})
    files = " ".join(os.path.basename(f) for f in s["files"].values())
    bab_of = s["babbling"] if palms else {"": s["babbling"]}
    finished = ", ".join(f"{f'{n} ' if n else ''}{b['finished']}/{b['batch']}" for n, b in bab_of.items())
    return "\n".join([
        f"outputs in {s['out_dir']}: {files}",
        f"mentor loop: period {s['mentor']['period_s']:.3f} s, size {s['mentor']['size_px']:.1f} px; "
        f"babbling {finished} finished",
        f"imitator vs mentor (tracked{', all palms' if palms else ''}): nRMSE {im['nrmse']:.2%}, Hausdorff {im['hausdorff']:.2%}, "
        f"period {im['period_s']:.3f} s ({im['period_error']:.2%} off); exact: nRMSE {gt['nrmse']:.2%}",
        *[f"  {n} palm (tracked): nRMSE {p['imitator_tracked']['nrmse']:.2%}, period {p['imitator_tracked']['period_s']:.3f} s "
          f"({p['imitator_tracked']['period_error']:.2%} off); exact: nRMSE {p['imitator_exact']['nrmse']:.2%}" for n, p in palms.items()],
        f"random band starts settled within one period: {s['basin']['settled']}/{s['basin']['n']}; wall time {s['seconds']:.0f} s",
    ])


def record_mentor(video_path: str, mentor_config: mt.MentorConfig | None = None, config: PipelineConfig | None = None) -> mt.Performance:
    """Film the scripted mentor on the pipeline's puppet (same camera, marker
    colours), moving the controls of the config's limbs."""
    config = default_config() if config is None else config
    limbs, env, arm_envs = make_envs(config)
    for limb in limbs:
        if mujoco_body(env.mj_model, limb.control) < 0:
            arm = f" for the {limb.name} arm" if len(limbs) > 1 else ""
            raise InputError(f"{config.puppet or 'the puppet'} has no {limb.control!r} mocap body: the scripted mentor needs the hand-held control{arm}")

    def progress(desc, total):
        return _bar(config, desc, total)

    return mt.record(env, video_path, mentor_config, progress=progress, limbs=limbs, limb_envs=arm_envs)


def mujoco_body(model, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def demo(out_dir: str = "cpgjax-demo", mentor_config: mt.MentorConfig | None = None, config: PipelineConfig | None = None) -> dict:
    """The whole scenario on the built-in defaults: film the mentor drawing
    the heart (with both palms for ``limbs="both"``) into
    ``out_dir/mentor.mp4``, then ``imitate`` it."""
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.perf_counter()
    video = os.path.join(out_dir, "mentor.mp4")
    perf = record_mentor(video, mentor_config, config)
    summary = imitate(video, config, out_dir)
    summary["mentor"]["scripted_path_size_px"] = float(bab.path_size(perf.path[:, :2]))
    summary["seconds_total"] = float(time.perf_counter() - t0)
    js = json.dumps(summary, indent=2, default=float)
    files.write_text(os.path.join(out_dir, "report.json"), js)
    return summary
