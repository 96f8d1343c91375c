"""Acceptance check: does a fitted CPG recover displaced starts, and is its cycle the demo's?

The check is the report's recovery sweep on cfg.refine_check starts displaced 2-5 % of the size
(all must come back), and the Hausdorff gap between the learned cycle and the demo's (at most
CHECK_GAP of the size). Refinement, retries and the CLI's warning all read it; they rank fits by
it, the demo's shape first (SHAPE_LOST).
"""
from __future__ import annotations

from typing import Mapping, NamedTuple

import jax
import numpy as np

from cpgjax import basin, orbit, report
from cpgjax.fit.build import Fitted
from cpgjax.fit.config import FitConfig
from cpgjax.fit.tube import Problem
from cpgjax.model import Model

CHECK_GAP = 0.02  # the fit warns where its learned cycle is further than this (of size) from the demo's (Hausdorff)
# A learned cycle further than this from the demo's has lost its shape: it stalls at a fixed point,
# or cuts off a lobe. Every start may still "recover" to it, so the check ranks any fit that keeps
# the shape above it, and of two that lost it, the nearer first.
SHAPE_LOST = 0.05


class CheckRecord(NamedTuple):
    """One fit's check, as meta["info"]["check"] stores it."""

    starts: int  # displaced starts swept
    recovered: float  # fraction of them back within 1 % of the learned cycle inside 3 periods
    median: float  # median recovery time, periods (inf where over half stay out)
    gap: float  # Hausdorff distance of the learned cycle to the demo's, fraction of the size

    def passes(self) -> bool:
        return self.recovered >= 1.0 and self.gap <= CHECK_GAP

    def score(self):
        """Order of two fits by their checks: passing, then the demo's shape kept (a gap within
        SHAPE_LOST; beyond it, the smaller), then more starts recovered, then a smaller gap."""
        return (self.passes(), -max(self.gap, SHAPE_LOST), self.recovered, -self.gap)

    def refine_score(self):
        """Order of refinement candidates: passing the check, then the shape kept, then more starts
        recovered, then faster."""
        return (self.passes(), -max(self.gap, SHAPE_LOST), self.recovered, -self.median)


def _record(check: CheckRecord | Mapping) -> CheckRecord:
    return check if isinstance(check, CheckRecord) else CheckRecord(**check)


def cycle_gap(c: np.ndarray, learned: np.ndarray, size: float) -> float:
    """Hausdorff distance between two sampled closed curves [M, D] and [L, D], a fraction of ``size``
    (point to point: within half a sample spacing of the polyline measure, ms instead of ~0.4 s)."""
    c, learned = np.asarray(c, np.float64), np.asarray(learned, np.float64)
    d2 = np.sum(c**2, 1)[:, None] + np.sum(learned**2, 1)[None] - 2.0 * c @ learned.T
    d = np.sqrt(np.maximum(d2, 0.0))
    return float(max(d.min(1).max(), d.min(0).max()) / size)


def recovery_check(model: Model, cfg: FitConfig, key):
    """The report's recovery sweep on cfg.refine_check displaced starts: (recovered fraction,
    median recovery time in periods, the learned cycle [512, D] in normalised units)."""
    model_n = orbit.normalised(model)
    rec = report.recovery(model_n, cfg.refine_check, key)
    # The sweep has just found this model's learned cycle: basin's memo gives it back.
    return rec["recovered_fraction"], rec["median"], basin.reference_cycle(model_n)


def measure(model: Model, pr: Problem, cfg: FitConfig, key) -> tuple[CheckRecord, np.ndarray]:
    """(the check, the learned cycle [512, D] in normalised units)."""
    recovered, median, learned = recovery_check(model, cfg, key)
    return CheckRecord(cfg.refine_check, recovered, median, cycle_gap(pr.tb.c, learned, pr.size)), learned


def checked(fitted: Fitted, pr: Problem, cfg: FitConfig, key, ahead=None) -> Fitted:
    """The fit with its check (displaced starts recovering, the learned cycle's gap to the demo's)
    and the learned cycle the check found. ``key``: the fit's check-and-refine key (``refined``
    takes the same). ``ahead``: the CompileAhead compiling the check, if any."""
    if ahead is not None:
        ahead.wait("check")
    check, learned = measure(fitted.model, pr, cfg, jax.random.split(key)[0])
    return fitted._replace(check=check, learned=learned)


def shape_error(model: Model, learned: np.ndarray) -> float:
    """Orbital nRMSE of the learned cycle (normalised units) against the demo cycle, as the report measures it."""
    in_units = learned * np.asarray(model.params.scale) + np.asarray(model.params.center)
    return orbit.orbital_nrmse(model, in_units)  # the report's figure, without its Hausdorff distance


def check_warning(info: dict, name: str) -> str | None:
    """One line for the user where the fit's own check (info["check"]) misses the targets, else None."""
    ck = info.get("check")
    if not ck or _record(ck).passes():
        return None
    return (f"warning: {name}: the fit's own check found {ck['recovered']:.1%} of {ck['starts']} displaced starts "
            f"recovering and the learned cycle up to {ck['gap']:.1%} of the size off the demo's; fit again with "
            "another --seed, and see `cpgjax check` for the full report")
