"""`cpgjax fit` wall time (a fresh process, compile included) and the limit-cycle
report on synthetic noisy demos and the real iflow demos. Prints a Markdown table.

    python benchmarks/fit_quality.py [--quick | --corners] [--cases a,b] [--json out.json]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from cpgjax import model as model_io
from cpgjax import report, shapes

IFLOW = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "iflow")
MOCAP = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "mocap")
# Issue 17's cases: the corner shapes (0.5 % noise) and the mocap loops (tiled 5 times, 0.5 % noise, a start-up transient).
MOCAP_SETS = [("walk2d", "humanoid3d_walk", [0, 1]), ("walk3d", "humanoid3d_walk", [0, 1, 2]),
              ("walk6d", "humanoid3d_walk", list(range(6))), ("laikago8d", "laikago_walk", [1, 2, 4, 5, 7, 8, 10, 11]),
              ("laikago12d", "laikago_walk", list(range(12)))]
SYNTHETIC = [("ellipse", "hopf"), ("bean", "hopf"), ("bean", "vanderpol"), ("heart", "hopf"), ("heart", "vanderpol"),
             ("trefoil3d", "hopf"), ("limbs4d", "hopf")]
REAL = [("IShape", 0), ("IShape", 1), ("IShape", 2), ("OShape", 0), ("RShape", 0), ("RShape", 1),
        ("Drums", 0), ("Drums", 1), ("Drums", 2), ("Drums", 3), ("Drums", 4), ("Drums", 5)]


def mocap_demo(clip, cols, loops=5, noise=0.005, seed=0):
    """One mocap loop tiled ``loops`` times, a transient 0.3 x size off that settles in a third of a loop, noise."""
    a = np.load(os.path.join(MOCAP, f"{clip}.npy"))[:, cols]
    x = np.tile(a, (loops, 1))
    size = np.linalg.norm(a.max(0) - a.min(0))
    rng = np.random.default_rng(seed)
    off = rng.standard_normal(x.shape[1])
    x = x + 0.3 * size * off / np.linalg.norm(off) * np.exp(-np.arange(len(x)) / (len(a) / 3.0))[:, None]
    rate = json.load(open(os.path.join(MOCAP, f"{clip}.json")))["rate_hz"]
    return x + noise * size * rng.standard_normal(x.shape), rate


def corner_cases():
    """(name, demo, rate): the corner shapes and, where the data is there, the mocap column sets."""
    cases = [(shape, shapes.make_demo(shape, noise=0.005, seed=0), 100.0) for shape in shapes.CORNER_SHAPES]
    if os.path.isdir(MOCAP):
        cases += [(name, *mocap_demo(clip, cols)) for name, clip, cols in MOCAP_SETS]
    else:
        print(f"(mocap loops not found at {MOCAP}: skipped)")
    return cases


def run_case(name, demo, base, tmp, rate=100.0):
    path = os.path.join(tmp, f"{name}.npy")
    np.save(path, demo)
    out = os.path.join(tmp, f"{name}.npz")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "cpgjax.cli", "fit", path, "--out", out, "--base", base, "--rate", str(rate)],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"case": name, "base": base, "error": p.stderr.strip()}
    rep = report.check(model_io.load(out), grid=48)
    r = rep["recovery"]
    return {"case": name, "base": base, "dim": rep["dim"], "fit_wall_s": wall, "nrmse": rep["orbital_nrmse"],
            "hausdorff": rep["hausdorff"], "period_error": rep["period_error"],
            "basin_band": rep["basin"]["converged_fraction_band"], "basin_all": rep["basin"]["converged_fraction"],
            "recovered": r["recovered_fraction"], "in_band": r["in_band_fraction"], "rec_median": r["median"], "rec_max": r["max"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="two synthetic cases only")
    ap.add_argument("--corners", action="store_true", help="only issue 17's cases: corner shapes and mocap loops")
    ap.add_argument("--cases", help="comma-separated case names: only these (e.g. laikago8d,walk3d,Drums3)")
    ap.add_argument("--json")
    a = ap.parse_args()
    only = set(a.cases.split(",")) if a.cases else None
    wanted = lambda name: only is None or name in only  # noqa: E731
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, demo, rate in corner_cases() if not a.quick else []:
            if not wanted(name):
                continue
            rows.append(run_case(name, demo, "hopf", tmp, rate))
            print(rows[-1], file=sys.stderr)
        for k, (shape, base) in enumerate([] if a.corners else SYNTHETIC[:2] if a.quick else SYNTHETIC):
            if not wanted(shape):
                continue
            rows.append(run_case(f"{shape}", shapes.make_demo(shape, seed=10 + k), base, tmp))
            print(rows[-1], file=sys.stderr)
        if a.corners:
            pass
        elif os.path.isdir(IFLOW) and not a.quick:
            for name, i in REAL:
                if not wanted(f"{name}{i}"):
                    continue
                rows.append(run_case(f"{name}{i}", np.load(os.path.join(IFLOW, f"{name}.npy"))[i], "hopf", tmp))
                print(rows[-1], file=sys.stderr)
        elif not a.quick:
            print(f"(iflow demos not found at {IFLOW}: real cases skipped)")
    print("| demo | base | D | fit wall (s) | nRMSE | Hausdorff | period err | basin (band / all) | recovered (in band) | recovery median / max (T) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['case']} | {r['base']} | | error: {r['error'][len('cpgjax: error: '):]} | | | | | | |")
            continue
        print(f"| {r['case']} | {r['base']} | {r['dim']} | {r['fit_wall_s']:.1f} | {r['nrmse']:.3%} | {r['hausdorff']:.3%} | "
              f"{r['period_error']:.2%} | {r['basin_band']:.1%} / {r['basin_all']:.1%} | {r['recovered']:.0%} ({r['in_band']:.0%}) | "
              f"{r['rec_median']:.3f} / {r['rec_max']:.3f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
