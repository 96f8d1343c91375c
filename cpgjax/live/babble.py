"""``babble(request)``: open the log, the camera, the port; run one ``Session``;
close them all, whatever happened. What ``cpgjax babble`` calls.

Every input is checked before the port opens and before anything moves: the
output folder (a new run needs a new or empty one; ``--resume`` one a run wrote),
the calibration and its joints, the path (a shape placed at ``centre``/``size``,
or a file of pixel points) against the camera's first frame, the marker colour.
A resumed run takes the path, the seed and the babbling rule's settings from the
log's header (the budget, settle and stop settings may change); the
calibration's limits must be those the log began with.
"""
from __future__ import annotations

import os
import signal
import time
from typing import NamedTuple

import numpy as np

from cpgjax import files, recording
from cpgjax.errors import InputError
from cpgjax.hardware import calibration as calib
from cpgjax.hardware.stream_stop import Stop
from cpgjax.imitation import babbling as bab
from cpgjax.live import camera as cam
from cpgjax.live import preview as pv
from cpgjax.live import record, servos as sv, settle
from cpgjax.live import trail as tr
from cpgjax.live.run import INVERSE_NAME, REPORT_NAME, Outcome, Session, Settings
from cpgjax.vision import marker

# The demo's heart in the rig's VGA picture (where `cpgjax mentor` places it for the left palm).
DEFAULT_CENTRE = (471.0, 170.0)
DEFAULT_SIZE = 50.0
OUTPUTS = (record.LOG_NAME, INVERSE_NAME, REPORT_NAME, "report-*", "preview-*")


class Request(NamedTuple):
    device: tuple  # (kind, port, baud)
    calibration: str
    camera: str
    out: str
    resume: bool
    path: str | None  # a shape name or a .npy/.csv file; None on resume
    centre: tuple | None  # (u, v) px
    size: float | None  # px
    seed: int
    config: bab.BabbleConfig  # the rule (on resume: only trials is taken from here)
    settings: Settings
    prototype: np.ndarray  # (3,) RGB 0..255
    camera_stall: float = 3.0


def visual_path(shape: str, centre, size) -> np.ndarray:
    """The desired path in pixels: a file's points as they are (unless placed), or a shape placed at
    ``centre`` with longer side ``size``."""
    from cpgjax.imitation import placement  # MuJoCo loads with it

    is_file = os.path.splitext(str(shape))[1].lower() in (".npy", ".csv")
    if is_file and centre is None and size is None:
        pts = recording.load(str(shape))
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise InputError(f"--path {shape!r} has shape {pts.shape}: give [M, 2] pixel points (u, v) of one closed loop")
        return pts
    c = np.asarray(DEFAULT_CENTRE if centre is None else centre, np.float64)
    s = DEFAULT_SIZE if size is None else float(size)
    return c + s * placement.unit_path(placement.shape_loop(shape))


def check_out(req: Request, inputs) -> None:
    files.check_out_dir(req.out, inputs, OUTPUTS)
    has_log = os.path.isfile(os.path.join(req.out, record.LOG_NAME))
    if req.resume and not has_log:
        raise InputError(f"--resume {req.out!r}: no {record.LOG_NAME} there (give the folder a babbling run wrote)")
    if not req.resume and os.path.isdir(req.out) and os.listdir(req.out):
        hint = f"--resume {req.out} goes on with its log" if has_log else "give a new or empty folder"
        raise InputError(f"--out {req.out!r} is not empty: {hint}")


def header_of(req: Request, path, low, high) -> dict:
    return {"path": np.asarray(path).tolist(), "seed": req.seed, "config": req.config._asdict(),
            "low": [float(x) for x in low], "high": [float(x) for x in high], "camera": req.camera,
            "prototype": [float(x) for x in np.asarray(req.prototype)],
            "calibration": os.path.abspath(req.calibration), "created": time.time()}


def from_header(h: dict, trials: int, low, high, name: str):
    """(path, seed, config) of a log's header; the calibration's limits must match it."""
    try:
        fields = {k: h["config"][k] for k in bab.BabbleConfig._fields}
        path, seed = np.asarray(h["path"], np.float64), int(h["seed"])
        logged = (np.asarray(h["low"], np.float64), np.asarray(h["high"], np.float64))
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{name}: the header lacks the path, seed, rule or limits: the log is corrupt") from None
    if logged[0].shape != np.shape(low) or not (np.allclose(logged[0], low) and np.allclose(logged[1], high)):
        raise InputError(f"{name} began with joint limits {logged[0].tolist()}..{logged[1].tolist()}, the calibration has "
                         f"{np.asarray(low).tolist()}..{np.asarray(high).tolist()}: resume with the calibration the run began with")
    return path, seed, bab.BabbleConfig(**fields)._replace(trials=trials)


def next_session(folder: str, records: list) -> int:
    """1 + the highest session a folder's log records or files name (a resume never reuses a session's files)."""
    seen = {int(r.get("session", 1)) for r in records}
    for name in os.listdir(folder):
        stem = os.path.splitext(name)[0]
        if stem.startswith(("preview-", "report-")) and stem.split("-", 1)[1].isdigit():
            seen.add(int(stem.split("-", 1)[1]))
    return 1 + max(seen | {1})


def _first_frame(camera: cam.Camera, source: str, timeout: float) -> cam.Frame:
    f = camera.next(0, timeout)
    if f is None:
        raise InputError(f"--camera {source!r} gave no frame in {timeout:g} s ({camera.lost or 'nothing came'})")
    return f


def _check_path_in(path, size_wh) -> None:
    w, h = size_wh
    if path.min() < 0 or path[:, 0].max() > w - 1 or path[:, 1].max() > h - 1:
        raise InputError(f"the path ({path.min(0).round().tolist()}..{path.max(0).round().tolist()} px) leaves the camera's "
                         f"{w}x{h} picture: give --centre/--size (or pixel points) inside it")


def _with_camera_size(header, data, size, source: str):
    """A new log's header with the camera's frame size (what ``cpgjax imitate --inverse`` checks a mentor video
    against); on resume, the camera must give frames of the size the log began with."""
    if header is not None:
        return {**header, "camera_size": [int(x) for x in size]}
    logged = data.header.get("camera_size")
    if logged is not None and tuple(logged) != tuple(size):
        raise InputError(f"--camera {source!r} gives {size[0]}x{size[1]} frames but the log began with {logged[0]}x{logged[1]}: "
                         "resume with the camera (and size) the run began with")
    return None


def babble(req: Request, say=None) -> Outcome:
    kind, port_name, baud = req.device
    cal = calib.load(req.calibration)
    if cal.kind != kind:
        raise InputError(f"--device is a {kind} but {req.calibration!r} is a {cal.kind} calibration; use a matching pair")
    low, high = sv.joint_limits(cal)
    inputs = (req.calibration, req.path if req.path and os.path.exists(req.path) else None)
    check_out(req, inputs)
    if req.resume:
        data = record.read(req.out)
        path, seed, config = from_header(data.header, req.config.trials, low, high, os.path.join(req.out, record.LOG_NAME))
        records, session = data.records, next_session(req.out, data.records)
        header = None
    else:
        path = bab.resample_closed(visual_path(req.path, req.centre, req.size), req.config.goal_step)
        seed, config, records, session, data = req.seed, req.config, [], 1, None
        header = header_of(req, path, low, high)
    live = tr.make(config, path, low, high, seed)
    # A log this rule does not replay is refused here, before the camera and the port open.
    replayed = tr.replay(live, [r for r in records if r.get("kind") == "trial"], os.path.join(req.out, record.LOG_NAME))
    detector = marker.Detector(np.asarray(req.prototype, np.float64), position="centroid")

    from cpgjax.hardware.cli import open_port  # pyserial with it

    camera = appender = port = preview = None
    stop = Stop()
    old = {}
    try:
        cap = cam.open_capture(req.camera)
        camera = cam.Camera(cap, detector, kind=cam.kind_of(req.camera), stall=req.camera_stall).start()
        first = _first_frame(camera, req.camera, cam.OPEN_TIMEOUT_S)
        _check_path_in(path, first.size)
        header = _with_camera_size(header, data, first.size, req.camera)
        port = open_port(port_name, baud)
        os.makedirs(req.out, exist_ok=True)
        preview = pv.Preview(os.path.join(req.out, f"preview-{session}.avi"), 1.0 / camera.period if camera.period else 15.0, path)
        camera.on_frame = preview.on_frame
        appender = record.create(req.out, header) if data is None else record.open_append(req.out, data)
        old = {sig: signal.signal(sig, lambda n, f: stop.request(signal.Signals(n).name)) for sig in (signal.SIGINT, signal.SIGTERM)}
        session_ = Session(req.out, live, sv.Servos(cal, port, stop), camera, appender, stop, records, session, req.settings,
                           preview, replayed=replayed, **({} if say is None else {"say": say}))
        return session_.run()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        for part in (camera, preview, appender, port):
            if part is not None:
                try:
                    part.close()
                except Exception:  # noqa: BLE001 - closing what is already gone
                    pass
