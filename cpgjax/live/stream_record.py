"""``cpgjax stream MODEL ... --record DIR --camera SOURCE --mentor MENTOR_VIDEO``: film the puppet while the
CPG plays and report its tracked loop against the mentor's (``live.imitator``).

Hooked thinly into ``cpgjax.hardware.cli``: ``add_options`` registers the options (loading nothing heavy),
``stream`` wraps the stream's play. Before any port opens: the folder, the mentor video, the marker's
colour, the camera's first frame and its size against the mentor video's (they must agree: the inverse
model maps that camera's pixels). Then the camera is filmed (``live.recording``) while the stream plays;
after the stream's own telemetry line, one line on stderr gives the nRMSE and the period error.

``--time-factor F`` is the puppet's time per wall second (a ``cpgjax rig --time-factor F``; 1 for a real
puppet): the CPG plays F times faster on the wall clock and the recording's times are scaled by F, so
the loop is compared in the puppet's time; the calibration's ``max_speed`` is scaled by F too (the rig's
servos slew at their speed in the puppet's time). Without ``--duration`` the CPG plays six of its loops; the
measured ones start a loop after the ramp onto the CPG.
"""
from __future__ import annotations

import os
import sys

from cpgjax.cli_args import positive
from cpgjax.errors import InputError

LOOPS = 6.0  # loops played without --duration: the ramp onto the CPG, one loop for the swing to die out, three or more measured
MAX_TIME_FACTOR = 4.0


def add_options(s) -> None:
    s.add_argument("--record", metavar="DIR", help="film --camera while the CPG plays and report the imitator's tracked loop "
                                                   "against --mentor's in DIR (imitator.mp4, fig8.png, report.json)")
    s.add_argument("--camera", help="with --record: a device index (0), a video-stream URL, or a video file")
    s.add_argument("--mentor", metavar="VIDEO", help="with --record: the mentor video the CPG imitates (same camera size)")
    s.add_argument("--marker-rgb", default=None, help="with --record: the palm marker's colour, a name or r,g,b (default red)")
    s.add_argument("--marker-samples", default=None, help="with --record: .npy/.csv [N, 3] RGB samples of the marker (their median)")
    s.add_argument("--time-factor", default=None, metavar="F", help="with --record: the puppet's seconds per wall second "
                                                                   "(a rig's --time-factor; default 1)")
    s.add_argument("--camera-timeout", default=None, help="with --record: s without a frame before the camera counts as lost (default 3)")


def check_args(args) -> None:
    """Options of --record without it, or --record without its camera and mentor: one line."""
    extra = [o for o, v in (("--camera", args.camera), ("--mentor", args.mentor), ("--marker-rgb", args.marker_rgb),
                            ("--marker-samples", args.marker_samples), ("--time-factor", args.time_factor),
                            ("--camera-timeout", args.camera_timeout)) if v is not None]
    if args.record is None:
        if extra:
            raise InputError(f"{', '.join(extra)} only go with --record DIR")
        return
    if args.camera is None or args.mentor is None:
        raise InputError("--record needs --camera SOURCE (what films the puppet) and --mentor VIDEO (the loop it imitates)")
    if args.dry_run:
        raise InputError("--record films the puppet the servos move: drop --dry-run")


def time_factor(args) -> float:
    f = 1.0 if args.time_factor is None else positive("--time-factor")(args.time_factor)
    if f > MAX_TIME_FACTOR:
        raise InputError(f"--time-factor {args.time_factor} is above {MAX_TIME_FACTOR:g} (the rig's limit)")
    return f


def rig_time(cal, factor: float):
    """The calibration on a rig at ``factor`` puppet s per wall s: its servos slew ``factor`` times faster on the wall clock."""
    return cal._replace(servos=tuple(s._replace(max_speed=s.max_speed * factor) for s in cal.servos))


def stream(args, model, cal, cfg, play, report) -> int:
    """Check, open the camera, track the mentor; ``play(cfg, cal, on_tick)`` the stream while filming; ``report(result)``
    (the stream's own lines); then the comparison. Returns the exit status."""
    from cpgjax import files  # the work of --record loads MuJoCo, JAX and OpenCV: only with --record
    from cpgjax.imitation import pipeline  # MuJoCo, JAX: only with --record
    from cpgjax.imitation.cli import marker_prototype  # beside the imitation's other options
    from cpgjax.live import camera as cam  # OpenCV: only with --record
    from cpgjax.live import imitate, imitator  # MuJoCo, JAX, matplotlib: only with --record
    from cpgjax.live import recording as rec_io  # OpenCV: only with --record
    from cpgjax.vision import marker  # the detector: only with --record

    factor = time_factor(args)
    stall = 3.0 if args.camera_timeout is None else positive("--camera-timeout")(args.camera_timeout)
    files.check_out_dir(args.record, (args.model, args.calibration, args.mentor), imitator.OUTPUT_FILES, keep="mentor.mp4")
    if not os.path.isfile(args.mentor):
        raise InputError(f"--mentor {args.mentor!r}: no such video file")
    if args.marker_rgb is None:
        args.marker_rgb = "red"
    det = marker.Detector(marker_prototype(args), position="centroid")
    config = pipeline.default_config(progress=False)
    camera = cam.Camera(cam.open_capture(args.camera), det, kind=cam.kind_of(args.camera), stall=stall).start()
    try:
        first = camera.next(0, cam.OPEN_TIMEOUT_S)
        if first is None:
            raise InputError(f"--camera {args.camera!r} gave no frame in {cam.OPEN_TIMEOUT_S:g} s ({camera.lost or 'nothing came'})")
        mentor = imitator.Mentor(args.mentor, imitate.watch(args.mentor, det, first.size, config, f"--camera {args.camera}"),
                                 imitate.mentor_rate(args.mentor))
        cfg = cfg._replace(speed=cfg.speed * factor,
                           duration=cfg.duration if cfg.duration is not None else LOOPS * model.period / (cfg.speed * factor))
        os.makedirs(args.record, exist_ok=True)
        rec = rec_io.Recording(args.record, fps=15.0)
        camera.on_frame = rec.on_frame
        try:
            res = play(cfg, rig_time(cal, factor), rec.on_tick)
        except BaseException:
            rec.close()
            rec.remove()
            raise
        camera.on_frame = None
        rec.close()
        lost = camera.lost
    finally:
        camera.close()
    report(res)
    try:
        if lost is not None:
            raise InputError(f"camera lost while the CPG played ({lost}): no comparison")
        m = imitator.measure(rec, mentor, model, cal, res.telemetry.motion_ticks, factor, cfg.rate, config.max_missing)
        pipeline.copy_mentor(args.mentor, args.record)
        out = imitator.write(args.record, m, mentor, model, factor,
                              {**res.telemetry.summary(), "reason": res.reason, "rested": res.rested, "released": res.released})
    except InputError as e:
        print(f"cpgjax: record: {e}", file=sys.stderr, flush=True)
        return res.code or 1
    finally:
        rec.remove()
    print(f"cpgjax: record: {imitator.line(out)}", file=sys.stderr, flush=True)
    return res.code
