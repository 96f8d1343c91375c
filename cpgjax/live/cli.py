"""``cpgjax babble``: Table I on real servos through a real camera (``live.babble``).

    cpgjax babble --device maestro:PORT --calibration servos.toml --camera SOURCE --path heart --out DIR
    cpgjax babble --device maestro:PORT --calibration servos.toml --camera SOURCE --resume DIR

Exit status: 0 swept and reprojected; 1 a fault (camera, marker, port, device) or an unswept
path; 130/143 SIGINT/SIGTERM; 2 bad input (before anything moves).
"""
from __future__ import annotations

import sys

from cpgjax.cli_args import positive, seed_arg, whole
from cpgjax.errors import InputError


def _pair(option: str):
    def parse(text):
        try:
            u, v = (float(x) for x in str(text).replace(" ", "").split(","))
        except ValueError:
            raise InputError(f"{option} {text!r} is not U,V: give two pixel numbers like 471,170") from None
        return (u, v)
    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser("babble", help="motor babbling on real servos through a real camera (seed Table I) -> inverse model",
                              description="Babble the servos of --calibration along --path as the camera sees it (seed Table I), "
                                          "logging every (command, marker, time) pair to DIR/babble.jsonl as it happens; then "
                                          "train the inverse model (DIR/inverse.npz) and measure its reprojection on the rig.")
    p.add_argument("--device", required=True, help="maestro:PORT[@BAUD] or dynamixel:PORT[@BAUD]")
    p.add_argument("--calibration", required=True, help="servo calibration (TOML): limits, slew, rest")
    p.add_argument("--camera", required=True, help="a device index (0), a video-stream URL, or a video file (a replay)")
    p.add_argument("--out", metavar="DIR", help="new (or empty) folder for the log, the inverse model, the report and the preview")
    p.add_argument("--resume", metavar="DIR", help="go on with the log in DIR (path, seed and rule from its header)")
    p.add_argument("--path", default=None, help="the loop to sweep: heart|bean|ellipse|... or a .npy/.csv of [M, 2] pixel points "
                                                "(default heart)")
    p.add_argument("--centre", default=None, help="U,V px: where a shape's centre sits in the picture (default 471,170)")
    p.add_argument("--size", default=None, help="px: a shape's longer side (default 50)")
    p.add_argument("--trials", default="1000", help="trial budget (default 1000; may be raised on --resume)")
    p.add_argument("--seed", type=seed_arg, default=None, help="random start and moves (default 0)")
    p.add_argument("--marker-rgb", default="red", help="the palm marker's colour: a name or r,g,b in [0, 1] (default red)")
    p.add_argument("--marker-samples", default=None, help=".npy/.csv [N, 3] RGB 0..255 samples of the marker under your light "
                                                          "(the prototype is their median; overrides --marker-rgb)")
    p.add_argument("--settle-tol", default="0.5", help="px: successive marker positions this close count as settled (default 0.5)")
    p.add_argument("--settle-window", default="0.5", help="s of successive frames that must agree (default 0.5, at least 4 frames)")
    p.add_argument("--settle-dead", default="0.35", help="s after a move before a frame counts: the servo's and camera's latency "
                                                        "(default 0.35)")
    p.add_argument("--settle-timeout", default="4", help="s after a move: judge the latest reading anyway (default 4)")
    p.add_argument("--marker-timeout", default="5", help="s without the marker before babbling stops (default 5)")
    p.add_argument("--camera-timeout", default="3", help="s without a frame: the camera is lost (default 3)")
    p.add_argument("--neutral", default=None, help="px: a move that changes the reading less is kept (a slack string reeled in; "
                                                   "default 0.05, for a noiseless picture: raise it to your camera's noise)")
    p.add_argument("--inverse-steps", default="3000", help="training steps of the inverse MLP (default 3000)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_babble)


def request(args):
    from cpgjax.hardware.cli import parse_device  # pyserial loads with it: only commands that open a port pay
    from cpgjax.imitation import babbling as bab  # JAX and MuJoCo load with it: only `cpgjax babble` pays for them
    from cpgjax.imitation.cli import marker_prototype  # beside the imitation's other options (it loads nothing heavy itself)
    from cpgjax.live import babble, run, settle  # JAX, MuJoCo, OpenCV: only `cpgjax babble` pays for them

    if bool(args.out) == bool(args.resume) and not (args.out and args.resume and args.out == args.resume):
        raise InputError("give --out DIR for a new run or --resume DIR to go on with one")
    resume = bool(args.resume)
    if resume and any(v is not None for v in (args.path, args.centre, args.size, args.seed, args.neutral)):
        raise InputError("--resume takes the path, the seed and the rule from the log: drop --path, --centre, --size, --seed "
                         "and --neutral")
    proto = marker_prototype(args)
    s = settle.SettleConfig(tol=positive("--settle-tol")(args.settle_tol), window=positive("--settle-window")(args.settle_window),
                            dead=positive("--settle-dead")(args.settle_dead), timeout=positive("--settle-timeout")(args.settle_timeout))
    settings = run.Settings(settle=s, marker_timeout=positive("--marker-timeout")(args.marker_timeout),
                            inverse_steps=whole("--inverse-steps")(args.inverse_steps), progress_every=0.0 if args.quiet else 10.0)
    config = bab.BabbleConfig(start_trials=1, trials=whole("--trials")(args.trials))
    if args.neutral is not None:
        config = config._replace(neutral=positive("--neutral")(args.neutral))
    return babble.Request(parse_device(args.device), args.calibration, args.camera, args.resume or args.out, resume,
                          args.path or "heart", _pair("--centre")(args.centre) if args.centre else None,
                          positive("--size")(args.size) if args.size else None, 0 if args.seed is None else args.seed,
                          config, settings, proto, positive("--camera-timeout")(args.camera_timeout))


def _babble(args) -> int:
    from cpgjax.live import babble  # JAX, MuJoCo, OpenCV: only `cpgjax babble` pays for them

    out = babble.babble(request(args))
    print(f"cpgjax: babble {out.line}", file=sys.stderr, flush=True)
    return out.code
