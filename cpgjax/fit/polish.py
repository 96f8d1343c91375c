"""Polish: a fit that passes its check but whose cycle is still off the demo's trains on.

The training's last steps still bring the learned cycle closer to the demo's, the more so the
more joints there are: the 8-D Laikago hip/knee loop ends its 3000 steps 0.58 % of the size off
(orbital nRMSE), and 1000 more steps bring it to 0.49 % (0.41-0.57 % with other keys and rates). Training longer everywhere costs every
fit that time and lowers the share of first trainings that pass the check (4000 steps: 35 of 48
instead of 38), so only a fit whose check passes and whose nRMSE is over ``cfg.polish_above``
trains on: ``cfg.polish_steps`` more steps of the same tube loss from its maps, with a fresh Adam
at ``cfg.polish_lr`` (warm-up, then cosine decay, as the training's). The result is checked on the
same displaced starts and kept only where it passes too and its cycle is closer to the demo's.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from cpgjax.errors import InputError
from cpgjax.fit.acceptance import checked, shape_error
from cpgjax.fit.build import Fitted, rescaled
from cpgjax.fit.config import FitConfig
from cpgjax.fit.training import polish_config, train_program


class PolishRecord(NamedTuple):
    """Where a fit trained on, as meta["info"]["polish"] stores it."""

    steps: int  # the extra Adam steps
    nrmse_before: float  # orbital nRMSE of the checked fit, fraction of the size
    nrmse_after: float | None  # the same after the extra steps (None where they gave no periodic orbit)
    check: dict | None  # the polished fit's check (acceptance.CheckRecord); None where it had no orbit
    kept: bool  # whether the polished maps replaced the fit's


def polished(fitted: Fitted, key, setup, cfg: FitConfig, name: str, program=None) -> tuple[Fitted, PolishRecord | None]:
    """``fitted`` trained ``cfg.polish_steps`` more steps and checked again, where it passed its check
    open-loop with its cycle over cfg.polish_above off. ``key``: the key its training drew from (the
    check's starts are the same). ``program``: ``train_program(setup.problem, polish_config(cfg))``
    compiled ahead (CompileAhead.polish), if any. Returns (the better fit, the record; None where it
    did not train on)."""
    if not (cfg.polish_above > 0 and cfg.polish_steps > 0 and fitted.refine is None and fitted.check is not None
            and fitted.check.passes()):
        return fitted, None
    before = shape_error(fitted.model, fitted.learned)
    if before <= cfg.polish_above:
        return fitted, None
    run = train_program(setup.problem, polish_config(cfg)) if program is None else program
    maps, loss = run(fitted.maps, jax.random.fold_in(key, 4))
    loss = float(loss)
    try:
        if not np.isfinite(loss):
            raise InputError(f"{name}: polish diverged")
        model, t_learned = rescaled(setup.make_model(maps, 2 * np.pi / setup.cycle.period, {}), name)
    except InputError:
        return fitted, PolishRecord(cfg.polish_steps, before, None, None, False)
    cand = checked(Fitted(model, maps, loss, t_learned), setup.problem, cfg, jax.random.fold_in(key, 1))
    after = shape_error(cand.model, cand.learned)
    keep = cand.check.passes() and after < before
    record = PolishRecord(cfg.polish_steps, before, after, cand.check._asdict(), bool(keep))
    return (cand if keep else fitted), record
