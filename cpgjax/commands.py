"""Core commands: fit, simulate, check, demo (thin over the library)."""
from __future__ import annotations

import json
import os
import sys
import tempfile

import numpy as np

from cpgjax.errors import InputError


def _positive(name):
    def parse(s):
        try:
            v = float(s)
        except ValueError:
            raise InputError(f"{name} must be a number, got {s!r}") from None
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive number, got {s!r}")
        return v
    return parse


def _check_out(path: str, what: str):
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InputError(f"cannot write {what} {path!r}: folder {d!r} does not exist")
    if os.path.isdir(path):
        raise InputError(f"cannot write {what} {path!r}: it is a folder; give a file name")


def save_npy(path: str, array: np.ndarray):
    """Atomic .npy write: a temporary file in the same folder, then rename."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".cpgjax-", suffix=".npy")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, array)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def cmd_fit(args) -> int:
    from cpgjax import demonstration, fit, model as model_io

    _check_out(args.out, "model")
    rate = _positive("--rate")(args.rate)
    data = demonstration.load(args.demo)
    cfg = fit.default_config(base=args.base, width=args.width, steps=args.steps)
    if cfg.width < 4 or cfg.steps < 1:
        raise InputError("--width must be >= 4 and --steps >= 1")
    from cpgjax import oscillators

    oscillators.get(args.base)  # a bad --base fails before any work
    res = fit.fit(data, rate, config=cfg, seed=args.seed, name=os.path.basename(args.demo))
    model_io.save(args.out, res.model)
    cf = res.cycle_fit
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


def simulate(model, x0: np.ndarray, duration: float, dt: float, method: str = "rk4") -> np.ndarray:
    """Rollouts [B, N+1, D] (demo units) with N = round(duration / dt), row 0 = x0."""
    import jax
    import jax.numpy as jnp

    from cpgjax import cpg
    from cpgjax.basin.reference import as_f32

    n = int(round(duration / dt))
    if n < 1:
        raise InputError(f"--duration {duration} is shorter than one step of --dt {dt}")
    if x0.shape[0] * (n + 1) * x0.shape[1] * 4 > 4 << 30:
        raise InputError(f"{x0.shape[0]} starts x {n + 1} steps would need over 4 GiB; use fewer starts or a larger --dt")
    params = as_f32(model.params)
    run = jax.jit(jax.vmap(lambda q: cpg.rollout(params, q, n, jnp.float32(dt), method)))
    traj = np.asarray(run(jnp.asarray(x0)))
    if not np.all(np.isfinite(traj)):
        raise InputError(f"the rollout diverged (non-finite states) at dt = {dt}; use a smaller --dt (e.g. period/200 = {model.period / 200:.4g})")
    return traj


def cmd_simulate(args) -> int:
    from cpgjax import model as model_io

    _check_out(args.out, "trajectory")
    duration = _positive("--duration")(args.duration)
    dt = _positive("--dt")(args.dt)
    m = model_io.load(args.model)
    x0 = load_x0(args.x0, m.dim)
    traj = simulate(m, x0, duration, dt, args.method)
    save_npy(args.out, traj)
    print(f"simulated {traj.shape[0]} start(s) for {traj.shape[1] - 1} steps of {dt:g} s ({args.method}); saved {args.out} {traj.shape}")
    return 0


def cmd_check(args) -> int:
    from cpgjax import model as model_io
    from cpgjax import report

    if args.plot:
        _check_out(args.plot, "plot")
    m = model_io.load(args.model)
    rep = report.check(m, grid=args.grid, seed=args.seed)
    if args.plot:
        from cpgjax import plots

        plots.save_model_figure(m, args.plot)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(report.format_text(rep))
        if args.plot:
            print(f"saved {args.plot}")
    return 0


def cmd_demo(args) -> int:
    from cpgjax.imitation import pipeline

    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out!r} is a file: give a folder for the demo's outputs")
    os.makedirs(out, exist_ok=True)
    summary = pipeline.demo(out, config=pipeline.default_config(limbs=args.limbs))
    print(pipeline.format_summary(summary))
    return 0


def register(sub) -> None:
    p = sub.add_parser("fit", help="learn a CPG from a periodic demonstration (.npy/.csv, [T, D])")
    p.add_argument("demo", help="demo file, .npy or .csv of shape [T, D] (D >= 2), rows uniformly sampled")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--rate", default="100", help="sampling rate of the demo in Hz (default 100)")
    p.add_argument("--base", default="hopf", help="base oscillator: hopf, vanderpol, a module or a .py file (default hopf)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the map initialisation and training batches")
    p.add_argument("--width", type=int, default=64, help="hidden units per layer of f1 and f2 (default 64)")
    p.add_argument("--steps", type=int, default=3000, help="training steps (default 3000)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("simulate", help="roll a CPG out from initial states")
    p.add_argument("model", help="model file from `cpgjax fit`")
    p.add_argument("--x0", required=True, help=".npy of shape [B, D]: initial states in the demo's units")
    p.add_argument("--duration", required=True, help="seconds to simulate")
    p.add_argument("--dt", required=True, help="integration step in seconds (period/200 is plenty)")
    p.add_argument("--method", choices=("rk4", "euler"), default="rk4", help="rk4 (default) or euler (seed eq. 8)")
    p.add_argument("--out", required=True, help="output .npy, [B, N+1, D] with TRAJ[:, 0] = X0")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("check", help="limit-cycle report: orbital error, period, basin, recovery, Floquet")
    p.add_argument("model")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--plot", help="also draw the field, cycles, margins and tracks to this PNG")
    p.add_argument("--grid", type=int, default=48, help="basin grid per side for 2-D models (default 48)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("demo", help="run the main demo (seed Fig. 1/8): a scripted mentor draws a heart with the puppet's palm, the imitator babbles, learns a CPG and reproduces it")
    p.add_argument("--out", default="cpgjax-demo", help="output folder (default ./cpgjax-demo)")
    p.add_argument("--limbs", default="left", choices=("left", "both"), help="left palm (default) or both palms, mirrored hearts")
    p.set_defaults(func=cmd_demo)
