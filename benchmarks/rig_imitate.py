"""Imitation on the rig: the CPG that `cpgjax imitate --inverse` fits from a babbling run played over serial
(`cpgjax stream --record`) while the rig's camera stream is filmed; the imitator's tracked loop against the
mentor's (targets: nRMSE <= 5 %, period within 2 %).

    python benchmarks/rig_imitate.py --inverse BABBLE_DIR [--mentor VIDEO] [--runs N] [--time-factor F] [--json OUT.json]
    python benchmarks/rig_imitate.py --demo [--time-factor F] [--json OUT.json]     # the whole `cpgjax demo --rig`
    (both: [--keep DIR] keeps the runs' folders)

With --inverse: the mentor (default: `cpgjax mentor`'s heart, filmed anew) is imitated once with the babbled
inverse model; then each run streams the CPG onto a fresh rig (`cpgjax rig` in this process) and records it.
With --demo: one `cpgjax demo --rig` (babbling included) in a temporary folder. Prints one row per run and the
host's load average; --json keeps the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax.rig import config as rc  # noqa: E402
from cpgjax.rig.rig import Rig  # noqa: E402


def cpgjax(*argv) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "cpgjax.cli", *map(str, argv)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"cpgjax {argv[0]} failed ({p.returncode}): {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ''}")
    return p


def row(rep: dict, wall: float, load) -> dict:
    c = rep["imitator_tracked"]
    return {"nrmse": c["nrmse"], "period_s": c["period_s"], "period_error": c["period_error"], "hausdorff": c["hausdorff"],
            "mentor_period_s": rep["mentor"]["period_s"], "mentor_size_px": rep["mentor"]["size_px"],
            "frames": rep["camera"]["frames"], "fps_wall": rep["camera"]["fps_wall"], "wall_s": wall, "load_avg": load,
            "targets_met": all(rep["targets"].values())}


def stream_runs(args, out: str) -> dict:
    mentor = args.mentor or os.path.join(out, "mentor.mp4")
    if not args.mentor:
        cpgjax("mentor", "--out", mentor, "--quiet")
    t = time.monotonic()
    cpgjax("imitate", mentor, "--inverse", args.inverse, "--out", os.path.join(out, "im"), "--quiet")
    imitate_s = time.monotonic() - t
    rows = []
    for n in range(args.runs):
        rec = os.path.join(out, f"rec{n}")
        with Rig(rc.default_config(time_factor=args.time_factor), warn=lambda line: None) as r:
            t = time.monotonic()
            cpgjax("stream", os.path.join(out, "im", "cpg.npz"), "--device", r.device, "--calibration", r.calibration_path, "--record", rec,
                   "--camera", r.url, "--mentor", mentor, "--time-factor", args.time_factor)
            wall = time.monotonic() - t
            stats = r.stats()
        rows.append({**row(json.load(open(os.path.join(rec, "report.json"))), wall, os.getloadavg()),
                     "rig_realtime_factor": stats["realtime_factor"], "rig_slips": stats["slips"]})
        print(json.dumps(rows[-1]), flush=True)
    return {"inverse": os.path.abspath(args.inverse), "imitate_wall_s": imitate_s, "runs": rows}


def demo_run(args, out: str) -> dict:
    t = time.monotonic()
    cpgjax("demo", "--rig", "--time-factor", args.time_factor, "--out", os.path.join(out, "demo"))
    wall = time.monotonic() - t
    rep = json.load(open(os.path.join(out, "demo", "report.json")))
    r = {**row(rep, wall, os.getloadavg()), "stages_wall_s": rep["wall"], "babbling_trials": rep["babbling"].get("trials_used"),
         "reprojection_pct": rep["babbling"].get("reprojection_pct"), "rig": rep["rig"]}
    print(json.dumps(r), flush=True)
    return {"demo": r}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inverse", help="a babbling folder (cpgjax babble on the rig)")
    ap.add_argument("--mentor", help="the mentor video (default: film the demo's heart)")
    ap.add_argument("--demo", action="store_true", help="run the whole `cpgjax demo --rig` instead")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--time-factor", type=float, default=1.0)
    ap.add_argument("--json")
    ap.add_argument("--keep", metavar="DIR", help="keep the runs' folders (videos, fig8.png, reports) in DIR")
    args = ap.parse_args()
    if bool(args.inverse) == bool(args.demo):
        raise SystemExit("give --inverse DIR or --demo")
    with tempfile.TemporaryDirectory(prefix="cpgjax-rig-imitate-") as tmp:
        out = args.keep or tmp
        os.makedirs(out, exist_ok=True)
        res = demo_run(args, out) if args.demo else stream_runs(args, out)
    res.update(time_factor=args.time_factor, host_cpus=os.cpu_count(), date=time.strftime("%Y-%m-%d"))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    rows = res["runs"] if "runs" in res else [res["demo"]]
    for r in rows:
        print(f"nRMSE {r['nrmse']:.2%}  period {r['period_s']:.3f} s ({r['period_error']:.2%} off)  {r['frames']} frames "
              f"({r['fps_wall']:.1f} fps)  wall {r['wall_s']:.0f} s  load {r['load_avg'][0]:.1f}  targets {'met' if r['targets_met'] else 'NOT met'}")


if __name__ == "__main__":
    main()
