"""How well the imitator imitates: its visual loop against the mentor's
(nRMSE, Hausdorff, period), how fast band starts settle, and the summary
written as report.json and report.md."""
from __future__ import annotations

import json
import os
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import demonstration, files
from cpgjax.imitation import babbling as bab
from cpgjax.imitation.inverse import ArmRun, inverse_file


def limb_cycle(c: cyc.Cycle, k: int) -> cyc.Cycle:
    """Limb k's palm loop out of a cycle of all palms side by side."""
    return cyc.Cycle(c.coef[:, 2 * k: 2 * k + 2], c.period)


def limb_fit(cf, k: int):
    """Limb k's part of a ``CycleFit`` of all palms side by side."""
    return cf._replace(cycle=limb_cycle(cf.cycle, k))


def compare(mentor_cycle: cyc.Cycle, uv: np.ndarray, rate: float, steady_from: int, name: str, fitted=None) -> dict:
    """The imitator's visual path against the mentor's averaged loop: nRMSE
    (RMS distance of the steady samples to the mentor's loop) and Hausdorff
    (both ways between the imitator's averaged loop and the mentor's), as
    fractions of the mentor loop's size (bounding-box diagonal), and the
    period from ``extract_cycle`` on the imitator's path (or from
    ``fitted``, that path's ``CycleFit`` if already extracted)."""
    ref = cyc.sample(mentor_cycle, 1024)
    size = cyc.size(mentor_cycle)
    steady = uv[steady_from:]
    d = cyc.polyline_distance(steady, ref)
    cf = demonstration.extract_cycle(demonstration.validate(uv, name), rate, name) if fitted is None else fitted
    loop = cyc.sample(cf.cycle, 1024)
    return {"nrmse": float(np.sqrt(np.mean(d**2)) / size), "hausdorff": cyc.hausdorff(loop, ref) / size,
            "max_distance": float(d.max() / size), "period_s": float(cf.cycle.period),
            "period_error": float(abs(cf.cycle.period - mentor_cycle.period) / mentor_cycle.period),
            "loops": int(cf.loops), "size_px": float(cyc.size(cf.cycle))}


class Comparison(NamedTuple):
    """The imitator's loop against the mentor's (``compare`` dicts)."""

    tracked: dict  # the palm(s) tracked in the imitator's video
    exact: dict  # the palm(s) projected exactly
    palms: dict  # limb -> {"imitator_tracked", "imitator_exact"} of that palm alone; empty for one limb


def compare_imitator(mentor_cycle: cyc.Cycle, uv_tracked: np.ndarray, uv_exact: np.ndarray, rate: float, steady_from: int,
                     names) -> Comparison:
    """``compare`` of the tracked and the exact imitator paths [T, 2n], all
    palms together and, for several limbs, each palm alone."""
    fit_i = demonstration.extract_cycle(demonstration.validate(uv_tracked, "imitator video"), rate, "imitator video")
    fit_gt = demonstration.extract_cycle(demonstration.validate(uv_exact, "imitator (exact)"), rate, "imitator (exact)")
    tracked = compare(mentor_cycle, uv_tracked, rate, steady_from, "imitator video", fit_i)
    exact = compare(mentor_cycle, uv_exact, rate, steady_from, "imitator (exact)", fit_gt)
    palms = {}
    if len(names) > 1:
        # Each palm against its own part of the mentor's loop; the loops are
        # cut from the joint path (one CPG, one period for all palms).
        for k, name in enumerate(names):
            cols, ref = slice(2 * k, 2 * k + 2), limb_cycle(mentor_cycle, k)
            palms[name] = {"imitator_tracked": compare(ref, uv_tracked[:, cols], rate, steady_from, "", limb_fit(fit_i, k)),
                           "imitator_exact": compare(ref, uv_exact[:, cols], rate, steady_from, "", limb_fit(fit_gt, k))}
    return Comparison(tracked, exact, palms)


def settle_time(uv: np.ndarray, steady_loop: np.ndarray, tol_px: float, rate: float) -> float:
    """Seconds until the palm stays within ``tol_px`` of the steady loop for
    the rest of the run (inf if it never does)."""
    d = cyc.polyline_distance(uv, steady_loop)
    out = np.flatnonzero(d > tol_px)
    if len(out) == 0:
        return 0.0
    if out[-1] == len(uv) - 1:
        return float("inf")
    return float((out[-1] + 1) / rate)


# --- the summary (report.json) ---------------------------------------------------------------


def babbling_summary(run: ArmRun) -> dict:
    """One arm's babbling in report.json: how many puppets swept the path, the chosen inverse model's reprojection."""
    e, cfg = run.errors[run.chosen], run.log.config
    return {"batch": int(cfg.batch), "trials": int(cfg.trials), "finished": int(len(run.finished)),
            "trials_used": run.log.trials_used.tolist(), "chosen": int(run.chosen),
            "reprojection_mean_px": float(e.mean()), "reprojection_max_px": float(e.max()),
            "reprojection_max_pct": float(100 * e.max() / bab.path_size(run.log.path))}


def output_files(out_dir: str, names) -> dict:
    """What each output is called -> its absolute path."""
    out = [("cpg", "cpg.npz"), ("inverse", "inverse.npz")]
    out += [(f"inverse_{name}", inverse_file(k, name)) for k, name in enumerate(names) if k > 0]
    out += [("report_json", "report.json"), ("report_md", "report.md"), ("fig8", "fig8.png"), ("babbling", "babbling.png"),
            ("mentor_video", "mentor.mp4"), ("imitator_video", "imitator.mp4"), ("side_by_side", "side_by_side.mp4")]
    return {k: os.path.join(os.path.abspath(out_dir), f) for k, f in out}


def targets(comparison: Comparison, basin: dict) -> dict:
    """The targets: nRMSE <= 5 % and period within 2 % (all palms and each),
    and at least 9 in 10 band starts settled within one period."""
    checks = [comparison.tracked] + [p["imitator_tracked"] for p in comparison.palms.values()]
    return {"nrmse": all(c["nrmse"] <= 0.05 for c in checks), "period": all(c["period_error"] <= 0.02 for c in checks),
            "settle": basin["settled"] >= int(np.ceil(0.9 * max(1, basin["n"])))}


def summarize(*, video: str, out_dir: str, rate: float, mentor_frames: int, mentor_fit, runs, fitted, start,
              comparison: Comparison, settle: np.ndarray, settle_tol: float, names) -> dict:
    """The run's summary (report.json, less its wall time): the mentor's loop
    (``mentor_fit``, a ``CycleFit`` of ``mentor_frames`` frames), each arm's
    babbling (``runs``), the fitted CPG (``fitted``, played from ``start``),
    the ``comparison`` and the band starts' ``settle`` times in periods."""
    many = len(names) > 1
    babbling = [babbling_summary(r) for r in runs]
    s = {
        "mentor_video": os.path.abspath(video), "out_dir": os.path.abspath(out_dir), "rate": rate,
        "mentor": {"frames": int(mentor_frames), "loops": int(mentor_fit.loops), "period_s": float(mentor_fit.cycle.period),
                   "size_px": float(cyc.size(mentor_fit.cycle)), "transient_s": float(mentor_fit.transient_s), "noise": float(mentor_fit.noise)},
        "babbling": dict(zip(names, babbling)) if many else babbling[0],
        "cpg": {"dim": int(fitted.model.dim), "period_s": float(fitted.model.period), "fit_seconds": float(fitted.seconds),
                "loss": float(fitted.loss), "start": np.asarray(start, float).tolist()},
        "imitator_tracked": comparison.tracked, "imitator_exact": comparison.exact,
        "basin": {"n": int(len(settle)), "settled": int(np.sum(settle <= 1.0)), "settle_periods": settle.tolist()},
        "settle_tol": float(settle_tol),
        "files": output_files(out_dir, names),
    }
    if many:
        s["limbs"] = list(names)
        s["mentor"]["palms"] = {name: {"size_px": float(cyc.size(limb_cycle(mentor_fit.cycle, k)))} for k, name in enumerate(names)}
        s["palms"] = comparison.palms
    s["targets"] = targets(comparison, s["basin"])
    return s


def write_report(out_dir: str, s: dict, markdown: bool = True):
    """``s`` as ``out_dir/report.json`` (and as ``report.md``)."""
    files.write_text(os.path.join(out_dir, "report.json"), json.dumps(s, indent=2, default=float))
    if markdown:
        files.write_text(os.path.join(out_dir, "report.md"), report_md(s))


# --- the summary for people ----------------------------------------------------------------


def report_md(s: dict) -> str:
    """The summary ``s`` as report.md: the mentor, babbling and CPG in words, the comparison as a table."""
    im, gt, bs = s["imitator_tracked"], s["imitator_exact"], s["basin"]
    t = s["targets"]
    palms = s.get("palms", {})
    ok = lambda b: "met" if b else "NOT met"
    bab_of = s["babbling"] if palms else {"": s["babbling"]}
    loop = "averaged visual loop" + (f" ({' and '.join(palms)} palms, {2 * len(palms)}-D)" if palms else "")
    sizes = "".join(f"; {name} palm loop {p['size_px']:.1f} px" for name, p in s["mentor"].get("palms", {}).items())
    rows = []
    for name, p in palms.items():
        pi, pg = p["imitator_tracked"], p["imitator_exact"]
        rows += [f"| {name} palm: nRMSE (of its loop size) | {pi['nrmse']:.2%} | {pg['nrmse']:.2%} |",
                 f"| {name} palm: period | {pi['period_s']:.3f} s ({pi['period_error']:.2%} off) | {pg['period_s']:.3f} s ({pg['period_error']:.2%} off) |"]
    return "\n".join([
        "# cpgjax imitation report",
        "",
        f"Mentor video `{s['mentor_video']}`: {s['mentor']['frames']} frames at {s['rate']:g} FPS; "
        f"{loop} of {s['mentor']['loops']} loops, period {s['mentor']['period_s']:.3f} s, "
        f"size {s['mentor']['size_px']:.1f} px (bounding-box diagonal){sizes}.",
        *[f"Babbling{f', {name} arm' if name else ''}: {b['finished']}/{b['batch']} random starts swept the path "
          f"within {b['trials']} trials; chosen puppet {b['chosen']} "
          f"(reprojection mean {b['reprojection_mean_px']:.2f} px, max {b['reprojection_max_px']:.2f} px)." for name, b in bab_of.items()],
        f"CPG: {s['cpg']['dim']}-D, period {s['cpg']['period_s']:.3f} s, fitted in {s['cpg']['fit_seconds']:.1f} s.",
        "",
        f"| imitator vs mentor (steady loops{', all palms' if palms else ''}) | tracked in imitator.mp4 | exact projection |",
        "|---|---|---|",
        f"| nRMSE (of mentor loop size) | {im['nrmse']:.2%} | {gt['nrmse']:.2%} |",
        f"| Hausdorff (of size) | {im['hausdorff']:.2%} | {gt['hausdorff']:.2%} |",
        f"| period | {im['period_s']:.3f} s ({im['period_error']:.2%} off) | {gt['period_s']:.3f} s ({gt['period_error']:.2%} off) |",
        *rows,
        "",
        f"Random band starts: {bs['settled']}/{bs['n']} settled within one period "
        f"(settle times, periods: {', '.join('inf' if not np.isfinite(x) else f'{x:.2f}' for x in bs['settle_periods'])}).",
        f"*Settled* means: from that time on the palm{'s' if palms else ''} (exact projection"
        f"{', as one point of the joint path' if palms else ''}) stay{'' if palms else 's'} within {s['settle_tol']:.0%} of the "
        f"mentor loop's size of the imitator's own steady visual loop (its last two loops from the filmed run).",
        "",
        f"Targets: nRMSE <= 5 %{' (all palms and each)' if palms else ''}: {ok(t['nrmse'])}; period within 2 %: {ok(t['period'])}; "
        f">= 9 of 10 starts settle within one period: {ok(t['settle'])}.",
        f"Wall time: {s['seconds']:.0f} s.",
        "",
    ])


def format_summary(s: dict) -> str:
    """The summary ``s`` in the few lines ``cpgjax imitate`` and ``cpgjax demo`` print."""
    im, gt = s["imitator_tracked"], s["imitator_exact"]
    palms = s.get("palms", {})
    outputs = " ".join(os.path.basename(f) for f in s["files"].values())
    bab_of = s["babbling"] if palms else {"": s["babbling"]}
    finished = ", ".join(f"{f'{n} ' if n else ''}{b['finished']}/{b['batch']}" for n, b in bab_of.items())
    return "\n".join([
        f"outputs in {s['out_dir']}: {outputs}",
        f"mentor loop: period {s['mentor']['period_s']:.3f} s, size {s['mentor']['size_px']:.1f} px; "
        f"babbling {finished} finished",
        f"imitator vs mentor (tracked{', all palms' if palms else ''}): nRMSE {im['nrmse']:.2%}, Hausdorff {im['hausdorff']:.2%}, "
        f"period {im['period_s']:.3f} s ({im['period_error']:.2%} off); exact: nRMSE {gt['nrmse']:.2%}",
        *[f"  {n} palm (tracked): nRMSE {p['imitator_tracked']['nrmse']:.2%}, period {p['imitator_tracked']['period_s']:.3f} s "
          f"({p['imitator_tracked']['period_error']:.2%} off); exact: nRMSE {p['imitator_exact']['nrmse']:.2%}" for n, p in palms.items()],
        f"random band starts settled within one period: {s['basin']['settled']}/{s['basin']['n']}; wall time {s['seconds']:.0f} s",
    ])
