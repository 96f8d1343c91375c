"""``cpgjax bench peers``: thin over ``cpgjax.bench.peers``."""
from __future__ import annotations

import shlex

from cpgjax.bench import peers
from cpgjax.bench.reproduce import BASIN_GRID, QUICK_BASIN_GRID
from cpgjax.cli_args import option_type, positive, seed_arg, whole
from cpgjax.errors import InputError

DEFAULT_OUT = "cpgjax-bench-peers"


def register(subparsers):
    p = subparsers.add_parser("bench", help="benchmarks against peer methods",
                              description="Benchmarks against peer methods on the same recordings, by the same measures.")
    sub = p.add_subparsers(dest="bench_command", metavar="BENCH", parser_class=type(p))
    sub.required = True
    q = sub.add_parser("peers", help="cpgjax vs rhythmic DMPs vs an adaptive-frequency-oscillator CPG",
                       description="Run cpgjax (Hopf and Van der Pol bases), rhythmic DMPs (pydmps, 50/100/200 basis "
                                   "functions) and an AFO pool (our reference implementation of Righetti & Ijspeert 2006) "
                                   "on the default demos (shapes, iflow, mocap) and any DEMO files given; write report.md, "
                                   "results.json and a figure per demo into --out. Needs the bench extra: "
                                   "pip install -e '.[bench]'.")
    q.add_argument("demos", nargs="*", metavar="DEMO", help="extra demos: .npy or .csv [T, D] (a time column is read as such)")
    q.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT}; made if missing)")
    q.add_argument("--quick", action="store_true", help="3 demos of the suite (heart, IShape0, walk2d; shapes stand in "
                                                         "where data are absent), the Van der Pol base on heart only, "
                                                         "smaller basin sweeps: a few minutes")
    q.add_argument("--no-suite", action="store_true", help="run the DEMO files only")
    q.add_argument("--rate", type=option_type("--rate", positive("--rate")), default=100.0, help="sample rate of DEMO files without a time column (Hz, default 100)")
    q.add_argument("--data", default=None, metavar="DIR", help="folder holding iflow/ and mocap/ (default $CPGJAX_DATA or ../shared/data)")
    q.add_argument("--seed", type=seed_arg, default=0, help="seed of the fits, the demos' noise and the pushes (default 0)")
    q.add_argument("--basin-grid", type=option_type("--basin-grid", whole("--basin-grid", 2)), default=None, metavar="N",
                   help=f"cpgjax's basin sweeps: an N x N grid in 2-D, (2N/3)^2 starts N-D (default {BASIN_GRID}, "
                        f"{QUICK_BASIN_GRID} with --quick)")
    q.add_argument("--no-figures", action="store_true", help="no figures")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.set_defaults(func=run_peers)


def run_peers(args) -> int:
    try:
        import pydmps  # noqa: F401  # optional (the bench extra): checked when the bench runs, not by every command
        import similaritymeasures  # noqa: F401  # optional (the bench extra): checked when the bench runs
    except ImportError as e:
        raise InputError(f"cpgjax bench peers needs the bench extra ({e.name} is missing): pip install -e '.[bench]'") from None
    if args.no_suite and not args.demos:
        raise InputError("--no-suite needs DEMO files to run")
    if args.no_suite and args.quick:
        raise InputError("--quick picks demos of the suite; it does not go with --no-suite")
    peers.check_out(args.out, args.demos)  # before any file is read
    demos, notes = ([], []) if args.no_suite else peers.suite(quick=args.quick, data=args.data, seed=args.seed)
    demos = demos + [peers.user_demo(p, args.rate) for p in args.demos]
    grid = args.basin_grid or (QUICK_BASIN_GRID if args.quick else BASIN_GRID)
    command = " ".join(["cpgjax bench peers"] + (["--quick"] if args.quick else []) + (["--no-suite"] if args.no_suite else [])
                       + ([f"--basin-grid {args.basin_grid}"] if args.basin_grid else [])
                       + ([f"--out {shlex.quote(args.out)}"] if args.out != DEFAULT_OUT else [])
                       + ([f"--seed {args.seed}"] if args.seed else []) + [shlex.quote(p) for p in args.demos])
    res = peers.run(demos, args.out, seed=args.seed, figures=not args.no_figures, progress=not args.no_progress,
                    notes=notes, command=command, grid=grid, vdp=peers.QUICK_VDP if args.quick else peers.VDP_DEMOS)
    n = len(res["demos"])
    print(f"{n} demo(s), {sum(len(d['methods']) for d in res['demos'])} runs in {res['wall_seconds']:.0f} s: "
          f"{args.out}/report.md, {args.out}/results.json" + ("" if args.no_figures else f", {args.out}/figures/"))
    return 0
