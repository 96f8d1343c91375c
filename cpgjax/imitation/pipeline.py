"""Imitation end to end (seed Fig. 1): from a camera video of the mentor's
puppet to a CPG that makes the imitator's palm draw the same loop.

    summary = imitate("mentor.mp4", default_config(), "out/")

``limbs="both"`` does the same for both palms at once: each palm carries a
marker of its own colour, the visual path is 4-D (left u, v, right u, v),
each arm babbles and learns its own inverse model (the arms hang from a
fixed torso and do not interact), and one 4-D CPG drives all four servos.
Every stage below runs once per limb or once over all limbs' columns.

Stages (each with a progress bar), one function each below:
1. ``watch_mentor``: track the palm marker(s) in the video (one colour
   prototype per marker from 50 renders of the imitator's own marker under
   random lighting, as the seed does: ``tracking``), then extract and average
   the periodic visual path (``demonstration.extract_cycle``);
2. ``learn_arms``: per arm, babble along its palm's path on a batch of MJX
   puppets and train the inverse model of the best finished trail
   (``babbling``, ``inverse``);
3. ``fit_cpg``: map one period of the visual path, time-uniform, to servo
   commands and fit the CPG on a few loops of it (``fit.fit``);
4. ``film_imitator``: reset the imitator to a random start in the CPG's band
   and play the CPG's output at the camera rate, filming it (``playback``);
   track that video and compare its settled loop and period with the
   mentor's (``summary``);
5. ``settle_band_starts``: replay from ``basin_starts`` more random band
   starts (no filming: exact projection) and count how many settle within
   one period;
6. write the models, the figures (``figures``) and the report (``summary``).

Outputs in ``out_dir``: ``cpg.npz``, ``inverse.npz`` (``inverse_right.npz``
too for both limbs), ``report.json``, ``report.md``, ``fig8.png``,
``babbling.png``, ``mentor.mp4``, ``imitator.mp4`` and ``side_by_side.mp4``.
Nothing is cached between runs.
"""
from __future__ import annotations

import os
import shutil
import time
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from cpgjax import cycle as cyc
from cpgjax import demonstration, files, fit
from cpgjax import model as model_io
from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab
from cpgjax.imitation import figures, inverse, playback, progress, summary, tracking
from cpgjax.imitation import mentor as mt
# The pieces, under the names callers have always used.
from cpgjax.imitation.figures import Fig8Inputs, babbling_figure, fig8, side_by_side  # noqa: F401
from cpgjax.imitation.inverse import ArmRun, inverse_file, learn_arm, load_inverse, motor_loop, save_inverse  # noqa: F401
from cpgjax.imitation.playback import band_starts, cpg_targets, play  # noqa: F401
from cpgjax.imitation.summary import compare, format_summary, limb_cycle, limb_fit, settle_time  # noqa: F401
from cpgjax.imitation.tracking import check_video, fill_gaps, prototypes_of, track  # noqa: F401
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet
from cpgjax.vision import marker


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


# What `cpgjax imitate` / `cpgjax demo` write into their output folder (inverse*.npz: one inverse model per limb).
OUTPUT_FILES = ("mentor.mp4", "imitator.mp4", "side_by_side.mp4", "fig8.png", "babbling.png", "cpg.npz", "report.json",
                "report.md", "inverse*")


# --- the imitator's envs ----------------------------------------------------------------------


def limbs_of(config: PipelineConfig) -> tuple:
    if config.limbs not in puppet.LIMBS:
        raise InputError(f"--limbs {config.limbs!r} is not available: give one of {', '.join(puppet.LIMBS)}")
    return puppet.LIMBS[config.limbs]


def check_colours(config: PipelineConfig):
    """Two markers need colours the detector tells apart: chromaticities
    further apart than twice its candidate radius."""
    chroma = [np.asarray(c, float) / max(float(np.sum(c)), 1e-9) for c in (config.marker_rgb, config.marker_rgb_right)]
    gap, need = float(np.linalg.norm(chroma[0] - chroma[1])), 2 * marker.Detector(np.zeros(3)).max_distance
    if gap < need:
        raise InputError(f"--marker-rgb and --marker-rgb-right are too alike for the detector (chromaticity {gap:.2f} apart, "
                         f"it needs {need:.2f}): give the two palms clearly different colours")


def make_env(config: PipelineConfig, limbs=None):
    """The env over ``limbs`` (default: the config's): their servos active,
    each arm over the default servo range, their palm markers observed."""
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


# --- the stages --------------------------------------------------------------------------------


class Rig(NamedTuple):
    """The imitator: its puppets and camera."""

    limbs: tuple  # puppet.Limb per imitating limb
    env: object  # the env of all limbs: played and filmed
    arm_envs: list  # per limb the env of that arm alone: babbled on
    names: list  # the limbs' names
    rate: float  # camera frames (= control steps) per s
    size_wh: tuple  # the camera image's (width, height), px


class MentorLoop(NamedTuple):
    """What the imitator saw of the mentor."""

    prototypes: list  # a colour prototype per palm marker
    uv: np.ndarray  # [T, 2n] the palm marker(s) in every frame, px
    fit: object  # demonstration.CycleFit of uv: the averaged loop, its period, transient and noise
    visual: np.ndarray  # [256, 2n] the averaged loop, sampled uniformly in phase


class Filmed(NamedTuple):
    """The imitator filmed playing the CPG from a random band start."""

    video: str  # imitator.mp4
    q_play: np.ndarray  # [T, D] servo commands played
    uv_exact: np.ndarray  # [T, 2n] the palm(s) projected exactly
    uv_tracked: np.ndarray  # [T, 2n] the palm(s) tracked in the video
    steady_from: int  # first frame of the steady loops (the last two, after at least one)


def make_rig(video_path: str, config: PipelineConfig, out_dir: str) -> Rig:
    """The imitator's envs and camera; fails before any work on an output
    folder that is a file or a video the camera could not have filmed."""
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"--out {out_dir!r} is a file: give a folder for the outputs")
    limbs, env, arm_envs = make_envs(config)
    size_wh = puppet.camera_size(env.mj_model)
    check_video(video_path, size_wh)
    os.makedirs(out_dir, exist_ok=True)
    return Rig(limbs, env, arm_envs, [limb.name for limb in limbs], 1.0 / env.config.control_dt, size_wh)


def watch_mentor(video_path: str, rig: Rig, config: PipelineConfig) -> MentorLoop:
    """Stage 1: the mentor's palm(s) tracked in the video and averaged into one loop."""
    with progress.step("marker colour prototypes" if len(rig.limbs) > 1 else "marker colour prototype", config.progress):
        protos = prototypes_of(rig.env, config.colour_samples, config.seed)
    return mentor_loop(video_path, protos, rig.size_wh, rig.rate, rig.names, config.max_missing, config.progress)


def mentor_loop(video_path: str, protos: list, size_wh, rate: float, names, max_missing: float, show_progress: bool = True,
                camera: str = "the imitator's camera") -> MentorLoop:
    """The palm(s) tracked in the mentor video (``protos``: a colour prototype or ``Detector`` per palm; frames of
    ``size_wh``, as ``camera`` films) at ``rate`` frames per s, averaged into one loop."""
    name = os.path.basename(video_path)
    uv = tracking.track_filled(video_path, protos, size_wh, max_missing, names, "tracking the mentor video", show_progress, camera)
    cf = demonstration.extract_cycle(demonstration.validate(uv, name), rate, name)
    return MentorLoop(protos, uv, cf, cyc.sample(cf.cycle, 256))


def learn_arms(key, rig: Rig, visual: np.ndarray, config: PipelineConfig) -> list:
    """Stage 2: per arm, babbling along its palm's part of the ``visual``
    loop [M, 2n] and the inverse model chosen from it (``ArmRun`` each)."""
    many = len(rig.limbs) > 1
    return [learn_arm(key if k == 0 else jax.random.fold_in(key, k), env, visual[:, 2 * k: 2 * k + 2], config.babble,
                      config.inverse_candidates, config.inverse_width, config.inverse_steps, name if many else None, config.progress)
            for k, (name, env) in enumerate(zip(rig.names, rig.arm_envs))]


def fit_cpg(mentor_cycle: cyc.Cycle, arms: list, rig: Rig, config: PipelineConfig):
    """Stage 3: the CPG fitted on a few loops of the motor path the inverse
    models map the mentor's loop to (``fit.fit``'s result)."""
    return fit_motor(mentor_cycle, [a.inverse for a in arms], [e.config.low for e in rig.arm_envs], [e.config.high for e in rig.arm_envs],
                     rig.rate, config)


def fit_motor(mentor_cycle: cyc.Cycle, inverses: list, lows: list, highs: list, rate: float, config: PipelineConfig):
    """The CPG fitted on ``config.motor_loops`` loops of the motor path that the ``inverses`` (one per arm, its
    commands clipped to ``lows``..``highs``) map the mentor's loop to, sampled at ``rate`` (``fit.fit``'s result)."""
    with progress.step("fitting the CPG on the motor path", config.progress):
        motor = motor_loop(mentor_cycle, inverses, lows, highs, int(round(mentor_cycle.period * rate)), config.motor_harmonics)
        return fit.fit(np.tile(motor, (config.motor_loops, 1)), rate,
                       config=fit.default_config(width=config.fit_width, steps=config.fit_steps), seed=config.seed, name="motor path")


def copy_mentor(video_path: str, out_dir: str):
    """The mentor's video among the outputs (``mentor.mp4``), unless it is already there."""
    out = os.path.join(out_dir, "mentor.mp4")
    if os.path.abspath(out) != os.path.abspath(video_path):
        with files.atomic_path(out) as tmp:
            shutil.copyfile(video_path, tmp)


def film_imitator(rig: Rig, model, q0, prototypes: list, out_dir: str, config: PipelineConfig) -> Filmed:
    """Stage 4: the CPG played from ``q0`` for ``config.imitator_loops``
    loops, filmed into ``imitator.mp4`` and tracked there."""
    video = os.path.join(out_dir, "imitator.mp4")
    n_frames = int(round(config.imitator_loops * model.period * rig.rate))
    q_play, uv_exact = playback.film(rig.env, model, q0, n_frames, config.cpg_substeps, video, config.progress)
    uv = tracking.track_filled(video, prototypes, rig.size_wh, config.max_missing, rig.names, "tracking the imitator video", config.progress)
    per_frames = int(round(model.period * rig.rate))
    return Filmed(video, q_play, uv_exact, uv, max(per_frames, len(uv) - 2 * per_frames))


def settle_band_starts(rig: Rig, model, starts: np.ndarray, steady_loop: np.ndarray, tol_px: float, config: PipelineConfig) -> np.ndarray:
    """Stage 5: each start [D] played ``config.basin_loops`` loops (exact
    projection); the time its palm takes to settle within ``tol_px`` of the
    ``steady_loop`` [L, 2n], in periods."""
    n_frames = int(round(config.basin_loops * model.period * rig.rate))
    settle = []
    with progress.bar("random band starts: do they settle?", len(starts), config.progress) as bar:
        for q in starts:
            _, uv = play(rig.env, model, q, n_frames, config.cpg_substeps)
            settle.append(settle_time(uv, steady_loop, tol_px, rig.rate) / model.period)
            bar.update(1)
    return np.asarray(settle)


def save_models(out_dir: str, model, names, arms: list):
    """``cpg.npz`` and one inverse model file per limb."""
    model_io.save(os.path.join(out_dir, "cpg.npz"), model)
    for k, (name, arm) in enumerate(zip(names, arms)):
        save_inverse(os.path.join(out_dir, inverse_file(k, name)), arm.inverse)


def draw_figures(out_dir: str, video_path: str, rig: Rig, mentor: MentorLoop, arms: list, model, filmed: Filmed,
                 config: PipelineConfig, tick=lambda n: None):
    """``fig8.png``, ``babbling.png`` and ``side_by_side.mp4``; ``tick(1)`` after each."""
    per_frames = int(round(model.period * rig.rate))
    box = figures.shot_box(np.vstack([mentor.visual.reshape(-1, 2), filmed.uv_tracked.reshape(-1, 2)]), rig.size_wh)
    # The mentor's shots start one loop after its transient, early enough for a whole loop of them.
    mentor_start = min(int(round(mentor.fit.transient_s * rig.rate)) + per_frames, max(0, len(mentor.uv) - per_frames))
    fig8(os.path.join(out_dir, "fig8.png"),
         Fig8Inputs(video_path, filmed.video, mentor_start, filmed.steady_from, model.period, rig.rate, config.frame_every, box, model,
                    filmed.q_play, mentor.visual, filmed.uv_tracked[filmed.steady_from:], rig.names, [limb.servos for limb in rig.limbs]))
    tick(1)
    babbling_figure(os.path.join(out_dir, "babbling.png"),
                    [(name, env, arm.log, arm.chosen, arm.errors) for name, env, arm in zip(rig.names, rig.arm_envs, arms)])
    tick(1)
    side_by_side(os.path.join(out_dir, "side_by_side.mp4"), video_path, filmed.video)
    tick(1)


# --- the pipeline ------------------------------------------------------------------------------


def imitate(video_path: str, config: PipelineConfig | None = None, out_dir: str = "cpgjax-imitation") -> dict:
    """Learn the mentor's palm loop(s) in ``video_path`` and reproduce them
    with a CPG on the imitator; writes everything to ``out_dir`` and returns
    the summary (also ``report.json``)."""
    config = default_config() if config is None else config
    t_start = time.perf_counter()
    rig = make_rig(video_path, config, out_dir)
    k_babble, k_start, k_basin = jax.random.split(jax.random.PRNGKey(config.seed), 3)

    mentor = watch_mentor(video_path, rig, config)
    arms = learn_arms(k_babble, rig, mentor.visual, config)
    fitted = fit_cpg(mentor.fit.cycle, arms, rig, config)
    model = fitted.model
    starts = band_starts(model, 1 + config.basin_starts, k_start, k_basin)  # the filmed start, then the basin's
    copy_mentor(video_path, out_dir)
    filmed = film_imitator(rig, model, starts[0], mentor.prototypes, out_dir, config)
    comparison = summary.compare_imitator(mentor.fit.cycle, filmed.uv_tracked, filmed.uv_exact, rig.rate, filmed.steady_from, rig.names)
    settle = settle_band_starts(rig, model, starts[1:], filmed.uv_exact[filmed.steady_from:],
                                config.settle_tol * cyc.size(mentor.fit.cycle), config)

    with progress.bar("writing figures, models, side-by-side video, report", 5, config.progress) as bar:
        save_models(out_dir, model, rig.names, arms)
        bar.update(1)
        draw_figures(out_dir, video_path, rig, mentor, arms, model, filmed, config, tick=bar.update)
        report = summary.summarize(video=video_path, out_dir=out_dir, rate=rig.rate, mentor_frames=len(mentor.uv),
                                   mentor_fit=mentor.fit, runs=arms, fitted=fitted, start=starts[0], comparison=comparison,
                                   settle=settle, settle_tol=config.settle_tol, names=rig.names)
        report["seconds"] = float(time.perf_counter() - t_start)
        summary.write_report(out_dir, report)
        bar.update(1)
    return report


def mujoco_body(model, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def record_mentor(video_path: str, mentor_config: mt.MentorConfig | None = None, config: PipelineConfig | None = None) -> mt.Performance:
    """Film the scripted mentor on the pipeline's puppet (same camera, marker
    colours), moving the controls of the config's limbs."""
    config = default_config() if config is None else config
    limbs, env, arm_envs = make_envs(config)
    for limb in limbs:
        if mujoco_body(env.mj_model, limb.control) < 0:
            arm = f" for the {limb.name} arm" if len(limbs) > 1 else ""
            raise InputError(f"{config.puppet or 'the puppet'} has no {limb.control!r} mocap body: the scripted mentor needs the hand-held control{arm}")

    def bar(desc, total):
        return progress.bar(desc, total, config.progress)

    return mt.record(env, video_path, mentor_config, progress=bar, limbs=limbs, limb_envs=arm_envs)


def demo(out_dir: str = "cpgjax-demo", mentor_config: mt.MentorConfig | None = None, config: PipelineConfig | None = None) -> dict:
    """The whole scenario on the built-in defaults: film the mentor drawing
    the heart (with both palms for ``limbs="both"``) into
    ``out_dir/mentor.mp4``, then ``imitate`` it."""
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.perf_counter()
    video = os.path.join(out_dir, "mentor.mp4")
    perf = record_mentor(video, mentor_config, config)
    report = imitate(video, config, out_dir)
    report["mentor"]["scripted_path_size_px"] = float(bab.path_size(perf.path[:, :2]))
    report["seconds_total"] = float(time.perf_counter() - t0)
    summary.write_report(out_dir, report, markdown=False)
    return report
