"""The fit as a sequence of stages: prepare the tube, train, check, retry, refine, polish, record."""
from __future__ import annotations

import time
from typing import Callable, NamedTuple

import jax
import numpy as np

from cpgjax import cycle as cyc
from cpgjax import demonstration, margins, oscillators, proximity, rounding
from cpgjax.errors import InputError
from cpgjax.fit.acceptance import CheckRecord, checked
from cpgjax.fit.ahead import CompileAhead, warm_init
from cpgjax.fit.build import Fitted, model_builder, rescaled
from cpgjax.fit.config import FitConfig, default_config
from cpgjax.fit.polish import PolishRecord, polished
from cpgjax.fit.refinement import RefineRecord, refine_program, refined
from cpgjax.fit.training import train, train_program
from cpgjax.fit.tube import Problem, build_problem, normalisation
from cpgjax.model import Model


class FitResult(NamedTuple):
    model: Model
    cycle_fit: demonstration.CycleFit
    loss: float
    seconds: float


class Setup(NamedTuple):
    """What every training of one fit shares."""

    cycle: cyc.Cycle  # the cycle the CPG learns (the demo's, rounded where it turns too sharply), demo units
    problem: Problem  # band tables and loss scales, normalised units
    make_model: Callable  # (maps, omega, meta) -> Model
    rounding: rounding.Rounding | None = None  # where the demo's cycle was rounded; None: not at all


class Retries(NamedTuple):
    """Where a retry ran: every fit's check and refinement, and which one was kept."""

    fits: tuple  # (retry number, Fitted): 0 the first training, then each retry that gave a candidate
    kept: int  # the kept fit's retry number
    fine: int | None = None  # the fine training's retry number (fine_retried); None: none ran

    def to_json(self) -> dict:
        fits = [{"retry": r, "check": f.check._asdict(), "refine": None if f.refine is None else f.refine.to_json()}
                for r, f in self.fits]
        return {"fits": fits, "kept": self.kept, "fine": self.fine}


class FitInfo(NamedTuple):
    """The fit's settings and statistics: the model file's meta["info"], built once, at the end."""

    config: dict  # FitConfig._asdict()
    seed: int
    loss: float  # the kept training's final loss
    loops: int  # loops, transient_s, noise, harmonics: the demo cycle's extraction (demonstration.CycleFit)
    transient_s: float
    noise: float
    harmonics: int
    rounding: dict | None  # rounding.Rounding of the demo's cycle; None where it needed none
    period_before_scaling: float  # the learned period (s) before the time scaling
    refine: RefineRecord | None  # None where the check passed open-loop, or refinement is off
    check: CheckRecord | None  # None where refinement (and with it the check) is off
    retries: Retries | None
    polish: PolishRecord | None = None  # None where the fit did not train on (cpgjax.fit.polish)

    def to_json(self) -> dict:
        d = self._asdict()
        d["refine"] = None if self.refine is None else self.refine.to_json()
        d["check"] = None if self.check is None else self.check._asdict()
        d["retries"] = None if self.retries is None else self.retries.to_json()
        d["polish"] = None if self.polish is None else self.polish._asdict()
        return d


def prepare(c: cyc.Cycle, cfg: FitConfig, name: str) -> Setup:
    """Normalise the cycle, refuse what cannot be a limit cycle, round its sharp turns, build its band
    and the base oscillator's tables."""
    center, scale = normalisation(c.coef)
    coef_n = c.coef.copy()
    coef_n[0] = 0.0
    coef_n = coef_n / scale
    two_d = c.coef.shape[1] == 2
    if two_d:  # a true crossing (a figure eight) first; a tiny loop at a sharp turn is the rounding's
        demonstration.check_planar_simple(c, name, allow_turns=cfg.round_radius > 0)
    for contact in proximity.contacts(coef_n)[:1]:  # distinct parts too close for a basin between them
        raise InputError(proximity.contact_message(name, contact))
    before, cut, spread = coef_n, 0, 0.0
    if cfg.round_radius > 0:  # undo tiny 2-D loops at sharp turns (noise at a tip), spread strokes that double back
        coef_n, cut, spread = rounding.round_turns(coef_n, cfg.round_radius)
        if two_d and cut:
            demonstration.check_planar_simple(c._replace(coef=_demo_units(coef_n, center, scale)), name)
    rounded = rounding.measure(before, coef_n, cfg.round_radius, cut, spread)
    if rounded is not None:
        c = c._replace(coef=_demo_units(coef_n, center, scale))
    band = margins.build(coef_n, n=cfg.n_phase, band=cfg.band, alpha=cfg.alpha, floor=cfg.turn_floor, name=name)
    osc = oscillators.get(cfg.base)
    base_params = osc.init()
    t_base = osc.period(base_params)
    dt_base = t_base / cfg.base_steps_per_period
    contraction = 2 * np.pi / t_base  # extra B coordinates contract at the base's angular rate
    pr = build_problem(band, osc, base_params, cfg, dt_base, contraction)
    return Setup(c, pr, model_builder(c, band, osc, base_params, dt_base, contraction, center, scale), rounded)


def _demo_units(coef_n: np.ndarray, center, scale) -> np.ndarray:
    coef = coef_n * scale
    coef[0] += center
    return coef


def trained(key, setup: Setup, cfg: FitConfig, program, name: str, ahead: CompileAhead | None = None) -> Fitted:
    """Train the maps, build the CPG and scale its time so its period is the demo's."""
    maps, loss = train(key, setup.problem, cfg, program)
    if ahead is not None:
        ahead.wait("period")
    if not np.isfinite(loss):
        raise InputError(f"{name}: training diverged (loss {loss}); try another --seed or a smaller learning rate")
    model, t_learned = rescaled(setup.make_model(maps, 2 * np.pi / setup.cycle.period, {}), name)
    return Fitted(model, maps, loss, t_learned)


def training_key(key, retry: int):
    """The key a fit's training ``retry`` draws from (0: the first training, the fit's own key)."""
    return key if retry == 0 else jax.random.fold_in(key, 1 + retry)


def retried(first: Fitted, key, setup: Setup, cfg: FitConfig, program, name: str) -> tuple[Fitted, int, list]:
    """Where the first training misses its check, train again from other initial maps (cfg.retries
    times at most, while the check still fails) and keep the better fit by the check. A retry
    (one training, no compilation) costs less than a closed-loop refinement and passes about as
    often, so it comes first. Returns (the kept fit, its retry number, [(retry number, key, Fitted)])."""
    best, kept, fits = first, 0, [(0, key, first)]
    for r in range(cfg.retries):
        if best.check.passes():
            break
        k = training_key(key, r + 1)
        try:
            cand = trained(k, setup, cfg, program, name)
        except InputError:  # diverged, or no periodic orbit: no candidate from this retry
            continue
        cand = checked(cand, setup.problem, cfg, jax.random.fold_in(k, 1))
        fits.append((r + 1, k, cand))
        if cand.check.score() > best.check.score():
            best, kept = cand, r + 1
    return best, kept, fits


def fine_retried(best: Fitted, kept: int, fits: list, key, setup: Setup, cfg: FitConfig, program, name: str):
    """D > 2: where every training so far misses its check with its cycle more than ``cfg.cut_retry``
    of the size off the demo's, one more trains fine (``cfg.fine``: f1's first layer at many scales,
    cpgjax.maps.mlp.spread_first_layer; offsets that die out within a few half-widths and radii of
    curvature of travel, cpgjax.fit.tube.decay_limit), with the fit's own program. What no plain
    training resolves, a thumb of two strokes 1-2 % of the size apart as the hip-knee-ankle walk's
    spike, it cuts by 8-10 %, and the closed-loop refinement does not mend a cut that deep; the fine
    training reaches the tip. It is not the first training: its stiffer flow can stall beside a tight
    bend that plain trainings follow. Returns (best, kept, fits, the fine training's retry number or
    None, (its config, its program) or None)."""
    if (best.check.passes() or setup.problem.tb.c.shape[1] <= 2 or cfg.fine or cfg.cut_retry <= 0
            or min(f.check.gap for _, _, f in fits) <= cfg.cut_retry):
        return best, kept, fits, None, None
    fine = cfg._replace(fine=True)
    r = fits[-1][0] + 1
    k = training_key(key, r)
    try:
        cand = trained(k, setup, fine, program, name)
    except InputError:
        return best, kept, fits, None, None
    cand = checked(cand, setup.problem, fine, jax.random.fold_in(k, 1))
    fits = fits + [(r, k, cand)]
    if cand.check.score() > best.check.score():
        best, kept = cand, r
    return best, kept, fits, r, (fine, program)


def accepted(first: Fitted, key, setup: Setup, cfg: FitConfig, program, name: str,
             ahead: CompileAhead | None = None) -> tuple[Fitted, Retries | None, tuple]:
    """The first training checked; where it misses the check, retried (``retried``, then
    ``fine_retried``); where every training still misses, each refined on the closed loop
    (``refinement.refined``), the better by the check first, until one passes. The refinement's
    program compiles only then, once. Returns (the kept fit, the retries' record or None, (the config,
    the training program) the kept fit trained with)."""
    first = checked(first, setup.problem, cfg, jax.random.fold_in(key, 1), ahead)
    best, kept, fits = retried(first, key, setup, cfg, program, name)
    best, kept, fits, fine_r, fine = fine_retried(best, kept, fits, key, setup, cfg, program, name)
    done = {}
    if not best.check.passes():
        # The fine fit is not refined: the refinement's open-loop loss is the plain tube flow's, and
        # from those maps its attempts broke the cycle (walk3d at seeds 1-3: 6 of 6).
        order = sorted([rkf for rkf in fits if rkf[0] != fine_r], key=lambda rkf: rkf[2].check.score(), reverse=True)
        refine_with = refine_program(setup.problem, cfg, best.maps)
        for r, k, f in order:
            done[r] = refined(f, setup.problem, cfg, jax.random.fold_in(k, 1), name, refine_with)
            if done[r].check.score() > best.check.score():
                best, kept = done[r], r
            if best.check.passes():
                break
    record = tuple((r, done.get(r, f)) for r, _, f in fits)
    trained_with = fine if fine is not None and kept == fine_r else (cfg, program)
    return best, Retries(record, kept, fine_r) if len(fits) > 1 else None, trained_with


def fit_cycle(cycle_fit: demonstration.CycleFit, rate: float, *, config: FitConfig | None = None, seed: int = 0,
              name: str = "demo") -> FitResult:
    """Fit the maps for an extracted cycle; returns a Model in the demo's units."""
    cfg = config or default_config()
    t0 = time.perf_counter()
    init = warm_init(cycle_fit.cycle.coef.shape[1], cfg.width)
    try:
        setup = prepare(cycle_fit.cycle, cfg, name)
    finally:
        init.join()
    key = jax.random.PRNGKey(seed)
    # What follows training (period, recovery check) compiles for the maps' shapes only: compile
    # it on another thread while the maps train; leaving the block stops it, or lets it finish.
    with CompileAhead(setup.problem, cfg, setup.make_model) as ahead:
        program = train_program(setup.problem, cfg)
        best, retries, (cfg_kept, program_kept) = trained(key, setup, cfg, program, name, ahead), None, (cfg, program)
        if cfg.refine_steps > 0:
            best, retries, (cfg_kept, program_kept) = accepted(best, key, setup, cfg, program, name, ahead)
    best, polish = polished(best, training_key(key, retries.kept if retries else 0), setup, cfg_kept, name, program_kept)
    r = setup.rounding
    info = FitInfo(cfg._asdict(), int(seed), best.loss, cycle_fit.loops, cycle_fit.transient_s, cycle_fit.noise,
                   cycle_fit.harmonics, None if r is None else r._asdict(), best.period_before_scaling, best.refine,
                   best.check, retries, polish)
    meta = {"base": oscillators.describe(cfg.base), "rate": float(rate), "info": info.to_json()}
    model = best.model._replace(meta=meta, demo_coef=None if r is None else np.asarray(cycle_fit.cycle.coef, np.float64))
    return FitResult(model=model, cycle_fit=cycle_fit, loss=best.loss, seconds=time.perf_counter() - t0)


def fit(demo: np.ndarray, rate: float, *, config: FitConfig | None = None, seed: int = 0, name: str = "demo") -> FitResult:
    """Demo [T, D] sampled at ``rate`` Hz -> a CPG whose limit cycle is the demo's averaged loop."""
    x = demonstration.validate(np.asarray(demo), name)
    cf = demonstration.extract_cycle(x, rate, name)
    return fit_cycle(cf, rate, config=config, seed=seed, name=name)
