"""Core commands: fit, simulate, check, demo (thin over the library)."""
from __future__ import annotations

import os
import sys

import numpy as np

from cpgjax import demonstration, files, fit, network, oscillators, report
from cpgjax import model as model_io
from cpgjax.network import io as network_io
from cpgjax.cli_args import MAX_CHECK_GRID, PLOT_SUFFIXES, add_base_option, dump_json, open_model, positive, seed_arg
from cpgjax.errors import InputError
from cpgjax.live import demo_cli
from cpgjax.simulate import simulate


DEFAULT_RATE = 100.0  # Hz, where neither --rate nor a time column says


def demo_rate(rec, given: str | None, path: str) -> float:
    """The demo's sampling rate: --rate, or its time column's; both, they must agree (within 1 %)."""
    if given is None:
        return rec.rate if rec.rate is not None else DEFAULT_RATE
    rate = positive("--rate")(given)
    if rec.rate is not None and abs(rate - rec.rate) > 0.01 * rec.rate:
        raise InputError(f"--rate {rate:g} Hz disagrees with the time column of {path!r} ({rec.rate:.6g} Hz, {rec.source}); "
                         "drop --rate to use the time column, or fix the recording")
    return rate


def cmd_fit(args) -> int:
    files.check_output(args.out, "model", inputs=(args.demo, args.base), suffixes=(".npz",))
    rec = demonstration.read(args.demo)
    rate = demo_rate(rec, args.rate, args.demo)
    data = rec.data
    if not 4 <= args.width <= 1024 or not 1 <= args.steps <= 10**6:
        raise InputError("--width must be 4 .. 1024 and --steps 1 .. 1000000")
    cfg = fit.default_config(base=args.base, width=args.width, steps=args.steps)
    oscillators.get(args.base)  # a bad --base fails before any work
    res = fit.fit(data, rate, config=cfg, seed=args.seed, name=os.path.basename(args.demo))
    if args.base not in oscillators.BUILTIN:
        oscillators.trust(args.base)  # the user ran this exact source: opening its models may run it again
    model_io.save(args.out, res.model)
    cf = res.cycle_fit
    if rec.rate is not None:
        print(f"time column: {rate:.6g} Hz ({rec.source})")
    print(f"fitted {res.model.dim}-D CPG ({args.base} base) to {args.demo}: period {res.model.period:.4f} s from "
          f"{cf.loops} loops ({cf.transient_s:.2f} s transient dropped, noise {cf.noise:.2%} of size, "
          f"{cf.harmonics} harmonics), loss {res.loss:.4g}, {res.seconds:.1f} s")
    print(f"saved {args.out}")
    warning = fit.check_warning(res.model.meta["info"], os.path.basename(args.demo))
    if warning:
        print(warning, file=sys.stderr)
    return 0


def load_x0(path: str, dim: int) -> np.ndarray:
    if not os.path.exists(path):
        raise InputError(f"X0 file {path!r} does not exist")
    if not path.endswith(".npy"):
        raise InputError(f"X0 file {path!r} must be a .npy array of shape [B, {dim}]")
    try:
        x0 = np.load(path, allow_pickle=False)
    except Exception as e:
        raise InputError(f"cannot read X0 file {path!r}: {type(e).__name__}") from None
    if x0.dtype.kind not in "fiu":
        raise InputError(f"X0 file {path!r} is not numeric ({x0.dtype})")
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[0] < 1:
        raise InputError(f"X0 has shape {x0.shape}; give [B, {dim}] (one row per start)")
    if x0.shape[1] != dim:
        raise InputError(f"X0 has D = {x0.shape[1]} columns but the model is {dim}-D; give [B, {dim}]")
    if not np.all(np.isfinite(x0)):
        raise InputError("X0 contains NaN or inf; give finite initial states")
    return x0.astype(np.float32)


def open_network(args):
    """The network file ``args.model`` names, or None where it is a model file (``--base``: every unit's oscillator)."""
    n = network_io.units_in(args.model) if os.path.isfile(args.model) else None
    if n is None:
        return None
    return network.load(args.model, base_files=None if args.base_file is None else [args.base_file] * n)


def cmd_simulate(args) -> int:
    files.check_output(args.out, "trajectory", inputs=(args.model, args.x0, args.base_file), suffixes=(".npy",))
    duration = positive("--duration")(args.duration)
    dt = positive("--dt")(args.dt)
    net = open_network(args)
    if net is not None:
        if args.method != "rk4":
            raise InputError(f"--method {args.method}: a network steps with RK4 only (its filters and phases with its units); drop --method")
        x0 = load_x0(args.x0, sum(net.dims))
        traj = network.simulate(net, x0, duration, dt)
    else:
        m = open_model(args)
        x0 = load_x0(args.x0, m.dim)
        traj = simulate(m, x0, duration, dt, args.method)
    files.save_npy(args.out, traj)
    print(f"simulated {traj.shape[0]} start(s) for {traj.shape[1] - 1} steps of {dt:g} s ({args.method}); saved {args.out} {traj.shape}")
    return 0


def cmd_check(args) -> int:
    if args.plot is not None:
        files.check_output(args.plot, "plot", inputs=(args.model, args.base_file), suffixes=PLOT_SUFFIXES)
    if not 4 <= args.grid <= MAX_CHECK_GRID:
        raise InputError(f"--grid must be 4 .. {MAX_CHECK_GRID} for the report; sweep larger grids with `cpgjax basin --grid N`")
    net = open_network(args)
    if net is not None:
        return _check_network(args, net)
    m = open_model(args)
    rep = report.check(m, grid=args.grid, seed=args.seed)
    if args.plot:
        from cpgjax import plots  # matplotlib (~0.4 s) only when a plot is asked for

        plots.save_model_figure(m, args.plot)
    if args.json:
        print(dump_json(rep))
    else:
        print(report.format_text(rep))
        if args.plot:
            print(f"saved {args.plot}")
    return 0


def _check_network(args, net) -> int:
    if args.plot:
        raise InputError("--plot draws a single model; for a network's joints and phases run "
                         "experiments/gait_transitions.py, or check each unit's model")
    rep = network.check(net)
    if args.json:
        print(dump_json(rep))
        return 0
    lock = rep["lock"]
    print(f"network of {len(rep['units'])} units, period {rep['period_s']:.4f} s: "
          f"{'locked' if lock['locked'] else 'NOT locked'} in {lock['time_periods']:.2f} periods from a quarter cycle off, "
          f"steady phase error {lock['steady_error_deg']:.2f} deg")
    for u, e, r in zip(rep["units"], rep["shape_nrmse"], rep["largest_step_ratio"]):
        print(f"  {u['name']}: {u['dim']}-D {u['base']} unit, shape nRMSE {e:.2%} of its own cycle, "
              f"largest step {r:.2f} x its steady cycle's")
    return 0


def cmd_trust_base(args) -> int:
    if not args.file.endswith(".py") or not os.path.isfile(args.file):
        raise InputError(f"{args.file!r} is not an existing .py file; give the oscillator's source file")
    digest = oscillators.trust(args.file)
    print(f"trusted {args.file} (sha256 {digest[:12]}…): models fitted on it now open without --base")
    return 0


def cmd_demo(args) -> int:
    rig = demo_cli.demo_of(args)
    if rig is not None:
        return _demo_rig(args.out, rig)
    from cpgjax.imitation import pipeline  # MuJoCo, MJX and OpenCV (~3 s) only for the demo

    out = args.out
    files.check_out_dir(out, (), pipeline.OUTPUT_FILES)
    os.makedirs(out, exist_ok=True)
    summary = pipeline.demo(out, config=pipeline.default_config(limbs=args.limbs))
    print(pipeline.format_summary(summary))
    return 0


def _demo_rig(out: str, rig) -> int:
    from cpgjax.live import demo  # MuJoCo, MJX, OpenCV and the rig only for demo --rig

    files.check_out_dir(out, (), demo.OUTPUT_FILES)
    print(demo.format_summary(demo.run(out, rig)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("fit", help="learn a CPG from a periodic demonstration (.npy/.csv, [T, D])")
    p.add_argument("demo", help="demo file, .npy or .csv of shape [T, D] (D >= 2), rows uniformly sampled")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--rate", default=None, help="sampling rate of the demo in Hz (default: the demo's time column if it has one, else 100)")
    p.add_argument("--base", default="hopf", help="base oscillator: hopf, vanderpol, a module or a .py file (default hopf)")
    p.add_argument("--seed", type=seed_arg, default=0, help="random seed of the map initialisation and training batches (0 .. 2^32-1)")
    p.add_argument("--width", type=int, default=64, help="hidden units per layer of f1 and f2 (default 64)")
    p.add_argument("--steps", type=int, default=3000, help="training steps (default 3000)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("simulate", help="roll a CPG (or a network of them) out from initial states")
    p.add_argument("model", help="model file from `cpgjax fit`, or a network from `cpgjax couple`")
    p.add_argument("--x0", required=True, help=".npy of shape [B, D]: initial states in the demo's units "
                                                "(a network: every unit's joints, in the order of its models)")
    p.add_argument("--duration", required=True, help="seconds to simulate")
    p.add_argument("--dt", required=True, help="integration step in seconds (period/200 is plenty)")
    p.add_argument("--method", choices=("rk4", "euler"), default="rk4", help="rk4 (default) or euler (seed eq. 8)")
    p.add_argument("--out", required=True, help="output .npy, [B, N+1, D] with TRAJ[:, 0] = X0")
    add_base_option(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("check", help="limit-cycle report: orbital error, period, basin, recovery, Floquet "
                                     "(a network: each unit, the phase lock and its error)")
    p.add_argument("model", help="model file from `cpgjax fit`, or a network from `cpgjax couple`")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--plot", help="also draw the field, cycles, margins and tracks to this PNG")
    p.add_argument("--grid", type=int, default=48, help="basin grid per side for 2-D models (default 48)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the report's random starts (0 .. 2^32-1)")
    add_base_option(p)
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("trust-base", help="trust a base oscillator file: models fitted on it open without --base",
                       description="Register a user's oscillator file (a copy keyed by its SHA-256 in "
                                   "$CPGJAX_CONFIG_DIR or ~/.config/cpgjax/oscillators). A model names its base by that hash; "
                                   "opening one runs no code that was not trusted this way or passed with --base.")
    p.add_argument("file", help="the oscillator .py file (defines OSCILLATOR = Oscillator(...))")
    p.set_defaults(func=cmd_trust_base)

    p = sub.add_parser("demo", help="run the main demo (seed Fig. 1/8): a scripted mentor draws a heart with the puppet's palm, the imitator babbles, learns a CPG and reproduces it")
    p.add_argument("--out", default="cpgjax-demo", help="output folder (default ./cpgjax-demo)")
    p.add_argument("--limbs", default="left", choices=("left", "both"), help="left palm (default) or both palms, mirrored hearts")
    demo_cli.add_options(p)
    p.set_defaults(func=cmd_demo)
