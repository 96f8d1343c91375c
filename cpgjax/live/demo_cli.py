"""``cpgjax demo --rig``'s options, loading nothing heavy (``live.demo`` runs it)."""
from __future__ import annotations

from cpgjax.cli_args import seed_arg
from cpgjax.errors import InputError


def add_options(p) -> None:
    """`cpgjax demo`'s --rig options (loading nothing heavy)."""
    p.add_argument("--rig", action="store_true", help="the real-robot path on the rig: babble over serial + camera stream, imitate "
                                                      "with that inverse model, stream the CPG while filming, report")
    p.add_argument("--time-factor", default=None, metavar="F", help="--rig: the rig's simulated s per wall s (default 1; at most 4)")
    p.add_argument("--trials", default=None, help="--rig: babbling's trial budget (default 1000)")
    p.add_argument("--seed", type=seed_arg, default=None, help="--rig: babbling's random start and moves, and the CPG fit (default 0)")


def demo_of(args):
    """The ``live.demo.RigDemo`` of the command line (None without --rig), each option checked in one line."""
    from cpgjax.cli_args import positive, whole  # the option parsers (NumPy with them)

    if not args.rig:
        given = [o for o, v in (("--time-factor", args.time_factor), ("--trials", args.trials), ("--seed", args.seed)) if v is not None]
        if given:
            raise InputError(f"{', '.join(given)} only go with --rig")
        return None
    if args.limbs != "left":
        raise InputError("demo --rig babbles one arm (the rig's calibration lists the left arm's two servos): drop --limbs both")
    from cpgjax.live.demo import RigDemo  # MuJoCo, JAX and OpenCV load with it: only demo --rig pays

    d = RigDemo()
    if args.time_factor is not None:
        d = d._replace(time_factor=positive("--time-factor")(args.time_factor))
    if args.trials is not None:
        d = d._replace(trials=whole("--trials")(args.trials))
    if args.seed is not None:
        d = d._replace(seed=args.seed)
    return d
