"""Behaviour switching: one learned cycle to another in the same joint space, said safe or not beforehand.

A switch hands a unit's state to another CPG. It is safe when the old cycle lies in the new
one's basin: :func:`switch_report` rolls starts on the old learned cycle out under the new CPG
(:func:`cpgjax.basin.sweep`, RK4) and says how many reach the new cycle and how fast. The switch
itself (:func:`switch`) keeps the output where it is (the new unit's state is the old output in
the new unit's coordinates) and the network's speed cap holds the unit to the new cycle's
peak speed on the way, so the move is continuous and no faster than the new steady cycle.
"""
from __future__ import annotations

import numpy as np

from cpgjax import basin
from cpgjax import cycle as cyc
from cpgjax.errors import InputError
from cpgjax.network import dynamics as dyn
from cpgjax.network import units as un
from cpgjax.network.build import Network


def switch_report(old, new, n: int = 128, periods: float = 5.0, tol: float = 0.01) -> dict:
    """JSON-able: can a unit on ``old``'s learned cycle switch to ``new`` (two fitted models, same joints)?

    ``safe``: every one of n starts on the old cycle converged (within ``tol`` of the new cycle's
    size for the sweep's last half period) within ``periods`` new periods."""
    if old.dim != new.dim:
        raise InputError(f"cannot switch a {old.dim}-D behaviour to a {new.dim}-D one: the joints must be the same")
    pts = basin.learned_cycle(old).points
    starts = pts[np.linspace(0, len(pts), n, endpoint=False).astype(int)]
    res = basin.sweep(new, starts, duration=periods * new.period, tol=tol, method="rk4")
    conv = np.asarray(res.converged, bool)
    t = np.asarray(res.time_to_converge, np.float64)[conv] / new.period
    new_pts = basin.learned_cycle(new).points
    return {
        "safe": bool(conv.all()),
        "starts": int(n),
        "converged_fraction": float(conv.mean()),
        "recovery_median_periods": float(np.median(t)) if t.size else None,
        "recovery_worst_periods": float(t.max()) if t.size else None,
        "distance_old_to_new": float(cyc.polyline_distance(pts, new_pts).max() / cyc.size(new_pts)),
        "tol": tol,
    }


def switch(net: Network, state: dyn.NetState, unit: int, model, name: str | None = None):
    """(network, state) with unit ``unit`` running ``model`` from where its output is now (no jump)."""
    if not 0 <= unit < net.n:
        raise InputError(f"unit {unit} is not in the network of {net.n} units")
    if model.dim != net.dims[unit]:
        raise InputError(f"unit {unit} has {net.dims[unit]} joints, the new behaviour {model.dim}")
    q = dyn.output(net.params, state)
    units = list(net.params.units)
    units[unit] = un.make_unit(model, name or net.names[unit])
    params = net.params._replace(units=tuple(units))
    models = list(net.models)
    models[unit] = model
    names = list(net.names)
    names[unit] = name or names[unit]
    return Network(params, tuple(models), tuple(names)), state._replace(x=dyn.to_state_x(params, state, q))
