"""`cpgjax babble` on the rig: from how many random starts babbling reaches and sweeps the
path, the inverse model's reprojection as the rig's camera sees it, and the wall time.

One fresh rig per seed (`cpgjax rig`, the puppet hanging at rest), one `cpgjax babble`
process on it (the seed sets the random start and the moves), the demo's heart at its
default place and size (50 px). Each run's report.json gives the figures.

    python benchmarks/rig_babble.py [--seeds 0-9] [--time-factor 1] [--trials 1000] [--json OUT.json] [-- BABBLE OPTIONS]

Options after `--` go to `cpgjax babble` as they are (e.g. `--settle-window 0.25`).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax.rig import config as rc  # noqa: E402
from cpgjax.rig.rig import Rig  # noqa: E402


def _seeds(text: str) -> list:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def run_one(seed: int, tf: float, trials: int, extra: list, folder: str) -> dict:
    out = os.path.join(folder, f"seed{seed}")
    with Rig(rc.default_config(time_factor=tf), warn=lambda line: None) as r:
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "cpgjax.cli", "babble", "--device", r.device, "--calibration", r.calibration_path,
                            "--camera", r.url, "--out", out, "--seed", str(seed), "--trials", str(trials), "--quiet", *extra],
                           capture_output=True, text=True)
        wall = time.monotonic() - t0
        stats = r.stats()
    rep = json.load(open(os.path.join(out, "report.json")))
    return {"seed": seed, "exit_status": p.returncode, "swept": rep.get("swept", False), "trials": rep.get("trials_used"),
            "wall_s": wall, "reprojection_pct": rep.get("reprojection_pct"), "reprojection_px": rep.get("reprojection_px"),
            "reprojection_max_px": rep.get("reprojection_max_px"), "path_size_px": rep.get("path_size_px"),
            "unsettled": rep.get("unsettled_this_session"), "slips": stats["slips"], "frames_missed": stats["frames_missed"],
            "frames_rendered": stats["frames_rendered"], "result": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""}


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--time-factor", type=float, default=1.0)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="cpgjax-rig-babble-") as folder:
        for seed in _seeds(args.seeds):
            row = run_one(seed, args.time_factor, args.trials, extra, folder)
            rows.append(row)
            pct = "-" if row["reprojection_pct"] is None else f"{row['reprojection_pct']:.2f} % ({row['reprojection_px']:.2f} px)"
            print(f"seed {seed}: swept {row['swept']}, {row['trials']} trials, {row['wall_s']:.0f} s wall, reprojection {pct}, "
                  f"{row['unsettled']} unsettled, rig {row['slips']} slips, {row['frames_missed']}/{row['frames_rendered']} frames missed",
                  flush=True)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump({"time_factor": args.time_factor, "trials": args.trials, "babble_options": extra, "runs": rows}, f, indent=1)
    swept = [r for r in rows if r["swept"]]
    pcts = np.array([r["reprojection_pct"] for r in swept if r["reprojection_pct"] is not None])
    print(f"swept from {len(swept)} of {len(rows)} random starts (time factor {args.time_factor:g}); reprojection over the swept: "
          f"mean {pcts.mean():.2f} %, worst {pcts.max():.2f} % of the path's size; wall per run: median "
          f"{np.median([r['wall_s'] for r in rows]):.0f} s, longest {max(r['wall_s'] for r in rows):.0f} s" if len(pcts) else
          f"swept from {len(swept)} of {len(rows)} random starts")


if __name__ == "__main__":
    main()
