"""``cpgjax basin MODEL``: sweep a model's basin of attraction, print it, draw it."""
from __future__ import annotations

import math
import os

import jax

from cpgjax import basin, files
from cpgjax.basin import plots
from cpgjax.cli_args import PLOT_SUFFIXES, add_base_option, dump_json, memory_arg, open_model, seed_arg
from cpgjax.errors import InputError


def _use_all_cpu_cores():
    """One JAX CPU device per core (must precede JAX's backend start), so the
    sweep's sharding uses every core. A user's own XLA_FLAGS/JAX settings win."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    try:
        if jax.config.jax_num_cpu_devices in (None, -1, 1) and n > 1:
            jax.config.update("jax_num_cpu_devices", n)
    except Exception:  # backend already started (e.g. in-process callers): keep its devices
        pass


def register(subparsers):
    p = subparsers.add_parser("basin", help="sweep a model's basin of attraction",
                              description="Roll out a grid (2-D) or quasi-random starts (N-D) and report which "
                                          "reach the learned limit cycle, how fast, and where on it.")
    p.add_argument("model", help="model file (.npz from `cpgjax fit`)")
    p.add_argument("--grid", type=int, default=256, help="2-D: N x N grid of starts (default 256)")
    p.add_argument("--starts", type=int, default=65536, help="N-D: number of quasi-random starts (default 65536)")
    p.add_argument("--memory", type=memory_arg, default=None, metavar="SIZE",
                   help="host-memory budget of the sweep, e.g. 8G (default: half the free memory, at most 4G); "
                        "a sweep that would need more is refused before it starts")
    p.add_argument("--tube", type=float, default=None, metavar="RADIUS",
                   help="N-D: start in the margin tube scaled by RADIUS instead of the box")
    p.add_argument("--box", type=float, nargs="+", default=None, metavar="LO_HI",
                   help="box lo_0 hi_0 lo_1 hi_1 ... (demo units; default: cycle's bounding box grown 50%%)")
    p.add_argument("--grow", type=float, default=0.5, help="default box growth (default 0.5)")
    p.add_argument("--duration", type=float, default=None, help="seconds per start (default 5 periods)")
    p.add_argument("--dt", type=float, default=None, help="integration step in s (default period/200)")
    p.add_argument("--tol", type=float, default=0.01, help="convergence distance, fraction of cycle size (0.01)")
    p.add_argument("--method", choices=("euler", "rk4"), default="euler")
    p.add_argument("--backend", choices=("auto", "reference", "native", "xla", "pallas"), default="auto")
    p.add_argument("--chunk", type=int, default=None, help="starts in flight at once (bounds memory)")
    p.add_argument("--seed", type=seed_arg, default=0, help="quasi-random scrambling seed (N-D; 0 .. 2^32-1)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", metavar="PNG", default=None, help="save the field view and the basin map")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_base_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    _use_all_cpu_cores()
    if args.plot is not None:
        files.check_output(args.plot, "plot", inputs=(args.model, args.base_file), suffixes=PLOT_SUFFIXES)
    if args.grid < 2 or args.starts < 1:
        raise InputError(f"--grid must be at least 2 and --starts at least 1, got {args.grid} and {args.starts}")
    for name, v in (("--tube", args.tube), ("--grow", args.grow), ("--duration", args.duration), ("--dt", args.dt), ("--tol", args.tol)):
        if v is not None and not (math.isfinite(v) and (v > 0 or (name == "--grow" and v >= 0))):
            raise InputError(f"{name} must be a finite positive number, got {v}")
    if args.chunk is not None and args.chunk < 1:
        raise InputError(f"--chunk must be at least 1 start, got {args.chunk}")
    model = open_model(args)
    n = args.grid**2 if model.dim == 2 else args.starts
    basin.check_memory(n, model.dim, args.memory or basin.default_memory(), plot=args.plot is not None)
    if model.dim == 2:
        starts = basin.grid_starts(model, args.grid, args.grow, args.box)
    elif args.tube is not None:
        starts = basin.tube_starts(model, args.starts, key=args.seed, radius=args.tube)
    else:
        starts = basin.box_starts(model, args.starts, args.grow, args.box, key=args.seed)
    res = basin.sweep(model, starts, duration=args.duration, dt=args.dt, tol=args.tol, method=args.method,
                      chunk=args.chunk, backend=args.backend, progress=False if args.no_progress else None)
    s = basin.summary(res, model, basin.in_band(model, starts))
    if args.plot is not None:
        _save_plot(args.plot, model, res, starts)
        s["plot"] = args.plot
    if args.json:
        print(dump_json(s))
    else:
        def pct(x):
            return "n/a" if x is None else f"{100 * x:.1f} %"

        print(f"{s['starts']} starts x {s['steps_per_start']} steps in {s['seconds']:.2f} s "
              f"({s['cpg_steps_per_second'] / 1e6:.1f} M CPG-steps/s, {s['backend']}, {s['devices']} device(s))")
        print(f"converged: {pct(s['converged_fraction'])} of the box, {pct(s['converged_fraction_band'])} of "
              f"the {s['band_starts']} starts in the band")
        qs = [f"{k[len('recovery_'):]}={v:.3f}" for k, v in s.items() if k.startswith("recovery_") and v is not None]
        print("recovery time / period: " + (", ".join(qs) if qs else "n/a (nothing converged)"))
    return 0


def _save_plot(path, model, res, starts):
    from cpgjax import plots as figures  # matplotlib (~0.4 s, headless Agg) only when a plot is asked for

    plt = figures.plt

    two = model.dim == 2
    fig, axes = plt.subplots(1, 2 if two else 1, figsize=(12 if two else 6, 5.5), squeeze=False)
    if two:
        plots.plot_field(axes[0, 0], model)
        axes[0, 0].set_title("vector field, cycle, margins, tracks")
    plots.plot_basin(axes[0, -1], res, starts, period=model.period)
    axes[0, -1].set_title(f"basin: {100 * res.converged.mean():.1f} % converged")
    fig.tight_layout()
    figures.savefig(fig, path, dpi=120)
