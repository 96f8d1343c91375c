"""``cpgjax couple MODEL [MODEL ...] --out NET.npz``: couple fitted CPGs into a network (thin over the library).

    cpgjax couple fr.npz fl.npz rr.npz rl.npz --gait walk --names fr,fl,rr,rl --out legs.npz
    cpgjax couple a.npz b.npz --lags 0,0.25 --out pair.npz
    cpgjax couple a.npz b.npz c.npz --biases phi.npy --out net.npz     # N x N, radians

It writes the network file and prints :func:`cpgjax.network.check`'s figures (``--json``: all of
them). The wiring of ``simulate NET.npz``, ``check NET.npz`` and ``stream --feedback`` is for the
main CLI to add on :func:`cpgjax.network.simulate`, :func:`cpgjax.network.check` and
:mod:`cpgjax.network.feedback`.
"""
from __future__ import annotations

import os

import numpy as np

from cpgjax import files
from cpgjax import model as model_io
from cpgjax.errors import InputError
from cpgjax.network import analysis, build, gaits
from cpgjax.network import io as net_io


def register(subparsers):
    p = subparsers.add_parser("couple", help="couple fitted CPGs into a phase-locked network",
                              description="Couple fitted CPGs (any dimensions) in phase with a gait preset, unit lags "
                                          "or an N x N bias matrix; write the network file and print its check.")
    p.add_argument("models", nargs="+", help="model files (.npz from `cpgjax fit`), one per unit, in order")
    p.add_argument("--out", required=True, help="network file to write (.npz)")
    pattern = p.add_mutually_exclusive_group()
    pattern.add_argument("--gait", default=None, help=f"preset: {', '.join(gaits.LAGS)} (default: all in phase)")
    pattern.add_argument("--lags", default=None, metavar="L0,L1,...",
                         help="each unit's lag behind unit 0, in fractions of a cycle")
    pattern.add_argument("--biases", default=None, metavar="FILE",
                         help="N x N bias matrix in radians (.npy or .csv): phi[i, j] = the lead theta_j - theta_i")
    p.add_argument("--names", default=None, metavar="A,B,...", help="unit names (default unit0, unit1, ...)")
    p.add_argument("--weight", type=float, default=None, help="coupling weight per pair, rad/s (default 2 pi / T / N)")
    p.add_argument("--period", type=float, default=None, help="common period in s (default: the units' mean)")
    p.add_argument("--json", action="store_true", help="print the check as JSON")
    p.set_defaults(func=run)


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(vals)):
        raise InputError(f"{what} must be finite numbers, got {text!r}")
    return vals


def _bias_file(path: str) -> np.ndarray:
    if not os.path.isfile(path):
        raise InputError(f"bias file {path!r} does not exist")
    try:
        if path.lower().endswith(".npy"):
            return np.load(path, allow_pickle=False).astype(np.float64)
        return np.loadtxt(path, delimiter=",", ndmin=2)
    except (ValueError, OSError, TypeError) as e:
        raise InputError(f"cannot read bias file {path!r} as an N x N array of radians ({type(e).__name__})") from None


def pattern(args, n: int):
    """The gait the arguments ask for (None: all in phase)."""
    if args.lags is not None:
        lags = _floats(args.lags, "--lags")
        if len(lags) != n:
            raise InputError(f"--lags gives {len(lags)} lags for {n} units")
        return gaits.from_lags(lags)
    if args.biases is not None:
        return _bias_file(args.biases)
    return args.gait


def run(args) -> int:
    files.check_output(args.out, "network", inputs=tuple(args.models), suffixes=(".npz",))
    if args.weight is not None and not (np.isfinite(args.weight) and args.weight >= 0):
        raise InputError(f"--weight must be a non-negative number (rad/s), got {args.weight}")
    if args.period is not None and not (np.isfinite(args.period) and args.period > 0):
        raise InputError(f"--period must be a positive number of seconds, got {args.period}")
    n = len(args.models)
    names = args.names.split(",") if args.names else None
    gait = pattern(args, n)
    if isinstance(gait, str) or gait is None:
        gaits.biases(gait if gait is not None else np.zeros((n, n)), n)  # a bad preset fails before any loading
    models = [model_io.load(m) for m in args.models]
    omega = None if args.period is None else 2 * np.pi / args.period
    net = build.couple(models, gait, names=names, weight=args.weight, omega=omega)
    report = analysis.check(net)
    net_io.save(args.out, net)
    if args.json:
        print(files.strict_json(report, indent=2))
    else:
        lock = report["lock"]
        print(f"coupled {net.n} units ({', '.join(f'{nm} {d}-D' for nm, d in zip(net.names, net.dims))}), "
              f"period {net.period:.4f} s: locks in {lock['time_periods']:.2f} periods, steady pattern error "
              f"{lock['steady_error_deg']:.3f} deg, shape nRMSE at most {max(report['shape_nrmse']):.3%} of each "
              f"unit's own cycle")
        print(f"saved {args.out}")
    return 0
