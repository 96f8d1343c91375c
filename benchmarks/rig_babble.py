"""`cpgjax babble` on the rig: from how many random starts babbling reaches and sweeps the
path, the inverse model's reprojection as the rig's camera sees it, and the wall time.

One fresh rig per seed (`cpgjax rig`, the puppet hanging at rest), one `cpgjax babble`
process on it (the seed sets the random start and the moves), the demo's heart at its
default place and size (50 px). Each run's report.json gives the figures.

    python benchmarks/rig_babble.py [--seeds 0-9] [--time-factor 1] [--trials 1000] [--json OUT.json]
                                    [--runs DIR] [--resume-faults N] [-- BABBLE OPTIONS]

Options after `--` go to `cpgjax babble` as they are (e.g. `--settle-window 0.25`). `--runs DIR`
keeps each seed's folder there (DIR/seedN; one that holds a log is resumed, not started anew);
`--resume-faults N` resumes a session that stopped on a fault (camera, port, device: not an unswept
path) up to N times, each on a fresh rig, as a user would after fixing it: the trail goes on where its
log ends, so the start and the rule are those of the first session. A row's wall time and trials
sum over its sessions.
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


def session(seed: int, tf: float, trials: int, extra: list, out: str) -> dict:
    """One `cpgjax babble` session on a fresh rig: its report, wall time, exit status and the rig's figures."""
    resume = os.path.isfile(os.path.join(out, "babble.jsonl"))
    where = ["--resume", out] if resume else ["--out", out, "--seed", str(seed)]
    with Rig(rc.default_config(time_factor=tf), warn=lambda line: None) as r:
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "cpgjax.cli", "babble", "--device", r.device, "--calibration", r.calibration_path,
                            "--camera", r.url, *where, "--trials", str(trials), "--quiet", *extra], capture_output=True, text=True)
        wall = time.monotonic() - t0
        stats = r.stats()
    reports = sorted(f for f in os.listdir(out) if f.startswith("report"))
    newest = max(reports, key=lambda f: os.path.getmtime(os.path.join(out, f)))
    rep = json.load(open(os.path.join(out, newest)))
    return {"report": rep, "wall_s": wall, "exit_status": p.returncode, "slips": stats["slips"],
            "frames_missed": stats["frames_missed"], "frames_rendered": stats["frames_rendered"],
            "result": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""}


def run_one(seed: int, tf: float, trials: int, extra: list, folder: str, resume_faults: int = 0) -> dict:
    out = os.path.join(folder, f"seed{seed}")
    sessions = [session(seed, tf, trials, extra, out)]
    while (sessions[-1]["exit_status"] == 1 and "not swept" not in sessions[-1]["result"] and len(sessions) <= resume_faults):
        sessions.append(session(seed, tf, trials, extra, out))
    rep = sessions[-1]["report"]
    return {"seed": seed, "exit_status": sessions[-1]["exit_status"], "swept": rep.get("swept", False),
            "trials": rep.get("trials_used"), "wall_s": sum(x["wall_s"] for x in sessions), "sessions": len(sessions),
            "reprojection_pct": rep.get("reprojection_pct"), "reprojection_px": rep.get("reprojection_px"),
            "reprojection_max_px": rep.get("reprojection_max_px"), "path_size_px": rep.get("path_size_px"),
            "unsettled": sum(x["report"].get("unsettled_this_session", 0) for x in sessions),
            "slips": sum(x["slips"] for x in sessions), "frames_missed": sum(x["frames_missed"] for x in sessions),
            "frames_rendered": sum(x["frames_rendered"] for x in sessions), "results": [x["result"] for x in sessions]}


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--time-factor", type=float, default=1.0)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--json", default=None)
    ap.add_argument("--runs", default=None, help="keep the seeds' folders here (and resume those that hold a log)")
    ap.add_argument("--resume-faults", type=int, default=0)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="cpgjax-rig-babble-") as tmp:
        folder = args.runs or tmp
        os.makedirs(folder, exist_ok=True)
        for seed in _seeds(args.seeds):
            row = run_one(seed, args.time_factor, args.trials, extra, folder, args.resume_faults)
            rows.append(row)
            pct = "-" if row["reprojection_pct"] is None else f"{row['reprojection_pct']:.2f} % ({row['reprojection_px']:.2f} px)"
            print(f"seed {seed}: swept {row['swept']}, {row['trials']} trials, {row['wall_s']:.0f} s wall in {row['sessions']} "
                  f"session(s), reprojection {pct}, "
                  f"{row['unsettled']} unsettled, rig {row['slips']} slips, {row['frames_missed']}/{row['frames_rendered']} frames missed",
                  flush=True)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump({"time_factor": args.time_factor, "trials": args.trials, "babble_options": extra,
                               "resume_faults": args.resume_faults, "runs": rows}, f, indent=1)
    swept = [r for r in rows if r["swept"]]
    pcts = np.array([r["reprojection_pct"] for r in swept if r["reprojection_pct"] is not None])
    print(f"swept from {len(swept)} of {len(rows)} random starts (time factor {args.time_factor:g}); reprojection over the swept: "
          f"mean {pcts.mean():.2f} %, worst {pcts.max():.2f} % of the path's size; wall per run: median "
          f"{np.median([r['wall_s'] for r in rows]):.0f} s, longest {max(r['wall_s'] for r in rows):.0f} s" if len(pcts) else
          f"swept from {len(swept)} of {len(rows)} random starts")


if __name__ == "__main__":
    main()
