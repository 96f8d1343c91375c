"""How often the open-loop fit passes its own check on the first training, over seeds.

A fit whose first training misses the check (one displaced start of 200 left behind, or the
learned cycle off the demo's by more than 2 % of the size) trains again, and where the retry misses
too, refines on the closed loop (15-45 s instead of 9-15 s). ``fit_quality.py`` measures seed 0 only; this shows
how much of a case's fit time is luck. Each case trains ``--seeds`` times in one process (one
compilation), with the same keys and the same check as ``cpgjax fit --seed S``.

    python benchmarks/fit_reliability.py [--seeds 6] [--cases star,gait,...] [--iflow] [--set narrowing=0 ...] [--json out.json]
"""
import argparse
import json
import os
import sys
import time

import jax
import numpy as np

from cpgjax import demonstration, fit, shapes
from cpgjax.errors import InputError
from cpgjax.fit import pipeline
from cpgjax.fit.acceptance import measure
from cpgjax.fit.training import train_program

sys.path.insert(0, os.path.dirname(__file__))
from fit_quality import IFLOW, REAL, corner_cases  # noqa: E402


def iflow_cases():
    if not os.path.isdir(IFLOW):
        print(f"(iflow demos not found at {IFLOW}: skipped)")
        return []
    return [(f"{f}{i}", np.load(os.path.join(IFLOW, f"{f}.npy"))[i], 100.0) for f, i in REAL]


def first_checks(name, demo, rate, seeds, cfg):
    """[(recovered, gap)] of the first training's check at each seed (keys as fit.fit draws them)."""
    cf = demonstration.extract_cycle(demonstration.validate(demo, name), rate, name)
    setup = pipeline.prepare(cf.cycle, cfg, name)
    program = train_program(setup.problem, cfg)
    out = []
    for s in seeds:
        key = jax.random.PRNGKey(s)
        fitted = pipeline.trained(key, setup, cfg, program, name)
        k_check, _ = jax.random.split(jax.random.fold_in(key, 1))  # as refinement.refined splits it
        check, _ = measure(fitted.model, setup.problem, cfg, k_check)
        out.append((check.recovered, check.gap, check.passes()))
    return out


def _setting(kv: str):
    """'key=value' -> (key, value typed as FitConfig's default for key)."""
    key, _, value = kv.partition("=")
    default = fit.default_config()._asdict()
    if key not in default or not value:
        raise SystemExit(f"--set {kv}: expected KEY=VALUE with KEY one of FitConfig's fields")
    kind = type(default[key])
    return key, (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--cases", help="comma-separated case names (default: the corner shapes and mocap loops)")
    ap.add_argument("--iflow", action="store_true", help="the iflow demos as well")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a FitConfig setting other than its default (repeatable), e.g. narrowing=0")
    ap.add_argument("--json")
    a = ap.parse_args()
    cases = corner_cases() + (iflow_cases() if a.iflow else [])
    if a.cases:
        want = a.cases.split(",")
        cases = [c for c in cases + iflow_cases() if c[0] in want]
    cfg = fit.default_config(**dict(_setting(kv) for kv in a.set))
    rows, total, passed = [], 0, 0
    print("| demo | first-training checks passed | recovered (min) | gap (max, % of size) | seconds |")
    print("|---|---|---|---|---|")
    for name, demo, rate in cases:
        t0 = time.perf_counter()
        try:
            res = first_checks(name, demo, rate, range(a.seeds), cfg)
        except InputError as e:  # a refusal: the row says so
            print(f"| {name} | error: {str(e).splitlines()[0]} | | | |", flush=True)
            continue
        n_pass = sum(p for _, _, p in res)
        total, passed = total + len(res), passed + n_pass
        rows.append({"case": name, "seeds": len(res), "passed": n_pass, "checks": [list(r) for r in res]})
        fails = ", ".join(f"s{s}: {r:.1%}/{g:.1%}" for s, (r, g, p) in enumerate(res) if not p)
        print(f"| {name} | {n_pass}/{len(res)}{' (' + fails + ')' if fails else ''} | {min(r for r, _, _ in res):.1%} | "
              f"{100 * max(g for _, g, _ in res):.2f} | {time.perf_counter() - t0:.0f} |", flush=True)
    print(f"\n{passed} of {total} first trainings pass the fit's check")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"seeds": a.seeds, "rows": rows, "passed": passed, "total": total}, f, indent=1)


if __name__ == "__main__":
    main()
