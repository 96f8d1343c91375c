"""Table I on one live trail: ``babbling.propose`` gives the command a trial
holds, the servos and the camera give the settled marker, ``babbling.judge``
gives the trail after it. The same two functions run the MJX batch, so the live
rule is the simulated one.

Trial i's randomness is ``fold_in(loop_key, i)``, and the random start comes
from the seed alone: a trail is a pure function of its seed and the markers
seen, so ``replay`` rebuilds it from a log's records (each logged command is
checked against the one the replay proposes) and a resumed run goes on
exactly where the log ends. ``babble_log`` turns the records into a one-trail
``BabbleLog``, whose training pairs ``babbling.interesting`` picks as for a
simulated trail.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab


class Live(NamedTuple):
    """One live trail's fixed parts."""

    config: bab.BabbleConfig
    path: np.ndarray  # [P, 2] the desired path resampled at goal_step, px
    low: np.ndarray  # [k] command limits (the calibration's)
    high: np.ndarray
    c0: np.ndarray  # [k] the random start
    loop_key: jax.Array


def make(config: bab.BabbleConfig, path, low, high, seed: int) -> Live:
    k_start, k_loop = jax.random.split(jax.random.PRNGKey(seed))
    low32, high32 = jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
    with jax.enable_x64(False):
        c0 = np.asarray(jax.random.uniform(k_start, (len(low),), jnp.float32, low32, high32))
    return Live(config, np.asarray(path, np.float32), np.asarray(low, np.float32), np.asarray(high, np.float32), c0, k_loop)


@functools.partial(jax.jit, static_argnums=0)
def _propose(config, path, c0, low, high, t, i, key):
    return bab.propose(config, path, c0, low, high, t, i, jax.random.fold_in(key, i))


@functools.partial(jax.jit, static_argnums=0)
def _judge(config, path, c0, t, plan, i, seen):
    return bab.judge(config, path, c0, t, plan, i, seen)


def start(live: Live) -> bab.Trail:
    with jax.enable_x64(False):
        return bab.start_trail(jnp.asarray(live.c0))


def propose(live: Live, t: bab.Trail, i: int) -> bab.Plan:
    with jax.enable_x64(False):
        return _propose(live.config, live.path, live.c0, live.low, live.high, t, jnp.int32(i), live.loop_key)


def judge(live: Live, t: bab.Trail, plan: bab.Plan, i: int, seen):
    """(trail after, row as numpy: tried, seen, goal, goal index, kept, babbling)."""
    with jax.enable_x64(False):
        after, row = _judge(live.config, live.path, live.c0, t, plan, jnp.int32(i), jnp.asarray(seen, jnp.float32))
    return after, tuple(np.asarray(a) for a in row)


def finished(live: Live, t: bab.Trail, i: int) -> bool:
    """No more trials: the last goal met, or the budget (start + ``config.trials``) spent."""
    return bool(t.done) or i >= live.config.start_trials + live.config.trials


def replay(live: Live, records: list, name: str = "the log"):
    """(trail after the records, their rows): the trials of ``records`` (dicts with i, cmd, uv) judged again."""
    t, rows = start(live), []
    for n, r in enumerate(records):
        if r.get("i") != n:
            raise InputError(f"{name}: trial record {n + 1} has index {r.get('i')!r}, expected {n}: the log is not one run's")
        plan = propose(live, t, n)
        if not np.allclose(np.asarray(plan.tried), r["cmd"], rtol=0, atol=1e-6):
            raise InputError(f"{name}: trial {n} logged command {r['cmd']} but the babbling rule proposes "
                             f"{np.asarray(plan.tried).tolist()} there: the log was written by another version or seed")
        t, row = judge(live, t, plan, n, r["uv"])
        rows.append(row)
    return t, rows


def babble_log(live: Live, t: bab.Trail, rows: list) -> bab.BabbleLog:
    """The rows as a one-trail ``BabbleLog`` (what ``babbling.interesting`` and ``fit_inverse`` read)."""
    k = len(live.low)
    cols = [np.asarray([r[c] for r in rows]).reshape((1, len(rows)) + s) for c, s in
            enumerate(((k,), (2,), (2,), (), (), ()))] if rows else [np.zeros((1, 0) + s) for s in ((k,), (2,), (2,), (), (), ())]
    command, marker, goal, gidx, keep, active = cols
    return bab.BabbleLog(command.astype(np.float64), marker.astype(np.float64), goal.astype(np.float64), gidx.astype(np.int64),
                         keep.astype(bool), active.astype(bool), np.array([bool(t.done)]), np.array([int(t.used)]),
                         np.asarray(t.m0, np.float64)[None], np.array([int(t.n_app)]), np.array([int(t.entry)]),
                         live.path.astype(np.float64), live.config)
