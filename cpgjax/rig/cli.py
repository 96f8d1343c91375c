"""``cpgjax rig``: the simulated puppet behind an emulated Maestro and an MJPEG camera.

    cpgjax rig [--time-factor F] [--port P] [--fps N] [--size WxH] [--limbs left|both]
               [--calibration-out servos.toml] [--seconds S]

Prints three lines on stdout (``device: maestro:PTY``, ``camera: URL``,
``calibration: PATH``), runs until SIGINT/SIGTERM or ``--seconds``, then
stops everything and prints one summary line on stderr; exit 0. Bad input
is one line and exit 2, before anything starts.
"""
from __future__ import annotations

import math
import signal
import sys
import threading

from cpgjax.errors import InputError
from cpgjax.rig.config import LIMB_SERVOS, RigConfig, check, parse_size


def register(subparsers) -> None:
    p = subparsers.add_parser("rig", help="run the simulated puppet behind an emulated Maestro (pty) and a camera stream (MJPEG)",
                              description="Run the marionette in CPU MuJoCo, driven by the servo bytes written to an emulated "
                                          "Pololu Maestro on a pseudo-terminal, filmed by its camera as an MJPEG stream on "
                                          "127.0.0.1. Stream a model onto it with `cpgjax stream MODEL --device maestro:PTY "
                                          "--calibration PATH`; open the camera with cv2.VideoCapture(URL).")
    p.add_argument("--time-factor", default="1", metavar="F", help="simulated seconds per wall second (default 1; 0.5 = half speed)")
    p.add_argument("--port", default="0", metavar="P", help="camera TCP port on 127.0.0.1 (default 0: any free port, printed)")
    p.add_argument("--fps", default=str(RigConfig().fps), metavar="N", help=f"camera frames per second (default {RigConfig().fps:g})")
    p.add_argument("--size", default="640x480", metavar="WxH", help="camera frame size (default 640x480, the seed's VGA)")
    p.add_argument("--limbs", default="left", choices=tuple(LIMB_SERVOS), help="servos the calibration lists (default left: 2)")
    p.add_argument("--calibration-out", default=None, metavar="PATH",
                   help="write the servo calibration (TOML) here (default: a temporary file, removed on exit)")
    p.add_argument("--seconds", default=None, metavar="S", help="stop after this many seconds of wall time (default: at SIGINT/SIGTERM)")
    p.set_defaults(func=_rig)


def _number(flag: str, text: str, *, integer: bool = False):
    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise InputError(f"{flag} {text!r} is not {'an integer' if integer else 'a number'}") from None
    if not integer and not math.isfinite(v):
        raise InputError(f"{flag} {text!r} must be a finite number")
    return v


def config_from(args) -> tuple[RigConfig, float | None]:
    """The rig's config and the run's length from the command line, checked (InputError)."""
    seconds = None if args.seconds is None else _number("--seconds", args.seconds)
    if seconds is not None and seconds <= 0:
        raise InputError(f"--seconds {args.seconds!r} must be positive")
    config = RigConfig(time_factor=_number("--time-factor", args.time_factor), port=_number("--port", args.port, integer=True),
                       fps=_number("--fps", args.fps), size=parse_size(args.size), limbs=args.limbs,
                       calibration_out=args.calibration_out)
    return check(config), seconds


def _rig(args) -> int:
    config, seconds = config_from(args)
    from cpgjax.rig.rig import Rig  # MuJoCo, MJX and OpenCV load with it: only `cpgjax rig` pays for them
    stop = threading.Event()
    why = ["--seconds"]

    def request(signum, _frame):
        why[0] = signal.Signals(signum).name
        stop.set()

    old = {s: signal.signal(s, request) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Rig(config) as r:
            print(f"device: {r.device}", flush=True)
            print(f"camera: {r.url}", flush=True)
            print(f"calibration: {r.calibration_path}", flush=True)
            stop.wait(seconds)
            st = r.stats()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(f"cpgjax: rig stopped by {why[0]} after {st['wall_s']:.1f} s: physics at {st['realtime_factor'] or 0:.3f}x real time "
          f"(asked {config.time_factor:g}x; {st['slips']} slip(s), {st['slipped_s']:.2f} s given up), camera "
          f"{st['frames_rendered']} frames ({st['fps_rendered'] or 0:.1f} fps, {st['frames_missed']} slots missed), "
          f"{st['frames_served']} served", file=sys.stderr, flush=True)
    return 0
