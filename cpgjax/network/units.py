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
other; off the cycle it is f1's angle, the base's own idea of where the state is.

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
    angle: jax.Array  # [M + 1] turn * (f1 angle) at the cycle's M samples, unwrapped, increasing; last = first + 2 pi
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


def field_and_angle(unit: Unit, x):
    """(g(x) [D], turn * angle of f1(x) in B's plane [])."""
    g, b = _field(unit.cpg, x)
    return g, unit.turn * jnp.arctan2(b[1], b[0])


def phase_of_angle(unit: Unit, a):
    """Phi: a base-plane angle (turn applied) -> the unit's time-uniform phase in [0, 2 pi)."""
    a0 = unit.angle[0]
    a = a0 + jnp.mod(a - a0, 2 * jnp.pi)
    grid = jnp.linspace(0.0, 2 * jnp.pi, unit.angle.shape[0], dtype=unit.angle.dtype)
    return jnp.mod(jnp.interp(a, unit.angle, grid), 2 * jnp.pi)


def phase(unit: Unit, x):
    """theta(x) in [0, 2 pi): the unit's phase (exactly time-uniform on its learned cycle)."""
    return phase_of_angle(unit, field_and_angle(unit, x)[1])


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


def make_unit(model, name: str = "unit", n: int = TABLE) -> Unit:
    """A network unit from a fitted model: its learned cycle (``cpgjax.orbit.learned_cycle``) and the tables above.

    Refused in one line where f1 does not carry the learned cycle once around B's origin
    (no phase to lock), which a fit that passed its check never does.
    """
    p = orbit.as_f32(model.params)
    lc = orbit.learned_cycle(model, n)
    pts = (lc.points - np.asarray(p.center, np.float64)) / np.asarray(p.scale, np.float64)
    g, b = (np.asarray(v, np.float64) for v in jax.vmap(lambda x: _field(p, x))(jnp.asarray(pts, jnp.float32)))
    a = np.unwrap(np.arctan2(b[:, 1], b[:, 0]))
    turns = (a[-1] + _wrap(a[0] - a[-1]) - a[0]) / (2 * np.pi)  # whole turns of f1's image around B's origin
    turn = 1.0 if turns > 0 else -1.0
    a = turn * a
    table = np.concatenate([a, [a[-1] + _wrap(a[0] - a[-1])]])
    if not (round(abs(turns)) == 1 and np.all(np.diff(table) > 0)):
        raise InputError(f"{name}: its forward map does not carry the learned cycle once around the base oscillator's "
                         "centre, so the unit has no phase to couple; refit it (a model that passes `cpgjax check`)")
    scale = np.asarray(p.scale, np.float64)
    return Unit(cpg=p, angle=jnp.asarray(table, jnp.float32), turn=jnp.float32(turn),
                natural=jnp.float32(2 * np.pi / lc.period), peak=jnp.asarray(np.abs(g).max(0), jnp.float32),
                peak_norm=jnp.float32(np.linalg.norm(g * scale, axis=1).max()), cycle=jnp.asarray(pts, jnp.float32))
