"""Fit a CPG to a demonstration: margin-augmented data (seed IV.B-C) and maps.

    res = fit.fit(demo, rate, config=fit.default_config(width=32), seed=0)
    res.model.meta["info"]          # settings, loss, check, refinement, retries
    fit.check_warning(res.model.meta["info"], "demo.csv")

The stages, one module each (``pipeline.fit_cycle`` calls them in this order):

- ``config``: FitConfig and ``default_config(**overrides)``;
- ``tube``: normalisation, the band tables and the margin-augmented batches (the tube flow);
- ``training``: f1 and f2 trained jointly in one jit-compiled loop, f2 fed f1's output stepped by
  the base oscillator, exactly as the CPG evaluates it;
- ``build``: the Model from the maps, and its time scaling (the learned period made the demo's);
- ``acceptance``: the acceptance check: the report's recovery sweep on displaced starts and the gap
  between the learned cycle and the demo's (CHECK_GAP);
- ``refinement``: closed-loop refinement where the check fails (Adam through RK4 rollouts from
  displaced starts), kept only where it does better by the check;
- ``polish``: a fit that passes its check but whose cycle is over ``polish_above`` off the demo's
  trains on, against the tube moved by the learned cycle's offset (iterative learning control),
  kept only where it still passes and comes closer;
- ``pipeline``: prepare, train, check, train again from other initial maps where the check fails
  (``retries``), once more fine where every training has lost the shape (D > 2, ``fine_retried``:
  f1's first layer at many scales, a stiffer tube flow), refine the plain trainings (the better
  first) where every one still fails, polish, and the fit's record (FitInfo, the model file's
  meta["info"]);
- ``ahead``: the background thread compiling the period's rollout and the check's sweep while
  the maps train.
"""
from cpgjax.fit.acceptance import CHECK_GAP, CheckRecord, check_warning, cycle_gap, recovery_check, shape_error
from cpgjax.fit.ahead import CompileAhead
from cpgjax.fit.build import Fitted, model_builder, rescaled
from cpgjax.fit.config import FitConfig, default_config
from cpgjax.fit.pipeline import FitInfo, FitResult, fit, fit_cycle
from cpgjax.fit.polish import PolishRecord, learned_offset, moved
from cpgjax.fit.refinement import (REFINE_ABORT, REFINE_ATTEMPTS, REFINE_GAP_ANCHOR, REFINE_MAX_NRMSE, REFINE_MEDIAN,
                                   REFINE_SHORT_FROM, REFINE_VERTICES, RefineRecord, closed_loop_loss, refine,
                                   refine_lengths, refine_lr, refine_program)
from cpgjax.fit.training import batch_velocity, train, train_program, tube_loss
from cpgjax.fit.tube import Problem, Tables, build_problem, build_tables, displaced, normalisation, sample

__all__ = ["fit", "fit_cycle", "FitConfig", "default_config", "FitResult", "FitInfo", "CheckRecord", "RefineRecord",
           "check_warning", "normalisation", "cycle_gap", "CHECK_GAP"]
