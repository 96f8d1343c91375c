"""The fitted CPG from its maps: the Model (all else fixed by the fit) and its time scaling."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from cpgjax import margins, orbit
from cpgjax.cpg import CPGParams
from cpgjax.errors import InputError
from cpgjax.model import Model


def model_builder(c, band: margins.Band, osc, base_params, dt_base, contraction, center, scale):
    """(maps, omega, meta) -> the fitted CPG's Model with these maps (all else fixed by the fit)."""
    tables = {"phase": band.phase, "inner": band.inner, "outer": band.outer}

    def make_model(maps, omega, meta):
        params = CPGParams(
            forward=maps["forward"], backward=maps["backward"], base_params=base_params,
            omega=jnp.float32(omega), dt_base=jnp.float32(dt_base), contraction=jnp.float32(contraction),
            center=jnp.asarray(center, jnp.float32), scale=jnp.asarray(scale, jnp.float32), base=osc,
        )
        return Model(params=params, cycle=c, margins=tables, meta=meta)

    return make_model


def rescaled(model: Model, name: str) -> tuple[Model, float]:
    """Time scaling: omega multiplies the whole field, so the learned cycle's period is exactly
    inversely proportional to it. Measure it once and rescale so it equals the demo's.
    Returns (the rescaled model, the period before scaling)."""
    t_learned = orbit.learned_cycle(model).period
    if not (np.isfinite(t_learned) and t_learned > 0):
        raise InputError(f"{name}: the fitted CPG has no periodic orbit through the demo cycle; try another --seed")
    params = model.params.replace(omega=jnp.float32(float(model.params.omega) * t_learned / model.cycle.period))
    return model._replace(params=params), float(t_learned)


def open_loop_omega(model: Model, period_before_scaling: float):
    """The omega ``rescaled`` started from (the maps' own time scale), to rescale other maps alike."""
    return model.params.omega * model.cycle.period / period_before_scaling


class Fitted(NamedTuple):
    """One training's outcome, through its check and any refinement (what the fit's record reads)."""

    model: Model  # the time-scaled CPG; meta {} until the fit attaches its record
    maps: dict  # the maps the model carries: {"forward", "backward"}
    loss: float  # the training's final loss (mean of its last 100 steps)
    period_before_scaling: float  # the learned period (s) before the time scaling
    check: Any = None  # acceptance.CheckRecord; None where no check ran (refinement off)
    refine: Any = None  # refinement.RefineRecord; None where no refinement ran
    learned: Any = None  # the learned cycle [512, D] in normalised units, as the check found it
