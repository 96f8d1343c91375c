"""Feedback into a running network: entrainment to a signal, phase reset on events, a held limb.

Entrainment. The network's estimator (``Sense``, integrated in every step with the signal's
value) is an adaptive resonator, the frequency-locked second-order generalised integrator of
power electronics (SOGI-FLL), i.e. Righetti's adaptive-frequency oscillator with a damped
linear resonator in place of the Hopf cycle:

    v' = w (k e - q),  q' = w v,  dc' = k_dc w e,  w' = -gamma w^2 k e q / (v^2 + q^2),  e = F - v - dc

Linear, so a sinusoid at w drives (v, q) to (A cos, A sin) with no ripple and its phase
theta_F = atan2(q, v) is the signal's; a phase AFO (theta' = w - K F sin theta) turns the same
forcing into a second-harmonic phase ripple of ~K / (4 w) rad, and holding that under 5 deg leaves a
locking rate under a tenth of w, marginal for 10 periods. Every rate is in units of w, so locking
takes the same number of periods at any frequency. With ``on`` every unit runs at the estimated w
and unit i's phase is pulled to
theta_F + lead_i at ``gain_i`` (rad/s); the coupling carries the others. Defaults: k = 0.7
(the band passes the fundamental, a second harmonic at 0.32 x its amplitude), gamma = 0.2,
k_dc = 0.3 (a signal's offset is tracked, not taken for phase), gain = 0.25 w: a unit follows
theta_F within ~1 / gain and passes its second-harmonic ripple (a harmonic-rich signal's) at
gain / (2 w) = 1 / 8. When a signal starts, :func:`listen` primes the estimator with its first
sample (its offset): an offset several times the signal's swing, learned from zero, would reach the
resonator as a step and cost periods (a joint angle's offset is typically that large).

Phase reset. :func:`reset_phase` books the phase a unit should jump by as a debt the unit pays at
``reset_rate`` (rad/s per rad) by running faster or slower, within its speed limits: the
output never jumps. By default the whole network shifts (its pattern is kept).

Held limb (the seed's error feedback). :func:`hold` takes the measured joint state: where a
unit's output is more than ``threshold`` (a fraction of its cycle's size) from the measurement,
its state is moved to the point of the segment measurement-output at that distance from the
measurement. The command then waits beside the held limb, on the unit's own field (its basin),
and a release resumes from there: no jump.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax.errors import InputError
from cpgjax.network import dynamics as dyn
from cpgjax.network.dynamics import NetParams, NetState

GAIN = 0.25  # default phase pull, in units of the network's frequency (see above)


def entrain(params: NetParams, gain=None, lead=0.0, on: bool = True) -> NetParams:
    """Entrainment on (or off): ``gain`` rad/s per unit (default 0.25 w on every unit); unit i keeps
    ``lead`` + phi_0i ahead of the signal (scalar ``lead``: the pattern's unit 0 leads by it, the rest
    keep their biases to unit 0, so the pull and the coupling agree) or ``lead`` [N] as given."""
    n = len(params.units)
    w = float(np.mean(np.asarray(params.omega)))
    g = np.broadcast_to(np.asarray(GAIN * w if gain is None else gain, np.float64), (n,))
    ld = np.asarray(lead, np.float64)
    ld = ld + np.asarray(params.biases[0], np.float64) if ld.ndim == 0 else np.broadcast_to(ld, (n,))
    if not (np.all(np.isfinite(g)) and np.all(g >= 0) and np.all(np.isfinite(ld))):
        raise InputError(f"entrainment gain must be >= 0 rad/s and lead finite, got {g.tolist()} and {ld.tolist()}")
    ent = params.entrain._replace(on=jnp.float32(1.0 if on else 0.0), gain=jnp.asarray(g, jnp.float32),
                                  lead=jnp.asarray(ld, jnp.float32))
    return params._replace(entrain=ent)


def signal_phase(state: NetState):
    """theta_F: the estimator's phase of the signal's fundamental (rad); 0 at the signal's maximum."""
    return jnp.arctan2(state.sense.q, state.sense.v)


def reset_phase(params: NetParams, state: NetState, unit: int, theta, whole: bool = True) -> NetState:
    """An event (a foot contact): unit ``unit`` should be at phase ``theta`` (rad) now. The difference, the short
    way round, is booked as debt on every unit (``whole``: the pattern shifts together) or on that unit alone."""
    th = dyn.phases(params, state.x)
    jump = dyn.wrap(jnp.asarray(theta, th.dtype) - th[unit])
    mask = jnp.ones_like(th) if whole else jnp.zeros_like(th).at[unit].set(1.0)
    return state._replace(debt=state.debt + mask * jump)


def hold(params: NetParams, state: NetState, measured, threshold: float = 0.05) -> NetState:
    """The state after comparing the measured joints [sum D] (demo units) with the command: each unit whose
    command is over ``threshold`` x its cycle's size from the measurement is moved to that distance from it,
    along the segment between them (continuous in the measurement; the identity while the limb follows)."""
    q = dyn.output(params, state)
    m = jnp.asarray(measured, q.dtype)
    pieces = []
    for (a, b), size in zip(dyn.bounds(params), sizes(params, state)):
        d = q[a:b] - m[a:b]
        r = jnp.linalg.norm(d)
        lim = threshold * size
        pieces.append(m[a:b] + d * jnp.minimum(1.0, lim / jnp.maximum(r, 1e-30)))
    return state._replace(x=dyn.to_state_x(params, state, jnp.concatenate(pieces)))


def held(params: NetParams, state: NetState, measured, threshold: float = 0.05):
    """[N] bool: which units :func:`hold` would move (measurement over ``threshold`` x size from the command)."""
    q = dyn.output(params, state)
    m = jnp.asarray(measured, q.dtype)
    return jnp.stack([jnp.linalg.norm(q[a:b] - m[a:b]) > threshold * s
                      for (a, b), s in zip(dyn.bounds(params), sizes(params, state))])


def sizes(params: NetParams, state: NetState):
    """Each unit's cycle size now (bounding-box diagonal of its learned cycle, demo units, times its amplitude)."""
    out = []
    for u, a in zip(params.units, state.amplitude.value):
        pts = u.cycle * u.cpg.scale
        out.append(a * jnp.linalg.norm(jnp.max(pts, 0) - jnp.min(pts, 0)))
    return out


def hand_rollout(params: NetParams, state: NetState, hand, grip, dt, threshold: float = 0.05):
    """A servo loop with a hand, n steps: each step measures the joints (the command where the limb follows,
    ``hand`` [n, sum D] where ``grip`` [n, sum D] holds it), applies :func:`hold`, then steps. An ideal servo
    (the measurement is the last command); returns (final state, Trace of the commands, n + 1 rows)."""
    hand = jnp.asarray(hand, jnp.float32)
    grip = jnp.asarray(grip, bool)

    def body(s, inputs):
        h, g = inputs
        measured = jnp.where(g, h, dyn.output(params, s))
        s1 = dyn.step(params, hold(params, s, measured, threshold), dt)
        return s1, dyn.observe(params, s1)

    last, rows = jax.lax.scan(body, state, (hand, grip))
    first = dyn.observe(params, state)
    return last, dyn.Trace(*(jnp.concatenate([a[None], b]) for a, b in zip(first, rows)))


def listen(params: NetParams, state: NetState, first) -> NetState:
    """The estimator emptied and primed for a signal whose first sample is ``first``: its offset taken from
    that sample, its resonator at rest, its frequency the network's. Call it when a signal starts: an
    offset the resonator had to learn from zero would reach it as a step and delay the lock by periods."""
    w = jnp.mean(jnp.asarray(params.omega))
    z = jnp.zeros_like(state.sense.v)
    return state._replace(sense=dyn.Sense(v=z, q=z, dc=jnp.asarray(first, z.dtype), omega=w.astype(z.dtype)))
