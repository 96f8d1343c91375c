"""Long recordings: ``extract_cycle`` wall time at 1e4, 1e5 and 1e6 rows, and a whole ``cpgjax fit`` of 1e6 rows.

Two kinds of long demo (shapes.make_demo, bean, 2 s period, 1 % noise, 2 % loop-to-loop jitter):
"loops" records at 100 Hz for longer (1e6 rows = 10 000 s, 5 000 loops), "rate" records 50 loops at a higher
rate (1e6 rows = 10 kHz, 20 000 samples a period). Each extraction is timed ``--repeat`` times (the best
is printed: the machine may be shared), in this process; the fit is a fresh ``cpgjax fit`` process
(start-up and JAX compilation included) on a 1e6-row .npy, or on a 1e6-row ``t,x,y`` CSV with ``--csv``.

    python benchmarks/long_demo.py [--repeat 2] [--sizes 1e4,1e5,1e6] [--no-fit] [--csv]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from cpgjax import demonstration as dm
from cpgjax import shapes


def make(kind, rows):
    if kind == "loops":
        return 100.0, shapes.make_demo("bean", loops=rows / 200, period=2.0, rate=100.0, seed=1)
    rate = rows / 100.0  # 50 loops of 2 s
    return rate, shapes.make_demo("bean", loops=50, period=2.0, rate=rate, seed=1)


def best_of(f, repeat):
    out, best = None, np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--sizes", default="1e4,1e5,1e6")
    ap.add_argument("--no-fit", action="store_true", help="skip the whole 1e6-row `cpgjax fit`")
    ap.add_argument("--csv", action="store_true", help="fit a t,x,y CSV (time column, rate from it) instead of a .npy")
    args = ap.parse_args()
    print(f"{'demo':>6} {'rows':>9} {'period est s':>13} {'extract s':>10} {'period s':>9} {'loops':>6} {'harm':>5} {'noise':>6}")
    for rows in (int(float(s)) for s in args.sizes.split(",")):
        for kind in ("loops", "rate"):
            rate, demo = make(kind, rows)
            x = dm.validate(demo)
            _, t_p = best_of(lambda: dm.estimate_period(x), args.repeat)
            cf, t_e = best_of(lambda: dm.extract_cycle(x, rate), args.repeat)
            print(f"{kind:>6} {len(x):>9} {t_p:>13.2f} {t_e:>10.2f} {cf.cycle.period:>9.5f} {cf.loops:>6} {cf.harmonics:>5} "
                  f"{cf.noise:>6.2%}", flush=True)
    if args.no_fit:
        return
    rate, demo = make("loops", 1_000_000)
    with tempfile.TemporaryDirectory() as tmp:
        if args.csv:
            path = os.path.join(tmp, "long.csv")
            np.savetxt(path, np.column_stack([np.arange(len(demo)) / rate, demo]), delimiter=",", header="t,x,y",
                       comments="", fmt="%.10g")
            cmd = [sys.executable, "-m", "cpgjax.cli", "fit", path, "--out", os.path.join(tmp, "m.npz")]
            t0 = time.perf_counter()
            rec = dm.read(path)
            print(f"read {path}: {rec.data.shape}, rate {rec.rate} ({rec.source}) in {time.perf_counter() - t0:.2f} s")
        else:
            path = os.path.join(tmp, "long.npy")
            np.save(path, demo)
            cmd = [sys.executable, "-m", "cpgjax.cli", "fit", path, "--out", os.path.join(tmp, "m.npz"), "--rate", str(rate)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    print(f"cpgjax fit, {len(demo)} rows ({'CSV' if args.csv else '.npy'}): {wall:.1f} s wall, exit {p.returncode}")
    for line in (p.stdout if p.returncode == 0 else p.stderr).strip().splitlines():
        print("  " + line)


if __name__ == "__main__":
    main()
