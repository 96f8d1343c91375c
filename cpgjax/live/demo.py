"""``cpgjax demo --rig``: the seed's whole scenario on the real-robot path, with the rig standing in for
the puppet (``cpgjax rig``: the simulated marionette behind an emulated Maestro on a pty and an MJPEG
camera on 127.0.0.1).

1. the scripted mentor is filmed (``mentor.mp4``, the rig's camera and size) and the marker's
   prototype colour is taken from 50 renders of it under random lighting (``marker_samples.npy``,
   the seed's 50 samples);
2. the rig starts; the mentor's loop is tracked (``mentor_path.npy``);
3. ``cpgjax babble`` babbles along that loop over the pty and the camera stream (a process of its
   own, as a user runs it: ``babble/``);
4. ``cpgjax imitate --inverse babble/`` fits the CPG on the motor path (``cpg.npz``);
5. ``cpgjax stream cpg.npz --record`` plays it over the pty while filming the rig's stream
   (``imitator.mp4``, ``fig8.png``, ``report.json``: the imitator's tracked loop against the mentor's).

``RigDemo`` shrinks it for tests: a small loop, few trials, the rig at a time factor.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from typing import NamedTuple

import numpy as np

from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.imitation import mentor as mt
from cpgjax.imitation import pipeline
from cpgjax.live import imitate

OUTPUT_FILES = ("mentor.mp4", "imitator.mp4", "report.json", "fig8.png", "cpg.npz", "inverse.npz", "mentor_path.npy",
                "marker_samples.npy", "babble")


class RigDemo(NamedTuple):
    time_factor: float = 1.0  # the rig's simulated seconds per wall second
    fps: float = 15.0  # the rig's camera
    trials: int = 1000  # babbling's budget
    seed: int = 0  # babbling's random start and moves, and the CPG fit's
    mentor: mt.MentorConfig = mt.default_config()
    babble_options: tuple = ()  # more `cpgjax babble` options (settle times for a fast rig)
    inverse_steps: int = 3000
    fit_steps: int = 3000
    progress: bool = True


def settle_options(time_factor: float) -> tuple:
    """`cpgjax babble`'s settle options for the rig at ``time_factor`` (the benchmark's at 4x; the defaults at 1x)."""
    if time_factor <= 1.0:
        return ()
    return ("--settle-window", "0.25", "--settle-dead", "0.25", "--camera-timeout", "10")


def _say(line: str, show: bool) -> None:
    if show:
        print(f"cpgjax demo --rig: {line}", file=sys.stderr, flush=True)


def cpgjax_command() -> str:
    """The ``cpgjax`` command installed beside this Python (what a user runs)."""
    here = os.path.join(os.path.dirname(sys.executable), "cpgjax")
    found = here if os.access(here, os.X_OK) else shutil.which("cpgjax")
    if found is None:
        raise InputError("demo --rig runs `cpgjax babble` and `cpgjax stream` as commands, and no `cpgjax` command is installed "
                         "beside this Python: pip install -e . (or pip install cpgjax)")
    return found


def _cli(argv: list, what: str, timeout: float | None = None) -> str:
    """Run ``cpgjax ARGV`` in a process of its own; its last stderr line (an InputError with it when it failed)."""
    p = subprocess.run([cpgjax_command(), *argv], capture_output=True, text=True, timeout=timeout)
    last = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""
    if p.returncode != 0:
        raise InputError(f"{what} failed (exit {p.returncode}): {last.removeprefix('cpgjax: ')}")
    return last


def film_mentor(out_dir: str, demo: RigDemo, config: pipeline.PipelineConfig):
    """``mentor.mp4`` and ``marker_samples.npy`` (50 renders of the marker under random lighting)."""
    from cpgjax.marionette import env as menv  # MuJoCo loads with it
    from cpgjax.marionette import puppet  # MuJoCo loads with it

    pipeline.record_mentor(os.path.join(out_dir, "mentor.mp4"), demo.mentor, config)
    env = pipeline.make_env(config)
    lo, hi = np.asarray(env.config.low), np.asarray(env.config.high)
    d = menv.mj_reset_to(env, np.asarray(env.commands(0.5 * (lo + hi)), np.float64))
    samples = puppet.marker_colour_samples(env.mj_model, d, n=config.colour_samples, seed=config.seed)
    files.save_npy(os.path.join(out_dir, "marker_samples.npy"), samples)
    return samples


def run(out_dir: str, demo: RigDemo | None = None) -> dict:
    """The whole path on a fresh rig (see the module's docstring); returns the report (also ``report.json``)."""
    from cpgjax.rig import config as rc  # the rig (MuJoCo, its renderer, the pty) only for demo --rig
    from cpgjax.rig.rig import Rig  # the rig (MuJoCo, its renderer, the pty) only for demo --rig
    from cpgjax.vision import marker  # the marker detector, with NumPy only

    demo = RigDemo() if demo is None else demo
    rc.check(rc.default_config(time_factor=demo.time_factor, fps=demo.fps))
    babble_dir = os.path.join(out_dir, "babble")
    if os.path.isdir(babble_dir) and os.listdir(babble_dir):
        raise InputError(f"{babble_dir!r} holds an earlier run's babbling: give demo --rig a new --out folder (or remove it)")
    t0 = time.perf_counter()
    config = pipeline.default_config(seed=demo.seed, progress=demo.progress, fit_steps=demo.fit_steps)
    os.makedirs(out_dir, exist_ok=True)
    _say("filming the mentor", demo.progress)
    samples = film_mentor(out_dir, demo, config)
    det = marker.Detector(marker.prototype_from_samples(samples), position="centroid")
    mentor, samples_file = os.path.join(out_dir, "mentor.mp4"), os.path.join(out_dir, "marker_samples.npy")
    walls = {}
    with Rig(rc.default_config(time_factor=demo.time_factor, fps=demo.fps), warn=lambda line: None) as r:
        loop = imitate.watch(mentor, det, r.config.size, config._replace(progress=False), "the rig's camera")
        files.save_npy(os.path.join(out_dir, "mentor_path.npy"), loop.visual)
        rig_args = ["--device", r.device, "--calibration", r.calibration_path, "--camera", r.url, "--marker-samples", samples_file]
        _say(f"babbling on the rig at {demo.time_factor:g}x (up to {demo.trials} trials)", demo.progress)
        t = time.perf_counter()
        _cli(["babble", *rig_args, "--path", os.path.join(out_dir, "mentor_path.npy"), "--out", babble_dir, "--trials", str(demo.trials),
              "--seed", str(demo.seed), "--inverse-steps", str(demo.inverse_steps), "--quiet",
              *(demo.babble_options or settle_options(demo.time_factor))], "babbling on the rig")
        walls["babble_s"] = time.perf_counter() - t
        _say("imitating with the babbled inverse model", demo.progress)
        t = time.perf_counter()
        imitated = imitate.imitate(mentor, babble_dir, config, out_dir)
        walls["imitate_s"] = time.perf_counter() - t
        _say("streaming the CPG over serial, filming the rig's camera", demo.progress)
        t = time.perf_counter()
        _cli(["stream", os.path.join(out_dir, "cpg.npz"), *rig_args, "--record", out_dir, "--mentor", mentor,
              "--time-factor", str(demo.time_factor)], "streaming the CPG on the rig")
        walls["stream_s"] = time.perf_counter() - t
        rig_stats = r.stats()
    with open(os.path.join(out_dir, "report.json"), encoding="utf-8") as f:
        report = json.load(f)
    with open(os.path.join(babble_dir, "report.json"), encoding="utf-8") as f:
        report["babbling"] = json.load(f)
    report.update(cpg=imitated["cpg"], inverse=imitated["inverse"], wall=walls, seconds_total=time.perf_counter() - t0,
                  rig={k: rig_stats[k] for k in ("realtime_factor", "slips", "slipped_s", "frames_rendered", "frames_missed")})
    files.write_text(os.path.join(out_dir, "report.json"), json.dumps(report, indent=2, default=float))
    return report


def format_summary(s: dict) -> str:
    c, b = s["imitator_tracked"], s["babbling"]
    ok = "met" if all(s["targets"].values()) else "NOT met"
    return "\n".join([
        f"outputs in {s['out_dir']}: mentor.mp4 imitator.mp4 fig8.png report.json cpg.npz babble/",
        f"mentor loop: period {s['mentor']['period_s']:.3f} s, size {s['mentor']['size_px']:.1f} px; babbling on the rig at "
        f"{s['time_factor']:g}x: path swept in {b.get('trials_used')} trials, reprojection {b.get('reprojection_pct', float('nan')):.2f} %",
        f"imitator on the rig vs mentor (tracked in the rig's camera stream): nRMSE {c['nrmse']:.2%}, period {c['period_s']:.3f} s "
        f"({c['period_error']:.2%} off); targets 5 % and 2 %: {ok}",
        f"wall time {s['seconds_total']:.0f} s (babbling {s['wall']['babble_s']:.0f} s, imitate {s['wall']['imitate_s']:.0f} s, "
        f"stream {s['wall']['stream_s']:.0f} s)"])
