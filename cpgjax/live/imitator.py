"""The imitator filmed on the rig against the mentor (the seed's Fig. 8 on a real puppet): the tracked
loop's nRMSE and period against the mentor's averaged loop (``imitation.summary.compare``, as the
simulated pipeline measures it), ``imitator.mp4``, ``fig8.png`` and ``report.json``.
"""
from __future__ import annotations

import json
import os
from typing import NamedTuple

import numpy as np

from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.hardware import calibration as calib
from cpgjax.imitation import figures, summary
from cpgjax.live import recording as rec_io
from cpgjax.live.imitate import mentor_summary

class Mentor(NamedTuple):
    video: str
    loop: object  # pipeline.MentorLoop
    rate: float  # the video's frames per s


OUTPUT_FILES = ("imitator.mp4", "fig8.png", "report.json", "mentor.mp4")
FRAME_EVERY_S = 0.4  # s between the Fig. 8 shots (as the simulated pipeline)


def joint_columns(cal, dim: int) -> list:
    """Per CPG output the servo (its first) that plays it: the columns of the stream's commands."""
    joint = list(calib.table(cal).joint)
    return [joint.index(k) for k in range(dim)]


def slew_bound(cal, factor: float, rate_hz: float) -> np.ndarray:
    """Per servo the largest command step of one tick (its ``max_speed`` on a rig at ``factor``)."""
    return calib.table(cal).max_speed * factor / rate_hz


def measure(rec: rec_io.Recording, mentor, model, cal, motion_ticks: int, factor: float, rate_hz: float,
            max_missing: float = 0.25) -> dict:
    """The filmed run at the mentor's rate: tracked path, frames shown, commands, the comparison."""
    rate = mentor.rate
    t0, t1 = rec_io.playing(rec.ticks, motion_ticks)
    # From one loop after the ramp onto the CPG (the strings' swing from it dies out): the loop the CPG plays.
    t0 = max(t0, rec_io.caught_up(rec.ticks, slew_bound(cal, factor, rate_hz)) + model.period / factor)
    at = rec_io.grid(t0, t1, rate, factor)
    uv, idx = rec_io.resample(rec.times, rec.uv, at, max_missing)
    per = int(round(model.period * rate))
    if len(uv) < 3 * per:
        raise_short(len(uv) / rate, model.period)
    steady_from = max(per, len(uv) - 2 * per)
    comp = summary.compare(mentor.loop.fit.cycle, uv, rate, steady_from, "imitator (camera)")
    q = rec_io.commands_at(rec.ticks, at, joint_columns(cal, model.dim))
    inside = (np.asarray(rec.times) >= t0) & (np.asarray(rec.times) <= t1)
    return {"uv": uv, "idx": idx, "avi": rec.avi, "size": rec.size, "q": q, "steady_from": steady_from, "comparison": comp, "played_s": (t1 - t0) * factor,
            "frames": int(inside.sum()), "fps": float(inside.sum() / max(t1 - t0, 1e-9))}


def raise_short(seconds: float, period: float):
    raise InputError(f"the CPG played {seconds:.1f} s of the puppet's time once on its loop, under three loops of {period:.2f} s: "
                     "give a longer --duration (or none: five loops)")


def write(out_dir: str, m: dict, mentor, model, factor: float, telemetry: dict) -> dict:
    """``imitator.mp4``, ``fig8.png`` and ``report.json`` in ``out_dir``; returns the report."""
    rate = mentor.rate
    video = os.path.join(out_dir, "imitator.mp4")
    rec_io.write_video(m["avi"], m["idx"], video, rate)
    loop = mentor.loop
    per = int(round(model.period * rate))
    box = figures.shot_box(np.vstack([loop.visual, m["uv"]]), m["size"])
    mentor_start = min(int(round(loop.fit.transient_s * rate)) + per, max(0, len(loop.uv) - per))
    figures.fig8(os.path.join(out_dir, "fig8.png"),
                 figures.Fig8Inputs(mentor.video, video, mentor_start, m["steady_from"], model.period, rate, FRAME_EVERY_S, box, model,
                                    m["q"], loop.visual, m["uv"][m["steady_from"]:], start="a loop after the ramp onto the CPG"))
    comp = m["comparison"]
    report = {"mentor_video": os.path.abspath(mentor.video), "out_dir": os.path.abspath(out_dir), "rate": float(rate),
              "time_factor": float(factor), "mentor": mentor_summary(loop, rate),
              "imitator_tracked": comp,
              "camera": {"frames": m["frames"], "fps_wall": m["fps"], "size": list(m["size"]), "played_s": m["played_s"]},
              "targets": {"nrmse": comp["nrmse"] <= 0.05, "period": comp["period_error"] <= 0.02},
              "stream": telemetry,
              "files": {k: os.path.join(os.path.abspath(out_dir), k) for k in OUTPUT_FILES}}
    files.write_text(os.path.join(out_dir, "report.json"), json.dumps(report, indent=2, default=float))
    return report


def line(report: dict) -> str:
    c = report["imitator_tracked"]
    ok = "met" if all(report["targets"].values()) else "NOT met"
    return (f"recorded {report['camera']['frames']} frames ({report['camera']['fps_wall']:.1f} fps): imitator vs mentor nRMSE "
            f"{c['nrmse']:.2%}, period {c['period_s']:.3f} s ({c['period_error']:.2%} off; targets 5 % and 2 %: {ok}); "
            f"imitator.mp4, fig8.png, report.json in {report['out_dir']}")
