"""The network experiments as library calls (a config in, figures and a JSON summary in a folder, the summary out).

``gait_transitions``: four Laikago leg CPGs (:mod:`.legs`) coupled as a quadruped, every preset
locked, the walk -> trot -> bound sequence, frequency and amplitude changes; measured against the
targets. ``entrainment``: the same legs following an external rhythm at 0.7 .. 1.4 x their own, a
phase reset on an event, and a limb held by a hand and released. Both write their figures
(:mod:`.plots`) and a JSON summary, and share :func:`leg_network`.
"""
from __future__ import annotations

import argparse
import os
import time
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import files, fit, orbit
from cpgjax import model as model_io
from cpgjax.network import analysis, behaviour, build, gaits, legs, measure, plots, trials
from cpgjax.network import dynamics as dyn
from cpgjax.network import io as net_io
from cpgjax.network import units as un

PATTERN_TOL, CHANGE_TOL = np.radians(2.0), np.radians(5.0)  # the targets
START_OFF = np.array([0.0, 0.9, -0.7, 1.6])  # rad off the first gait's pattern at the start (no symmetry to sit on)


class GaitConfig(NamedTuple):
    data: str | None = None  # laikago_walk.npy (default: ../shared/data/mocap beside the repo)
    width: int = 64  # leg CPG map width
    steps: int = 3000  # training steps
    seed: int = 0
    loops: int = 4  # tiles of the clip in each leg's demo
    noise: float = 0.005  # demo noise, fraction of the leg loop's size
    sequence: tuple = ("walk", "trot", "bound")  # the transitions run and plotted
    presets: tuple = ("walk", "trot", "pace", "bound", "gallop")  # each locked and measured
    settle: float = 6.0  # periods under the first gait before the sequence
    hold: float = 4.0  # periods per gait
    steps_per_period: int = 200


def gait_config(**overrides) -> GaitConfig:
    return GaitConfig()._replace(**overrides)


def leg_network(cfg, out_dir: str | None = None, gait: str = "walk"):
    """(Network, [LegFit]) of the four fitted legs, phase origins at the hip's largest angle; models saved."""
    fits = legs.fit_legs(legs.read(cfg.data), fit.default_config(width=cfg.width, steps=cfg.steps), cfg.seed,
                         cfg.loops, cfg.noise)
    units = [un.make_unit(f.model, leg) for f, leg in zip(fits, gaits.LEGS)]
    net = build.couple([f.model for f in fits], gait, names=gaits.LEGS, origin=legs.origins(units), units=units)
    if out_dir is not None:
        for f, leg in zip(fits, gaits.LEGS):
            model_io.save(os.path.join(out_dir, f"{leg}.npz"), f.model)
        net_io.save(os.path.join(out_dir, "legs.npz"), net)
    return net, fits


def _segment(p, state, periods, T, spp, signal=None):
    n = int(round(periods * spp))
    return analysis.run(p, state, n, T / spp, signal)


def _change(params, state, new_params, cfg, T, steady_steps) -> tuple:
    """Run new_params for cfg.hold periods from state: (last state, trace, figures of the change)."""
    last, tr = _segment(new_params, state, cfg.hold, T, cfg.steps_per_period)
    err = measure.pattern_error(tr.theta, new_params.biases)
    tail = tr.t >= tr.t[-1] - T
    figures = {
        "settle_5deg_periods": (measure.settle_time(tr.t, err, CHANGE_TOL) - tr.t[0]) / T,
        "steady_error_deg": float(np.degrees(err[tail].max())),
        "largest_step_ratio": float((measure.max_steps(params, tr.q) / steady_steps).max()),
        "shape_nrmse_own": measure.shape_error(params, tr.q[tail]).tolist(),
    }
    return last, tr, figures


def _frequency_settle(tr, target, T, window: int = 10) -> float:
    th = np.unwrap(tr.theta, axis=0)
    rate = (th[2 * window:] - th[:-2 * window]) / (tr.t[2 * window:] - tr.t[:-2 * window])[:, None]
    err = np.abs(rate / target - 1).max(axis=1)
    return (measure.settle_time(tr.t[window:-window], err, 0.02) - tr.t[0]) / T


def _modulations(params, state, T, cfg) -> dict:
    """Frequency x0.5, x2 and amplitude x0.5, x1.5 from a locked state: settling, and the largest step against
    the larger of the old and the new steady cycle's (a change between two rhythms is no faster than both)."""
    out, dt = {}, T / cfg.steps_per_period
    w = np.asarray(params.omega)
    for f in (0.5, 2.0):
        _, tr = _segment(build.modulate(params, omega=f * w), state, 2.0, T, cfg.steps_per_period)
        ref = np.maximum(measure.steady_step(params, dt), measure.steady_step(params, dt, f * w))
        out[f"frequency_x{f:g}"] = {"settle_2pct_periods": _frequency_settle(tr, f * w, T),
                                    "largest_step_ratio": float((measure.max_steps(params, tr.q) / ref).max())}
    for a in (0.5, 1.5):
        _, tr = _segment(build.modulate(params, amplitude=a), state, 2.0, T, cfg.steps_per_period)
        d = measure.distance_to_own(params, tr.q, amplitude=[a] * len(params.units)).max(axis=1)
        ref = np.maximum(measure.steady_step(params, dt), measure.steady_step(params, dt, amplitude=[a] * len(w)))
        out[f"amplitude_x{a:g}"] = {"settle_1pct_size_periods": (measure.settle_time(tr.t, d, 0.01) - tr.t[0]) / T,
                                    "largest_step_ratio": float((measure.max_steps(params, tr.q) / ref).max())}
    return out


def _demo_error(net, q) -> list[float]:
    """Each unit's orbital nRMSE against its demo cycle (the fit's error plus anything the network adds)."""
    return [orbit.orbital_error(m, q[:, a:b])["orbital_nrmse"] for m, (a, b) in zip(net.models, dyn.bounds(net.params))]


def _switching(net, state, T, cfg) -> dict:
    """Behaviour switching in the same joint space: FR takes FL's stride. The report first (starts on FR's cycle
    rolled out under FL's CPG), then the live switch where FR's cycle is farthest from FL's: its largest step
    against the new cycle's, and when FR is within 1 % of the new cycle's size."""
    report = behaviour.switch_report(net.models[0], net.models[1])
    p, spp = net.params, cfg.steps_per_period
    old = measure.own_cycles(p)[0]
    new = measure.own_cycles(p._replace(units=(un.make_unit(net.models[1]),) + p.units[1:]))[0]
    gap = cyc.polyline_distance(old, new) / cyc.size(new)
    theta = float(dyn.phases(p, state.x)[0] + p.origin[0])  # on the unit's own cycle table
    wait = np.mod(2 * np.pi * np.argmax(gap) / len(gap) - theta, 2 * np.pi) / float(p.omega[0])
    state, _ = _segment(p, state, wait / T, T, spp)
    net2, s2 = behaviour.switch(net, state, 0, net.models[1], "fr<-fl")
    _, tr = _segment(net2.params, s2, 2.0, T, spp)
    d = measure.distance_to_own(net2.params, tr.q)[:, 0]
    ref = measure.steady_step(net2.params, T / spp)[0]
    return {**report, "live_start_distance": float(d[0]),
            "live_on_new_cycle_periods": (measure.settle_time(tr.t, d, 0.01) - tr.t[0]) / T,
            "live_largest_step_ratio": float(measure.max_steps(net2.params, tr.q)[0] / ref)}


def gait_transitions(cfg: GaitConfig, out_dir: str) -> dict:
    """Fit the legs, lock every preset, run the sequence and the modulations; write gaits.png, gaits.json."""
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.perf_counter()
    net, fits = leg_network(cfg, out_dir, cfg.sequence[0])
    t_fit = time.perf_counter() - t0
    p, T, spp = net.params, net.period, cfg.steps_per_period
    first = build.with_gait(p, cfg.sequence[0])
    state, tr0 = _segment(first, build.init(first, np.asarray(first.biases[0]) + START_OFF), cfg.settle, T, spp)
    steady = measure.steady_step(p, T / spp)  # the steady cycle's largest step at this dt, over every alignment
    lock = {"settle_2deg_periods": measure.settle_time(tr0.t, measure.pattern_error(tr0.theta, first.biases),
                                                       PATTERN_TOL) / T}
    traces, changes, s = [tr0], [], state
    for g in cfg.sequence[1:]:
        s, tr, figs = _change(p, s, build.with_gait(p, g), cfg, T, steady)
        traces.append(tr)
        changes.append({"to": g, **figs})
    presets = {}
    for g in cfg.presets:
        _, tr, figs = _change(p, state, build.with_gait(p, g), cfg, T, steady)
        presets[g] = {**figs, "shape_nrmse_demo": _demo_error(net, tr.q[tr.t >= tr.t[-1] - T])}
    summary = {
        "units": [{"leg": leg, "period_s": float(2 * np.pi / float(u.natural)), "harmonics": f.cycle_fit.harmonics,
                   "fit_check": f.model.meta["info"].get("check")} for leg, u, f in zip(gaits.LEGS, p.units, fits)],
        "recorded_lags": legs.recorded_lags(legs.read(cfg.data)).tolist(),
        "period_s": T, "fit_seconds": t_fit, "lock_from_start": lock, "sequence": list(cfg.sequence),
        "transitions": changes, "presets": presets,
        "modulation": _modulations(build.with_gait(p, cfg.sequence[-1]), s, T, cfg),
        "switch": _switching(net._replace(params=build.with_gait(p, cfg.sequence[-1])), s, T, cfg),
    }
    summary["figure"] = plots.gait_figure(os.path.join(out_dir, "gaits.png"), net, traces, cfg.sequence, T)
    files.write_text(os.path.join(out_dir, "gaits.json"), files.strict_json(summary, indent=2))
    return summary


def format_gaits(summary: dict) -> str:
    lines = [f"figure: {summary['figure']}   period {summary['period_s']:.4f} s, legs fitted in {summary['fit_seconds']:.0f} s"]
    for g, r in summary["presets"].items():
        lines.append(f"  {g:>7}: steady pattern error {r['steady_error_deg']:.3f} deg, settles (5 deg) in "
                     f"{r['settle_5deg_periods']:.2f} T, shape nRMSE own {max(r['shape_nrmse_own']):.4%} demo "
                     f"{max(r['shape_nrmse_demo']):.3%}, largest step {r['largest_step_ratio']:.4f} x steady")
    for c in summary["transitions"]:
        lines.append(f"  -> {c['to']:>5}: within 5 deg in {c['settle_5deg_periods']:.2f} T, largest step "
                     f"{c['largest_step_ratio']:.4f} x steady")
    for k, r in summary["modulation"].items():
        figs = ", ".join(f"{n} {v:.3f}" for n, v in r.items())
        lines.append(f"  {k}: {figs}")
    w = summary["switch"]
    lines.append(f"  switch FR to FL's stride: {'safe' if w['safe'] else 'NOT safe'} ({w['converged_fraction']:.0%} of "
                 f"{w['starts']} starts on the old cycle reach the new, worst in {w['recovery_worst_periods']:.2f} T); "
                 f"live, from {w['live_start_distance']:.1%} of its size off: on the new cycle (1 %) in "
                 f"{w['live_on_new_cycle_periods']:.2f} T, largest step "
                 f"{w['live_largest_step_ratio']:.4f} x its steady")
    return "\n".join(lines)


class EntrainConfig(NamedTuple):
    data: str | None = None
    width: int = 64
    steps: int = 3000
    seed: int = 0
    loops: int = 4
    noise: float = 0.005
    gait: str = "trot"
    ratios: tuple = (0.7, 0.85, 1.0, 1.2, 1.4)  # signal frequency / the legs' own
    signals: tuple = ("sine", "hip")  # a pure sinusoid; the FR hip's own stride (harmonics and an offset)
    periods: float = 12.0  # signal periods per entrainment run
    held: float = 0.5  # periods a hand holds a limb
    away: float = 0.1  # how far the hand drags it off its cycle in the second hold, fraction of its size
    reset: float = np.pi / 3  # rad: the phase an event asks a leg to jump by
    steps_per_period: int = 200


def entrain_config(**overrides) -> EntrainConfig:
    return EntrainConfig()._replace(**overrides)


def entrainment(cfg: EntrainConfig, out_dir: str) -> dict:
    """Entrain the leg network, reset a leg's phase, hold a limb and let go; write entrainment.png and .json."""
    os.makedirs(out_dir, exist_ok=True)
    net, fits = leg_network(cfg, out_dir, cfg.gait)
    T = net.period
    state, _ = _segment(net.params, build.init(net.params), 4.0, T, cfg.steps_per_period)
    runs = {kind: [trials.entrain_run(net, state, r, kind, fits[0], cfg) for r in cfg.ratios] for kind in cfg.signals}
    reset = trials.reset_run(net, state, cfg)
    holds = [trials.hold_run(net, state, cfg, away) for away in (0.0, cfg.away)]
    summary = {
        "period_s": T,
        "entrainment": {k: [r.figures for r in v] for k, v in runs.items()},
        "reset": reset.figures,
        "held": [h.figures for h in holds],
    }
    summary["figure"] = plots.entrain_figure(os.path.join(out_dir, "entrainment.png"), net, runs, reset, holds, T)
    files.write_text(os.path.join(out_dir, "entrainment.json"), files.strict_json(summary, indent=2))
    return summary


def format_entrainment(summary: dict) -> str:
    lines = [f"figure: {summary['figure']}   period {summary['period_s']:.4f} s"]
    for kind, rows in summary["entrainment"].items():
        for r in rows:
            lines.append(f"  {kind:>4} x{r['ratio']:.2f}: locked (5 deg) in {r['lock_periods']:.2f} signal periods, "
                         f"steady phase error {r['steady_error_deg']:.2f} deg, frequency error {r['frequency_error']:.2e}")
    r = summary["reset"]
    lines.append(f"  reset by {r['jump_deg']:.0f} deg: done (2 deg) in {r['done_periods']:.2f} T, pattern kept within "
                 f"{r['pattern_error_deg']:.2f} deg, largest step {r['largest_step_ratio']:.4f} x steady")
    for h in summary["held"]:
        lines.append(f"  held {h['away']:.0%} off for {h['held_periods']:.1f} T: resumed (1 % of size) {h['resume_periods']:.3f} T "
                     f"after release, pattern back (5 deg) in {h['pattern_periods']:.2f} T, largest step "
                     f"{h['largest_step_ratio']:.4f} x steady")
    return "\n".join(lines)


def quick(cfg):
    """A shrunken config for smoke tests: small maps, short runs. 1000 training steps, not fewer: at 300 every
    leg's first training missed its check, so each was trained again and refined (17-22 s a leg on 2 cores,
    against 4-8 s at 800 or 1500 steps)."""
    fields = dict(width=16, steps=1000)
    if isinstance(cfg, GaitConfig):
        fields.update(settle=3.0, hold=2.5, presets=("trot", "bound"), steps_per_period=100)
    else:
        fields.update(ratios=(0.7, 1.4), signals=("sine",), periods=10.0, steps_per_period=100)
    return cfg._replace(**fields)



def main(doc: str, out: str, get_config, run, fmt, argv=None) -> None:
    """The experiment scripts' whole command line: ``--out``, ``--data``, ``--quick``; runs and prints the summary."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--out", default=out)
    ap.add_argument("--data", default=None, help="laikago_walk.npy (default: ../shared/data/mocap beside the repo)")
    ap.add_argument("--quick", action="store_true", help="a shrunken run (smoke tests)")
    a = ap.parse_args(argv)
    print(fmt(run(get_config(a.quick, a.data), a.out)))
