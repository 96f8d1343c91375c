"""``cpgjax imitate MENTOR --inverse DIR``: the CPG from a mentor video and an inverse model that babbling
already learned (``cpgjax babble`` on a real rig, or a simulated babbling's output folder), with no
babbling in MJX.

The babbling folder says what its camera saw: its log's header records the frame size (``camera_size``;
a log from before it was recorded: the size of its preview video) and the marker's colour prototype.
The mentor video must have that frame size (the inverse model maps that camera's pixels to commands);
its marker is tracked with that prototype, its loop averaged (``pipeline.mentor_loop``), mapped to the
motor path and the CPG fitted on it (``pipeline.fit_motor``): the simulated pipeline's own stages.

Outputs in OUT: ``cpg.npz``, ``inverse.npz`` (the one used), ``mentor.mp4``, ``mentor_path.npy``
(the mentor's averaged loop in px: what to babble along) and ``report.json``.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import files
from cpgjax import model as model_io
from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab
from cpgjax.imitation import inverse as inv_io
from cpgjax.imitation import pipeline
from cpgjax.live import record
from cpgjax.live.run import INVERSE_NAME, REPORT_NAME
from cpgjax.vision import marker

OUTPUT_FILES = ("cpg.npz", "inverse.npz", "mentor.mp4", "mentor_path.npy", "report.json")
# Mean distance (fraction of the babbled path's size) past which the mentor's loop is not where babbling went.
MAX_PATH_GAP = 0.15


class Babbled(NamedTuple):
    folder: str
    kind: str  # "rig" (cpgjax babble) or "simulated" (cpgjax imitate / demo)
    inverse: bab.InverseModel
    low: np.ndarray  # [k] command limits the babbling kept to
    high: np.ndarray
    camera_size: tuple  # (width, height) of the frames babbling saw
    prototype: np.ndarray | None  # (3,) RGB 0..255 of the marker, where recorded
    path: np.ndarray | None  # [P, 2] px the babbling swept, where recorded
    report: dict


def _video_size(video: str):
    import cv2  # OpenCV only when a video is read

    cap = cv2.VideoCapture(video)
    try:
        ok, bgr = cap.read() if cap.isOpened() else (False, None)
        return (int(bgr.shape[1]), int(bgr.shape[0])) if ok else None
    finally:
        cap.release()


def _json(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def babbled(folder: str) -> Babbled:
    """What a babbling folder holds for imitation (one-line InputError where it holds too little)."""
    if not os.path.isdir(folder):
        raise InputError(f"--inverse {folder!r} is not a folder: give the folder `cpgjax babble` (or `cpgjax imitate`) wrote")
    inv_path = os.path.join(folder, INVERSE_NAME)
    log_path = os.path.join(folder, record.LOG_NAME)
    if not os.path.isfile(inv_path):
        hint = f"its babbling did not finish: `cpgjax babble --resume {folder}` goes on" if os.path.isfile(log_path) else \
            "give the folder `cpgjax babble` (or `cpgjax imitate`) wrote"
        raise InputError(f"--inverse {folder!r} holds no {INVERSE_NAME}: {hint}")
    inverse = inv_io.load_inverse(inv_path)
    report = _json(os.path.join(folder, REPORT_NAME))
    if not os.path.isfile(log_path):
        return _simulated(folder, inverse, report)
    h = record.read(folder).header
    size = h.get("camera_size") or _video_size(os.path.join(folder, "preview-1.avi"))
    if size is None:
        raise InputError(f"{log_path} does not record the camera's frame size (a log from before it did) and its preview-1.avi "
                         f"is unreadable: babble again with this cpgjax")
    proto = None if h.get("prototype") is None else np.asarray(h["prototype"], np.float64)
    return Babbled(folder, "rig", inverse, np.asarray(h["low"], np.float64), np.asarray(h["high"], np.float64), tuple(int(x) for x in size),
                   proto, np.asarray(h["path"], np.float64), report)


def _simulated(folder: str, inverse, report: dict) -> Babbled:
    """A simulated babbling's folder (``cpgjax imitate`` / ``demo``): the built-in puppet's camera and servo range."""
    from cpgjax.marionette import env as menv  # MuJoCo loads with it
    from cpgjax.marionette import puppet  # MuJoCo loads with it

    if "babbling" not in report:
        raise InputError(f"--inverse {folder!r} has an {INVERSE_NAME} but neither a babble.jsonl (cpgjax babble) nor a report.json "
                         "of a simulated babbling (cpgjax imitate): give the folder one of them wrote")
    d = menv.default_config()
    return Babbled(folder, "simulated", inverse, np.asarray(d.low, np.float64), np.asarray(d.high, np.float64),
                   tuple(puppet.camera_size(menv.mj_model(d))), None, None, report)


def mentor_rate(video: str) -> float:
    import cv2  # OpenCV only when a video is read

    cap = cv2.VideoCapture(video)
    fps = cap.get(cv2.CAP_PROP_FPS) if cap.isOpened() else 0.0
    cap.release()
    if not fps or not np.isfinite(fps) or fps <= 0:
        raise InputError(f"{video} does not say its frame rate: re-encode it with one (e.g. ffmpeg -r 20)")
    return float(fps)


def detector(b: Babbled, prototype, config: pipeline.PipelineConfig) -> marker.Detector:
    """The marker detector: the given prototype, else the one babbling saw the marker by, else the seed's
    (50 renders of the imitator's own marker under random lighting)."""
    if prototype is None:
        prototype = b.prototype
    if prototype is None:
        env = pipeline.make_env(config)
        prototype = pipeline.prototypes_of(env, config.colour_samples, config.seed)[0]
    return marker.Detector(np.asarray(prototype, np.float64), position="centroid")


def watch(video: str, det: marker.Detector, size_wh, config: pipeline.PipelineConfig, camera: str) -> pipeline.MentorLoop:
    """The mentor's loop in ``video`` (frames of ``size_wh``, as ``camera`` films), at the video's own rate."""
    pipeline.tracking.check_video(video, size_wh, camera)
    return pipeline.mentor_loop(video, [det], size_wh, mentor_rate(video), ("left",), config.max_missing, config.progress, camera)


def path_gap(visual: np.ndarray, path: np.ndarray) -> float:
    """Mean distance of the mentor's loop [M, 2] from a babbled closed path [P, 2], as a fraction of the path's size."""
    closed = np.vstack([path, path[:1]])
    return float(np.mean(cyc.polyline_distance(visual, closed)) / bab.path_size(path))


def imitate(video: str, folder: str, config: pipeline.PipelineConfig, out_dir: str, prototype=None) -> dict:
    """Fit the CPG that plays the mentor's loop in ``video`` through the inverse model in ``folder``; the
    outputs in ``out_dir`` (see the module's docstring); returns the report."""
    t0 = time.perf_counter()
    if config.limbs != "left":
        raise InputError("--inverse holds one arm's inverse model: imitate with --limbs left")
    if not os.path.isfile(video):
        raise InputError(f"no video file at {video}: pass the path of a recorded video")
    b = babbled(folder)
    camera = f"the camera that babbled in {folder}"
    det = detector(b, prototype, config)
    mentor = watch(video, det, b.camera_size, config, camera)
    os.makedirs(out_dir, exist_ok=True)
    files.save_npy(os.path.join(out_dir, "mentor_path.npy"), mentor.visual)
    if b.path is not None and path_gap(mentor.visual, b.path) > MAX_PATH_GAP:
        c, s = mentor.visual.mean(0), bab.path_size(mentor.visual)
        raise InputError(f"the mentor's loop (centre {c[0]:.0f},{c[1]:.0f} px, size {s:.0f} px) lies {path_gap(mentor.visual, b.path):.0%} "
                         f"of the babbled path's size from the path babbled in {folder}: babble along it "
                         f"(cpgjax babble --path {os.path.join(out_dir, 'mentor_path.npy')} ...)")
    rate = mentor_rate(video)
    fitted = pipeline.fit_motor(mentor.fit.cycle, [b.inverse], [b.low], [b.high], rate, config)
    pipeline.copy_mentor(video, out_dir)
    model_io.save(os.path.join(out_dir, "cpg.npz"), fitted.model)
    inv_out = os.path.join(out_dir, INVERSE_NAME)
    if os.path.abspath(inv_out) != os.path.abspath(os.path.join(folder, INVERSE_NAME)):
        with files.atomic_path(inv_out) as tmp:
            shutil.copyfile(os.path.join(folder, INVERSE_NAME), tmp)
    report = summary(video, b, det, mentor, fitted, rate, out_dir)
    report["seconds"] = float(time.perf_counter() - t0)
    files.write_text(os.path.join(out_dir, "report.json"), json.dumps(report, indent=2, default=float))
    return report


def mentor_summary(mentor: pipeline.MentorLoop, rate: float) -> dict:
    cf = mentor.fit
    return {"frames": int(len(mentor.uv)), "rate": float(rate), "loops": int(cf.loops), "period_s": float(cf.cycle.period),
            "size_px": float(cyc.size(cf.cycle)), "transient_s": float(cf.transient_s), "noise": float(cf.noise)}


def summary(video: str, b: Babbled, det, mentor, fitted, rate: float, out_dir: str) -> dict:
    return {"mentor_video": os.path.abspath(video), "out_dir": os.path.abspath(out_dir), "rate": float(rate),
            "mentor": mentor_summary(mentor, rate),
            "inverse": {"folder": os.path.abspath(b.folder), "kind": b.kind, "camera_size": list(b.camera_size),
                        "low": b.low.tolist(), "high": b.high.tolist(), "prototype": np.asarray(det.prototype).tolist(),
                        "reprojection_pct": b.report.get("reprojection_pct")},
            "cpg": {"dim": int(fitted.model.dim), "period_s": float(fitted.model.period), "fit_seconds": float(fitted.seconds),
                    "loss": float(fitted.loss)},
            "files": {k: os.path.join(os.path.abspath(out_dir), k) for k in OUTPUT_FILES}}


def format_summary(s: dict) -> str:
    m, c = s["mentor"], s["cpg"]
    return "\n".join([f"outputs in {s['out_dir']}: {' '.join(OUTPUT_FILES)}",
                      f"mentor loop: period {m['period_s']:.3f} s, size {m['size_px']:.1f} px ({m['frames']} frames at {m['rate']:g} FPS); "
                      f"inverse model from {s['inverse']['folder']} ({s['inverse']['kind']} babbling)",
                      f"CPG: {c['dim']}-D, period {c['period_s']:.3f} s, fitted in {c['fit_seconds']:.1f} s; play it with "
                      f"`cpgjax stream {os.path.join(s['out_dir'], 'cpg.npz')} --device ... --calibration ... "
                      f"--record DIR --camera SOURCE --mentor {s['mentor_video']}`"])
