"""The fit's settings: one FitConfig, its defaults from ``default_config(**overrides)``."""
from __future__ import annotations

from typing import NamedTuple

from cpgjax.rounding import RADIUS


class FitConfig(NamedTuple):
    base: str = "hopf"  # base oscillator spec (built-in name, module or .py file)
    width: int = 64  # hidden units in each of the two hidden layers of f1 and f2
    steps: int = 3000  # Adam steps (fresh batch each)
    batch: int = 1024  # samples per step
    lr: float = 1e-2  # peak learning rate (warm-up, then cosine decay)
    tau: float = 0.04  # offset decay time constant, fraction of the period
    narrowing: float = 1.5  # 2-D: where the band narrows faster than 1 / tau, offsets decay this many times as fast as it narrows (cpgjax.fit.tube); 0: at tau everywhere
    band: float = 0.12  # largest margin half-width, fraction of the cycle size
    alpha: float = 0.45  # largest margin half-width, fraction of the local reach
    round_radius: float = RADIUS  # strokes that double back closer than 2 x this (fraction of the size) are spread to it; 0: off
    turn_floor: float = 0.002  # smallest margin half-width at a sharp turn (fraction of the size; the band table's, not N-D aniso samples': cpgjax.fit.tube); 0: such a turn is refused
    radial_floor: float = 0.0  # D > 2: f1 maps offsets over max(half-width, this x size) to B's margins (cpgjax.fit.tube); 0: off
    rho_base: float = 0.3  # base margins at (1 -/+ rho_base) x the base cycle
    outside: float = 2.5  # training zone beyond the margins, in half-widths
    n_phase: int = 512  # band table resolution
    base_steps_per_period: int = 200  # dt_base = base period / this
    forward_weight: float = 30.0  # forward-map loss weight: a faithful f1 keeps f2 simple
    arc_phase: float = 1.0  # D > 2: f1 maps phase phi to B's phase theta(phi), d theta / d phi ~ |c'(phi)|^this (1: arc length; cpgjax.fit.tube); 0 and 2-D: time-uniform
    aniso: bool = True  # N-D: a sample's tube half-width follows the reach along its own normal direction (False: the worst direction's)
    # D > 2, the fine training (cpgjax.fit.pipeline.fine_retried): where every training so far cuts the
    # demo's cycle by more than cut_retry, one more trains with f1's units at many scales and offsets
    # that die out within a few half-widths and radii of curvature of travel (cpgjax.fit.tube).
    fine: bool = False  # D > 2: every training fine, not only that one
    cut_retry: float = 0.05  # the Hausdorff gap (fraction of the size) of every training so far over which it runs (acceptance.SHAPE_LOST: the shape lost); 0: never
    fine_init: float = 30.0  # fine: f1's first-layer units start with transition widths from the input's scale down to 1 / this of it (cpgjax.maps.mlp.spread_first_layer)
    decay_travel: float = 2.0  # fine: an offset decays within this many half-widths of travel along the cycle (cpgjax.fit.tube.decay_limit); 0: off
    decay_turn: float = 0.4  # fine: ... and within this many radii of curvature of travel; 0: off
    # Closed-loop refinement, run only when a displaced-start check fails after the open-loop fit.
    refine_steps: int = 450  # Adam steps through rollouts; 0 turns refinement (and its check) off
    refine_short: int = 90  # steps of a first, short attempt where few starts fail (REFINE_SHORT_FROM); 0: none
    refine_check: int = 200  # displaced starts (2-5 % of size) in the check that decides on refining
    refine_batch: int = 128  # displaced starts rolled out per step
    refine_lo: float = 0.02  # smallest start displacement, fraction of the cycle size
    refine_hi: float = 0.06  # largest start displacement
    refine_horizon: float = 0.5  # rollout length, periods
    refine_dt: float = 0.04  # rollout step, fraction of the period
    refine_method: str = "rk4"  # rollout integrator: "euler" or "rk4"
    refine_tau: float = 0.15  # distance envelope d0 exp(-t / tau), fraction of the period
    refine_floor: float = 0.002  # envelope floor, fraction of the cycle size
    refine_lr: float = 1e-3  # peak learning rate of the refinement
    refine_anchor: float = 0.3  # weight of on-cycle rollouts tracking the cycle in phase (keeps shape and speed)
    refine_weight: float = 10.0  # weight of the open-loop tube-flow loss (keeps the cycle and period)
    retries: int = 1  # full re-trainings (other initial maps) where the first training misses its check, before refining
    # Polish (cpgjax.fit.polish): a fit that passes its check open-loop but whose cycle is still off trains on.
    polish_above: float = 0.005  # orbital nRMSE (fraction of the size) over which it does (the target); 0: never
    polish_steps: int = 1000  # its extra Adam steps, in two halves, the second against the learned cycle's offset (fresh Adam each)
    polish_lr: float = 5e-3  # their peak learning rate


def default_config(**overrides) -> FitConfig:
    return FitConfig()._replace(**overrides)
