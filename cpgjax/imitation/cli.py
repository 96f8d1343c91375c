"""``cpgjax mentor`` and ``cpgjax imitate``: thin over ``imitation.mentor``
and ``imitation.pipeline`` (``cpgjax demo`` in ``cpgjax.commands`` runs both)."""
from __future__ import annotations

import json
import math
import os

from cpgjax import files
from cpgjax.cli_args import positive, seed_arg, whole
from cpgjax.errors import InputError

COLOURS = {"red": (0.85, 0.05, 0.05), "green": (0.05, 0.75, 0.1), "blue": (0.05, 0.15, 0.9), "magenta": (0.85, 0.05, 0.8),
           "yellow": (0.9, 0.85, 0.05), "cyan": (0.05, 0.8, 0.85)}


def parse_rgb(s: str, option: str = "--marker-rgb") -> tuple:
    """A colour name or three numbers in [0, 1] ("0.85,0.05,0.05")."""
    if s.lower() in COLOURS:
        return COLOURS[s.lower()]
    try:
        rgb = tuple(float(x) for x in s.replace(" ", "").split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0.0 <= x <= 1.0 for x in rgb):
        raise InputError(f"{option} {s!r} is not a colour: give one of {', '.join(COLOURS)} or three numbers in [0, 1] like 0.85,0.05,0.05")
    return rgb


def marker_prototype(args):
    """The marker's colour prototype (RGB 0..255) of ``--marker-samples`` (their per-channel median) or ``--marker-rgb``."""
    import numpy as np  # the prototype is an array (the command line itself needs no NumPy)

    if args.marker_samples:
        from cpgjax import recording  # the samples file is read like a demo (.npy/.csv)
        from cpgjax.vision import marker  # the prototype rule lives beside the detector

        return marker.prototype_from_samples(recording.load(args.marker_samples))
    return np.asarray(parse_rgb(args.marker_rgb), np.float64) * 255


def pipeline_config(args):
    from cpgjax.imitation import pipeline  # MuJoCo and MJX load with it: only the imitation commands pay for them

    cfg = pipeline.default_config(puppet=args.puppet, marker_rgb=parse_rgb(args.marker_rgb),
                                  marker_rgb_right=parse_rgb(args.marker_rgb_right, "--marker-rgb-right"), limbs=args.limbs,
                                  seed=args.seed, progress=not args.quiet)
    b = cfg.babble
    if args.babble_batch is not None:
        b = b._replace(batch=whole("--babble-batch")(args.babble_batch))
    if args.babble_trials is not None:
        b = b._replace(trials=whole("--babble-trials")(args.babble_trials))
    return cfg._replace(babble=b)


def mentor_config(args):
    from cpgjax.imitation import mentor  # MuJoCo loads with it: only the imitation commands pay for it

    over = {"shape": args.path}
    if args.period is not None:
        over["period"] = positive("--period")(args.period)
    if args.loops is not None:
        over["loops"] = positive("--loops")(args.loops)
    if args.size is not None:
        over["size"] = positive("--size")(args.size)
    if args.lag is not None:
        try:
            over["lag"] = float(args.lag)
        except ValueError:
            over["lag"] = float("nan")
        if not math.isfinite(over["lag"]):
            raise InputError(f"--lag must be a number (a fraction of a period), got {args.lag!r}")
    return mentor.default_config(**over)


def cmd_mentor(args) -> int:
    from cpgjax.imitation import pipeline  # MuJoCo and MJX load with it: only the imitation commands pay for them

    out = args.out
    files.check_output(out, "video", inputs=(args.path, args.puppet), suffixes=(".mp4",))
    perf = pipeline.record_mentor(out, mentor_config(args), pipeline_config(args))
    size = perf.path[:, :2].max(0) - perf.path[:, :2].min(0)
    palms = " with each palm" if perf.path.shape[1] > 2 else ""
    print(f"filmed {len(perf.uv)} frames at {perf.rate:g} FPS of the mentor drawing a {size[0]:.0f}x{size[1]:.0f} px "
          f"{os.path.basename(str(args.path))}{palms}; saved {out}")
    return 0


def cmd_imitate(args) -> int:
    from cpgjax.imitation import pipeline  # MuJoCo and MJX load with it: only the imitation commands pay for them

    if args.inverse is not None:
        return _imitate_with_inverse(args)
    files.check_out_dir(args.out, (args.video, args.puppet), pipeline.OUTPUT_FILES, keep="mentor.mp4")
    s = pipeline.imitate(args.video, pipeline_config(args), args.out)
    print(json.dumps(s, indent=2, default=float) if args.json else pipeline.format_summary(s))
    return 0


def _imitate_with_inverse(args) -> int:
    from cpgjax.live import imitate  # MuJoCo, JAX and OpenCV load with it

    if args.babble_batch is not None or args.babble_trials is not None:
        raise InputError("--inverse takes the inverse model babbling already learned: drop --babble-batch and --babble-trials")
    inputs = (args.video, os.path.join(args.inverse, "inverse.npz"), os.path.join(args.inverse, "babble.jsonl"))
    files.check_out_dir(args.out, inputs, imitate.OUTPUT_FILES, keep="mentor.mp4")
    s = imitate.imitate(args.video, args.inverse, pipeline_config(args), args.out)
    print(json.dumps(s, indent=2, default=float) if args.json else imitate.format_summary(s))
    return 0


def add_common(p):
    p.add_argument("--puppet", help="marionette MJCF (default: the built-in one); needs the 'marker' site and 'front' camera "
                                    "('marker_right' too for --limbs both)")
    p.add_argument("--marker-rgb", default="red", help="(left) palm marker colour: a name (red, green, blue, ...) or R,G,B in [0, 1] (default red)")
    p.add_argument("--marker-rgb-right", default="blue", help="right palm marker colour for --limbs both (default blue)")
    p.add_argument("--limbs", default="left", choices=("left", "both"),
                   help="limbs that imitate: left (the seed's left arm; default) or both arms (both palms marked, a 4-D CPG)")
    p.add_argument("--babble-batch", help="puppets babbling in parallel (default 8)")
    p.add_argument("--babble-trials", help="babbling trials per puppet (default 700)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of babbling and the CPG fit (0 .. 2^32-1)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_mentor_options(p):
    p.add_argument("--path", default="heart", help="closed path the palm draws: heart, bean, ellipse or a .npy/.csv [M, 2] loop (default heart)")
    p.add_argument("--period", help="seconds per loop (default 4)")
    p.add_argument("--loops", help="loops filmed (default 4.5)")
    p.add_argument("--size", help="path size in px (longer side; default: fitted to the imitator's reach)")
    p.add_argument("--lag", help="--limbs both: fraction of a period the right palm runs behind the left (default 0: mirrored, in step)")


def register(sub) -> None:
    p = sub.add_parser("mentor", help="film a scripted puppeteer making the palm (or both palms) draw a closed path (mp4, 640x480, 20 FPS)")
    p.add_argument("--out", required=True, help="video file to write (.mp4)")
    add_mentor_options(p)
    add_common(p)
    p.set_defaults(func=cmd_mentor)

    p = sub.add_parser("imitate", help="learn the palm loop in a mentor video and reproduce it with a CPG on the imitator")
    p.add_argument("video", help="mentor video (mp4 from the puppet's camera)")
    p.add_argument("--out", default="cpgjax-imitation", help="output folder (default ./cpgjax-imitation)")
    p.add_argument("--json", action="store_true", help="print the whole summary as JSON")
    p.add_argument("--inverse", metavar="DIR", help="use the inverse model babbling learned in DIR (`cpgjax babble` on a real rig, "
                                                    "or a `cpgjax imitate` output) instead of babbling in MJX; the mentor video must "
                                                    "have that camera's frame size")
    add_common(p)
    p.set_defaults(func=cmd_imitate)
