"""One unit of a CPG network: a learned CPG, and the tables that give it a phase and a speed limit.

The network never changes a unit's field, only its speed: the unit's state x (normalised,
x = (q - center) / scale, as in :mod:`cpgjax.cpg`) moves by

    dx/dt = s * g(x),    g(x) = omega * f2(f1(x) + D_B(f1(x)) dt_base)    (the CPG's own field)

with a scalar s > 0. A positive time rescaling of an autonomous field keeps its orbits, so the
unit's cycle, shape and basin are its own whatever the network does; coupling, modulation and
feedback act on time alone.

Phase. theta(x) = Phi(turn * atan2(p_1, p_0)) with p = f1(x): the angle of the forward map's
image in B's plane, through a table Phi built from M time-uniform samples of the learned cycle.
On the cycle theta advances exactly at Omega = 2 pi / T* (the learned period), whatever the
base (Hopf's angle is time-uniform, Van der Pol's is not) and whatever f1 and f2 miss of each
other; off the cycle it is f1's angle, the base's own idea of where the state is. That needs
f1's image of the cycle to wind once round B's origin with its angle always increasing; where it
backtracks (a 3-D cycle whose image in B's plane is not star-shaped, say) no such table exists
and the unit's phase is its nearest point's on the learned cycle instead (``angle`` is then
empty: a static shape, so the choice costs nothing under jit), exact on the cycle too.

Speed limit. ``peak`` [D] and ``peak_norm`` are the largest |g_k| per coordinate and the largest
|scale * g| (demo units) on the cycle. The network caps s so that no coordinate and no unit output
moves faster than on its steady cycle (:func:`speed_cap`): no output step is then larger than
the steady cycle's largest.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import orbit
from cpgjax.cpg import CPGParams, base_step
from cpgjax.errors import InputError
from cpgjax.maps import mlp

TABLE = 512  # cycle samples behind the phase table: interpolation error ~ (2 pi / TABLE)^2 / 8 of a sample's phase


class Unit(NamedTuple):
    cpg: CPGParams  # the learned CPG as fitted (its center, scale and omega untouched)
    angle: jax.Array  # [M + 1] turn * (f1 angle) at the cycle's M samples, unwrapped, increasing, last = first + 2 pi;
    #                   [0] where that angle backtracks: the phase is then the nearest cycle point's
    turn: jax.Array  # [] +1 where B's plane turns counter-clockwise along the cycle (Hopf), -1 clockwise (Van der Pol)
    natural: jax.Array  # [] Omega = 2 pi / T*: the learned cycle's angular frequency, rad/s
    peak: jax.Array  # [D] largest |g_k| on the cycle, normalised units/s
    peak_norm: jax.Array  # [] largest |scale * g| on the cycle, demo units/s
    cycle: jax.Array  # [M, D] the learned cycle, normalised, time-uniform from the unit's phase 0


def dim(unit: Unit) -> int:
    return int(unit.cpg.center.shape[0])


def _field(p: CPGParams, x):
    """(g(x), f1(x)): the CPG's field and the forward map's image, from one f1 evaluation."""
    b = mlp.apply(p.forward, x)
    return p.omega * mlp.apply(p.backward, base_step(p, b)), b


def phase_of_angle(unit: Unit, a):
    """Phi: a base-plane angle (turn applied) -> the unit's time-uniform phase in [0, 2 pi)."""
    a0 = unit.angle[0]
    a = a0 + jnp.mod(a - a0, 2 * jnp.pi)
    grid = jnp.linspace(0.0, 2 * jnp.pi, unit.angle.shape[0], dtype=unit.angle.dtype)
    return jnp.mod(jnp.interp(a, unit.angle, grid), 2 * jnp.pi)


def nearest_phase(unit: Unit, x):
    """The phase of the learned cycle's point nearest x (linear along the nearest of its M segments)."""
    a = unit.cycle
    ab = jnp.roll(a, -1, axis=0) - a
    t = jnp.clip(jnp.sum((x[None] - a) * ab, axis=1) / jnp.maximum(jnp.sum(ab * ab, axis=1), 1e-30), 0.0, 1.0)
    r = x[None] - a - t[:, None] * ab
    i = jnp.argmin(jnp.sum(r * r, axis=1))
    return jnp.mod(2 * jnp.pi * (i + t[i]) / a.shape[0], 2 * jnp.pi)


def field_and_phase(unit: Unit, x):
    """(g(x) [D], theta(x) []): the CPG's field and the unit's phase, from one f1 evaluation."""
    g, b = _field(unit.cpg, x)
    if unit.angle.shape[0] == 0:  # static: the nearest-point phase (see the module docstring)
        return g, nearest_phase(unit, x)
    return g, phase_of_angle(unit, unit.turn * jnp.arctan2(b[1], b[0]))


def phase(unit: Unit, x):
    """theta(x) in [0, 2 pi): the unit's phase (exactly time-uniform on its learned cycle)."""
    return field_and_phase(unit, x)[1]


def speed_cap(unit: Unit, g):
    """The largest s for which s * g(x) is no faster, per coordinate and as a whole output, than the steady cycle."""
    tiny = jnp.asarray(1e-30, g.dtype)
    per = jnp.min(unit.peak / jnp.maximum(jnp.abs(g), tiny))
    whole = unit.peak_norm / jnp.maximum(jnp.linalg.norm(unit.cpg.scale * g), tiny)
    return jnp.minimum(per, whole)


def on_cycle(unit: Unit, theta):
    """The cycle's state (normalised) at phase theta (rad), linear between the table's samples."""
    m = unit.cycle.shape[0]
    u = jnp.mod(theta, 2 * jnp.pi) / (2 * jnp.pi) * m
    i = jnp.floor(u).astype(jnp.int32) % m
    f = u - jnp.floor(u)
    return (1 - f) * unit.cycle[i] + f * unit.cycle[(i + 1) % m]


def _wrap(a):
    return a - 2 * np.pi * np.round(a / (2 * np.pi))


def _angle_table(b: np.ndarray):
    """(table [M + 1], turn) of f1's angle along the cycle, or None where it does not wind once, increasing."""
    a = np.unwrap(np.arctan2(b[:, 1], b[:, 0]))
    turns = (a[-1] + _wrap(a[0] - a[-1]) - a[0]) / (2 * np.pi)  # whole turns of f1's image around B's origin
    turn = 1.0 if turns > 0 else -1.0
    a = turn * a
    table = np.concatenate([a, [a[-1] + _wrap(a[0] - a[-1])]])
    if round(abs(turns)) != 1 or not np.all(np.diff(table) > 0):
        return None
    return table, turn


def make_unit(model, name: str = "unit", n: int = TABLE, phase: str = "auto") -> Unit:
    """A network unit from a fitted model: its learned cycle (``cpgjax.orbit.learned_cycle``) and the tables above.

    ``phase``: "angle" (f1's angle; refused in one line where it backtracks), "nearest" (the nearest cycle
    point's) or "auto" (the angle where it can, else the nearest point)."""
    if phase not in ("auto", "angle", "nearest"):
        raise InputError(f"unknown phase method {phase!r}; use auto, angle or nearest")
    p = orbit.as_f32(model.params)
    lc = orbit.learned_cycle(model, n)
    pts = (lc.points - np.asarray(p.center, np.float64)) / np.asarray(p.scale, np.float64)
    if np.ptp(pts, axis=0).max() < 1e-3:
        raise InputError(f"{name}: its learned cycle has shrunk to a point (the fit failed), so the unit has no rhythm "
                         "to couple; refit it (a model that passes `cpgjax check`)")
    g, b = (np.asarray(v, np.float64) for v in jax.vmap(lambda x: _field(p, x))(jnp.asarray(pts, jnp.float32)))
    table = None if phase == "nearest" else _angle_table(b)
    if table is None and phase == "angle":
        raise InputError(f"{name}: its forward map does not carry the learned cycle once around the base oscillator's "
                         "centre with a steadily turning angle; use phase='nearest' (or 'auto')")
    angle, turn = table if table is not None else (np.zeros(0), 1.0)
    scale = np.asarray(p.scale, np.float64)
    return Unit(cpg=p, angle=jnp.asarray(angle, jnp.float32), turn=jnp.float32(turn),
                natural=jnp.float32(2 * np.pi / lc.period), peak=jnp.asarray(np.abs(g).max(0), jnp.float32),
                peak_norm=jnp.float32(np.linalg.norm(g * scale, axis=1).max()), cycle=jnp.asarray(pts, jnp.float32))
