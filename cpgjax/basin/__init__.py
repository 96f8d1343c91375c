"""Basins of attraction: sweep many starts, see which reach the learned cycle.

    starts = grid_starts(model, 256)                # 2-D; box_starts / tube_starts for any D
    res = sweep(model, starts)                      # chunked, sharded over local devices
    summary(res, model, in_band(model, starts))     # fractions and recovery-time quantiles
"""
from cpgjax.basin.reference import learned_cycle, learned_period, reference_cycle
from cpgjax.basin.starts import box_starts, default_box, grid_axes, grid_starts, in_band, tube_starts
from cpgjax.basin.engine import SweepResult, check_memory, default_memory, host_bytes, summary, sweep, warm_up

__all__ = ["reference_cycle", "learned_period", "learned_cycle", "grid_starts", "grid_axes", "box_starts",
           "tube_starts", "default_box", "in_band", "sweep", "warm_up", "summary", "SweepResult", "check_memory",
           "default_memory", "host_bytes"]
