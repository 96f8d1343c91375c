"""The learned limit cycle the sweeps measure convergence to, memoised per model.

The sweep measures convergence to the cycle the CPG actually has (its learned
limit cycle, ``cpgjax.orbit.learned_cycle``), not to the demonstration: a
well-fitted model has both close, but only the learned one is an attractor the
rollout can reach. A model is swept many times (the report's basin and
recovery sweeps, a plot after them), so its learned cycle (points and period,
one returned value) is kept for the last few model objects.
"""
from __future__ import annotations

from collections import OrderedDict

from cpgjax import cpg
from cpgjax.orbit import LearnedCycle, learned_cycle as _learned_cycle

_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()


def learned_cycle(model, n: int = 512, *, periods: int = 6, field=None, params=None) -> LearnedCycle:
    """``cpgjax.orbit.learned_cycle`` (points [n, D], period T*), memoised per model object."""
    key = (id(model), int(n), int(periods), cpg.vector_field if field is None else field,
           id(model.params if params is None or params is model.params else params))
    hit = _CACHE.get(key)
    # The cache holds the model itself, so its id cannot be reused while the entry lives.
    if hit is not None and hit[0] is model:
        _CACHE.move_to_end(key)
        return hit[1]
    lc = _learned_cycle(model, n, periods=periods, field=field, params=params)
    _CACHE[key] = (model, lc, params)  # params kept alive too, so id(params) stays unique
    while len(_CACHE) > 8:
        _CACHE.popitem(last=False)
    return lc


def reference_cycle(model, n: int = 512, **kw):
    """The learned limit cycle [n, D], time-uniform, row 0 nearest the demo's phase 0 (memoised)."""
    return learned_cycle(model, n, **kw).points


def learned_period(model, n: int = 512, **kw) -> float:
    """T*: the learned cycle's period (s), the return time found with ``reference_cycle`` (memoised)."""
    return learned_cycle(model, n, **kw).period
