"""The CPG-network targets (issue 21), measured on the Laikago leg network: both experiments per seed, one table.

    python benchmarks/network_targets.py [--out DIR] [--seeds 0 1 2] [--quick]

Each seed fits the four leg CPGs afresh (default config: width 64, 3000 steps) and runs
``cpgjax.network.scenarios.gait_transitions`` and ``entrainment``; the table gives the worst value over
seeds against each target, and ``targets.json`` every figure. Writes under --out (default out/network_targets).
"""
import argparse
import json
import os
import time

from cpgjax import files
from cpgjax.network import scenarios


def rows(gait: dict, ent: dict) -> list[tuple[str, str, float, bool]]:
    """(target, threshold, measured, met) from one seed's two summaries."""
    pre, mod = gait["presets"], gait["modulation"]
    sine = ent["entrainment"].get("sine", [])
    hip = ent["entrainment"].get("hip", [])
    out = [
        ("steady pattern error, every preset (deg)", "<= 2", max(r["steady_error_deg"] for r in pre.values())),
        ("shape nRMSE vs own cycle, every preset", "<= 0.5 %", max(max(r["shape_nrmse_own"]) for r in pre.values())),
        ("gait change: within 5 deg (periods)", "<= 2", max(c["settle_5deg_periods"] for c in gait["transitions"])),
        ("preset from walk: within 5 deg (periods)", "<= 2", max(r["settle_5deg_periods"] for r in pre.values())),
        ("largest step / steady cycle's, gait changes", "<= 1", max(c["largest_step_ratio"] for c in
                                                                   list(gait["transitions"]) + list(pre.values()))),
        ("frequency x0.5, x2: settle to 2 % (periods)", "<= 1", max(mod[k]["settle_2pct_periods"] for k in
                                                                   ("frequency_x0.5", "frequency_x2"))),
        ("amplitude x0.5, x1.5: settle to 1 % of size (periods)", "<= 1", max(mod[k]["settle_1pct_size_periods"] for k in
                                                                             ("amplitude_x0.5", "amplitude_x1.5"))),
        ("modulation: largest step / the larger steady's", "<= 1", max(r["largest_step_ratio"] for r in mod.values())),
    ]
    for name, runs in (("sinusoid", sine), ("FR hip stride", hip)):
        if runs:
            out.append((f"entrainment 0.7-1.4x, {name}: lock to 5 deg (signal periods)", "<= 10",
                        max(r["lock_periods"] for r in runs)))
            out.append((f"entrainment 0.7-1.4x, {name}: steady phase error (deg)", "<= 5",
                        max(r["steady_error_deg"] for r in runs)))
    held = ent["held"]
    out += [
        ("held on its cycle: back within 1 % of size after release (periods)", "<= 0.2", held[0]["resume_periods"]),
        (f"held {held[-1]['away']:.0%} off its cycle: back within 1 % (periods)", "(report)", held[-1]["resume_periods"]),
        ("held limb: largest step / steady cycle's", "<= 1", max(h["largest_step_ratio"] for h in held)),
        ("phase reset: largest step / steady cycle's", "<= 1", ent["reset"]["largest_step_ratio"]),
    ]
    if "switch" in gait:
        w = gait["switch"]
        out += [("switch FR -> FL's stride: old cycle in the new basin (fraction)", "(report)", w["converged_fraction"]),
                ("switch FR -> FL's stride: worst recovery in the sweep (periods)", "(report)", w["recovery_worst_periods"]),
                ("switch, live: largest step / new steady cycle's", "(report)", w["live_largest_step_ratio"])]
    return [(t, th, v, _met(th, v)) for t, th, v in out]


def _met(threshold: str, value: float) -> bool:
    if not threshold.startswith("<="):
        return True
    limit = float(threshold.split()[1])
    # "0.5 %" is a fraction; step ratios are met to the float32 round-off steady_step carries (1e-4)
    return value <= (limit / 100 if "%" in threshold else limit * (1 + 1e-4))


def table(per_seed: list[list[tuple]]) -> str:
    lines = ["| target | threshold | worst measured | met |", "|---|---|---|---|"]
    for k, (target, th, _, _) in enumerate(per_seed[0]):
        vals = [s[k][2] for s in per_seed]
        worst = min(vals) if "fraction" in target else max(vals)  # a converged fraction is worst at its least
        met = all(s[k][3] for s in per_seed)
        shown = f"{worst:.4%}" if "%" in th and "size" not in target else f"{worst:.5f}" if "step" in target else f"{worst:.3g}"
        lines.append(f"| {target} | {th} | {shown} | {'yes' if met else 'NO'} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/network_targets")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--quick", action="store_true", help="the experiments' shrunken configs (a smoke run)")
    ap.add_argument("--data", default=None)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    all_rows, record = [], {}
    for seed in a.seeds:
        t0 = time.perf_counter()
        gcfg, ecfg = scenarios.gait_config(data=a.data, seed=seed), scenarios.entrain_config(data=a.data, seed=seed)
        if a.quick:
            gcfg, ecfg = scenarios.quick(gcfg), scenarios.quick(ecfg)
        gait = scenarios.gait_transitions(gcfg, os.path.join(a.out, f"seed{seed}", "gaits"))
        ent = scenarios.entrainment(ecfg, os.path.join(a.out, f"seed{seed}", "entrainment"))
        all_rows.append(rows(gait, ent))
        record[f"seed{seed}"] = {"gaits": gait, "entrainment": ent, "seconds": time.perf_counter() - t0}
        print(f"seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    text = table(all_rows)
    files.write_text(os.path.join(a.out, "targets.md"), text + "\n")
    files.write_text(os.path.join(a.out, "targets.json"), files.strict_json(record, indent=2))
    print(text)
    print(json.dumps({"out": a.out, "seeds": a.seeds}))


if __name__ == "__main__":
    main()
