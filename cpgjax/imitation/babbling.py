"""Hand-eye coordination by motor babbling (seed, Section III, Table I), run
on a batch of MJX puppets at once, and the inverse model it trains.

Per puppet (Table I):
1. start from a random servo configuration (and let it settle);
2. the first temporary goal lies ``goal_step`` px from the marker toward the
   nearest point of the desired visual path;
3. try a small bounded random servo move and let the swing settle
   (``settle_frames`` camera frames);
4. keep the move if the marker got closer to the goal, else try another;
5. once the marker is within ``close_enough`` px of the goal, the goal moves
   on: first straight to the path, then along it, one ``goal_step`` at a time;
6. stop when the last goal (back at the path's entry point, one full lap
   later) is met.
Two guards keep a trail from sticking. A reading taken while the arm still
swung can be luckily close to the goal; no later, settled reading beats it.
So after ``relook`` trials with no goal met, one trial holds the kept
command, its reading replaces the kept one, and the move size is reset. And a
straight approach from the start to the path may cross poses the strings
cannot reach: after ``replan`` trials with no approach goal met, the puppet
takes one random move of up to ``kick`` per servo (kept whatever it shows) and
approaches the then-nearest path point from there.
Every (servo command, marker) pair tried is logged; the pairs within
``interesting`` px of their temporary goal train the inverse MLP
(marker pixel -> servo commands).

Non-uniqueness (several servo settings give one picture). On a string puppet
it comes from slack strings: while a string is slack, reeling it in or out
changes nothing the camera sees. Babbling here picks the *taut branch*: every
proposed move carries a small reel-in drift (``reel_bias``), and a move that
leaves the picture unchanged (within ``neutral`` px) is kept. A slack string
is therefore reeled in until it just starts to pull; a taut string only moves
when that brings the marker closer. With both strings taut the picture fixes
the arm (the elbow bends one way only), so along the path the servo settings
are one continuous function of the marker position, which is what the MLP
learns. Continuity does the rest: moves are small and each starts from the
last kept setting, so the trail never jumps between settings.
The training pairs keep to that branch: a kept setting that the next kept move
replaced without changing the picture (within ``neutral`` px: a slack string
being reeled in) is left out, and so are the pairs logged on the way to the
path (its entry point comes back as the lap's last goal). Without these rules
one trail in 32 taught the MLP a 60 mm average of slack and taut settings at
its entry point (reprojection 3.2 % of the path's size; 1.45 % with them).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cpgjax.errors import InputError
from cpgjax.maps import mlp
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


class BabbleConfig(NamedTuple):
    batch: int = 16  # puppets babbling in parallel (one random start each)
    trials: int = 1000  # trial budget per puppet (64/64 random starts finished the demo heart within it)
    settle_frames: int = 10  # camera frames each trial holds its command (0.5 s)
    start_trials: int = 6  # trials spent reeling to the random start and settling (3 s)
    goal_step: float = 4.0  # px between temporary goals
    close_enough: float = 1.5  # px: a temporary goal is met
    interesting: float = 3.0  # px: logged pairs this near their goal train the MLP
    gain: float = 1e-3  # m of string per px of goal distance: move size
    move_min: float = 2e-4  # m, bounds on the move size
    move_max: float = 0.01
    reel_bias: float = 0.3  # reel-in drift of each move, in units of its size
    neutral: float = 0.05  # px: a move that changes the picture less is kept
    grow: float = 1.3  # move size factor after a kept move ...
    shrink: float = 0.85  # ... and after a rejected one (bounded to 0.1..3)
    pixel_noise: float = 0.0  # px std added to each marker reading (detector noise)
    relook: int = 12  # trials without meeting a goal before the puppet looks again at where it is
    replan: int = 48  # trials without meeting an approach goal before the approach restarts nearby
    kick: float = 0.03  # m, bound on the random servo move that restarts a stalled approach


def default_config() -> BabbleConfig:
    return BabbleConfig()


class BabbleLog(NamedTuple):
    """Every trial of every puppet. B puppets, N = start_trials + trials."""

    command: np.ndarray  # [B, N, k] active servo commands tried, m
    marker: np.ndarray  # [B, N, 2] marker pixel after settling
    goal: np.ndarray  # [B, N, 2] temporary goal while the trial ran
    goal_index: np.ndarray  # [B, N] int, goals met before this trial
    accepted: np.ndarray  # [B, N] bool, move kept
    active: np.ndarray  # [B, N] bool, a babbling trial (not start, not after done)
    done: np.ndarray  # [B] bool, last goal met within the budget
    trials_used: np.ndarray  # [B] int, babbling trials until done
    start_marker: np.ndarray  # [B, 2]
    n_approach: np.ndarray  # [B] int, goals on the way to the path
    entry: np.ndarray  # [B] int, path index where the trail joins the path
    path: np.ndarray  # [P, 2] the desired path resampled at goal_step
    config: BabbleConfig


def resample_closed(path, spacing: float) -> np.ndarray:
    """Points every ~``spacing`` px of arc length along a closed path [M, 2]
    (the last point connects to the first)."""
    p = np.asarray(path, np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise InputError(f"visual path has shape {p.shape}: give [M >= 3, 2] pixel points of a closed path")
    if not np.all(np.isfinite(p)):
        raise InputError("visual path contains NaN or inf (marker not found?): drop or fill those frames first")
    closed = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 2 * spacing:
        raise InputError(f"visual path is {s[-1]:.1f} px long, too short for goals every {spacing} px: give a larger path")
    n = int(np.ceil(s[-1] / spacing))
    t = np.linspace(0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def path_size(path) -> float:
    """A path's size: the longer side of its bounding box, px."""
    p = np.asarray(path)
    return float(np.max(p.max(0) - p.min(0)))


class Trail(NamedTuple):
    """One trail's babbling between trials (Table I's state; the MJX scan's carry beside the physics)."""

    cmd: jax.Array  # [k] the kept servo command
    mk: jax.Array  # [2] the marker where the kept command put it
    j: jax.Array  # goals met
    n_app: jax.Array  # goals on the way to the path
    entry: jax.Array  # path index where the approach joins the path
    m0: jax.Array  # [2] where the approach started
    done: jax.Array  # the last goal met
    used: jax.Array  # babbling trials so far
    sigma: jax.Array  # move size factor
    last: jax.Array  # [k] the last kept move (zeros: none)
    stall: jax.Array  # trials since a goal was met


class Plan(NamedTuple):
    """What one trial tries (``propose``), and what ``judge`` needs to know of why."""

    tried: jax.Array  # [k] the command held this trial
    prop: jax.Array  # [k] the proposed move's command (kept if the trial is judged a success)
    goal: jax.Array  # [2] the temporary goal while the trial runs
    d_old: jax.Array  # the kept marker's distance to that goal, px
    starting: jax.Array  # a start trial (the random configuration is held)
    babbling: jax.Array  # a babbling trial (not start, not after done)
    relook: jax.Array  # a stalled trail looks again at its kept command
    replan: jax.Array  # a stalled approach restarts from a random kick


def start_trail(c0) -> Trail:
    """The trail before its first trial: the random start ``c0`` [k] kept, no goal yet."""
    k = c0.shape[0]
    return Trail(jnp.asarray(c0, jnp.float32), jnp.zeros(2), jnp.int32(0), jnp.int32(0), jnp.int32(0), jnp.zeros(2),
                 jnp.bool_(False), jnp.int32(0), jnp.float32(1.0), jnp.zeros((k,), jnp.float32), jnp.int32(0))


def trial_keys(key):
    """(move, pick, noise) keys of one trial's key."""
    return jax.random.split(key, 3)


def _hold(env: menv.Env, state, target, frames: int):
    """The physics after ``frames`` camera frames with the servo targets held."""
    return jax.lax.scan(lambda s, _: (env.step(s, target), None), state, None, length=frames)[0]


def _goal(path, j, m0, entry, n_app):
    """Temporary goal j: the approach's steps from m0 straight to the path's entry point, then the path's
    points from there on, one lap."""
    n_path = path.shape[0]
    on_path = path[(entry + j - n_app + 1) % n_path]
    frac = (j + 1.0) / jnp.maximum(n_app, 1)
    approach = m0 + frac * (path[entry] - m0)
    return jnp.where(j < n_app, approach, on_path)


def _move(config: BabbleConfig, k_move, k_pick, size, last, replan):
    """A trial's servo move [k] of ``size``: random, or the last kept move rescaled, or a kick on a replan."""
    k = last.shape[0]
    # Each servo joins a move with probability 1/2 (at least one does),
    # so a slack string can be reeled in alone, with no visible change.
    pick = jax.random.bernoulli(k_pick, 0.5, (k,))
    pick = pick.at[jax.random.randint(k_pick, (), 0, k)].set(True)
    move = size * pick * (jax.random.uniform(k_move, (k,), jnp.float32, -1.0, 1.0) + config.reel_bias)
    # A move that just worked is tried again (rescaled): consecutive
    # goals along the path lie in much the same direction.
    norm = jnp.linalg.norm(last)
    move = jnp.where(norm > 0, last * (size / jnp.maximum(norm, 1e-9)), move)
    return jnp.where(replan, config.kick * jax.random.uniform(k_move, (k,), jnp.float32, -1.0, 1.0), move)


def propose(config: BabbleConfig, path, c0, low, high, t: Trail, i, key) -> Plan:
    """Table I, step 3: the command trial ``i`` holds (its ``key``: ``trial_keys``). The first
    ``start_trials`` hold the random start ``c0``; a finished or relooking trail holds its kept
    command; else a small bounded random move from it (``_move``), clipped to [low, high]."""
    starting = i < config.start_trials
    babbling = (~starting) & (~t.done)
    # Stalled: look again at the kept command (no move) every `relook` trials.
    relook = babbling & (t.stall > 0) & (t.stall % config.relook == 0)
    # Stalled on the way to the path: restart the approach from a random move nearby.
    replan = babbling & (t.j < t.n_app) & (t.stall >= config.replan)
    relook = relook & ~replan
    goal = _goal(path, t.j, t.m0, t.entry, t.n_app)
    d_old = jnp.linalg.norm(t.mk - goal)
    k_move, k_pick, _ = trial_keys(key)
    size = jnp.clip(t.sigma * config.gain * d_old, config.move_min, config.move_max)
    prop = jnp.clip(t.cmd + _move(config, k_move, k_pick, size, t.last, replan), low, high)
    tried = jnp.where(starting, c0, jnp.where(t.done | relook, t.cmd, prop))
    return Plan(tried, prop, goal, d_old, starting, babbling, relook, replan)


def judge(config: BabbleConfig, path, c0, t: Trail, plan: Plan, i, seen):
    """Table I, steps 4-6: the marker ``seen`` [2] after the plan's command settled. Keep the move
    if the marker got closer to the goal, move the goal on once it is met, finish after the last.
    Returns (the trail after the trial, its log row: tried, seen, goal, goals met before, kept, babbling)."""
    # The last start trial fixes the first goal from the settled marker.
    init = i == config.start_trials - 1
    restart = init | plan.replan
    dists = jnp.linalg.norm(path - seen, axis=1)
    entry_new = jnp.argmin(dists)
    n_app_new = jnp.ceil(dists[entry_new] / config.goal_step).astype(jnp.int32)
    moving = plan.babbling & (~plan.relook)
    keep = moving & ((jnp.linalg.norm(seen - plan.goal) < plan.d_old) | (jnp.linalg.norm(seen - t.mk) < config.neutral)
                     | plan.replan)
    mk = jnp.where(init | keep | plan.relook, seen, t.mk)
    m0 = jnp.where(restart, seen, t.m0)
    entry = jnp.where(restart, entry_new, t.entry)
    n_app = jnp.where(restart, n_app_new, t.n_app)
    j = jnp.where(plan.replan, 0, t.j)
    met = plan.babbling & (jnp.linalg.norm(mk - _goal(path, j, m0, entry, n_app)) < config.close_enough)
    j = j + met.astype(jnp.int32)
    resized = jnp.clip(t.sigma * jnp.where(keep, config.grow, config.shrink), 0.1, 3.0)
    after = Trail(jnp.where(init, c0, jnp.where(keep, plan.prop, t.cmd)), mk, j, n_app, entry, m0,
                  done=t.done | (j >= n_app + path.shape[0]), used=t.used + plan.babbling.astype(jnp.int32),
                  sigma=jnp.where(plan.relook, 1.0, jnp.where(moving, resized, t.sigma)),
                  last=jnp.where(keep & ~plan.replan, plan.prop - t.cmd, jnp.zeros_like(t.last)),
                  stall=jnp.where(met | plan.replan | ~plan.babbling, 0, t.stall + 1))
    return after, (plan.tried, seen, plan.goal, j - met.astype(jnp.int32), keep | plan.relook, plan.babbling)


def _trial(env: menv.Env, config: BabbleConfig, path, c0, low, high, carry, x):
    """One trial of one simulated puppet: ``propose``, hold the command ``settle_frames`` frames, ``judge``
    what the camera sees (plus ``pixel_noise``). Returns (the (physics, trail) after it, its log row)."""
    state, t = carry
    i, key = x
    plan = propose(config, path, c0, low, high, t, i, key)
    state = _hold(env, state, env.commands(plan.tried), config.settle_frames)
    seen = env.observe(state) + config.pixel_noise * jax.random.normal(trial_keys(key)[2], (2,))
    t, row = judge(config, path, c0, t, plan, i, seen)
    return (state, t), row


def _babbler(env: menv.Env, config: BabbleConfig):
    """The jit-compiled batch babbler for one env/config: (keys [B], path [P, 2]) -> the log and the trails' ends."""
    m = env.mj_model
    k = len(env.config.active)
    low = jnp.asarray(env.config.low, jnp.float32)
    high = jnp.asarray(env.config.high, jnp.float32)
    # The start is the same for every puppet (hanging, strings reeled out);
    # building it once keeps mjx.forward out of the compiled graph.
    d0 = mujoco.MjData(m)
    mujoco.mj_forward(m, d0)
    data0 = env.put_data(d0)
    n_total = config.start_trials + config.trials

    def one(key, path):
        k_start, k_loop = jax.random.split(key)
        c0 = jax.random.uniform(k_start, (k,), jnp.float32, low, high)
        s0 = menv.State(data0, jnp.zeros((m.nu,), jnp.float32))
        xs = (jnp.arange(n_total), jax.random.split(k_loop, n_total))
        (_, t), log = jax.lax.scan(functools.partial(_trial, env, config, path, c0, low, high), (s0, start_trail(c0)), xs)
        return log, t.done, t.used, t.m0, t.n_app, t.entry

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


_COMPILED: dict = {}


def babble(key, env: menv.Env, visual_path, config: BabbleConfig | None = None) -> BabbleLog:
    """Babble ``config.batch`` puppets from random starts along a closed visual
    path [M, 2] (pixels). Returns the full log as numpy arrays."""
    config = default_config() if config is None else config
    if config.batch < 1 or config.trials < 1 or config.settle_frames < 1 or config.start_trials < 1:
        raise InputError("babbling batch, trials, settle_frames and start_trials must all be at least 1")
    if not 0 < config.close_enough <= config.goal_step:
        raise InputError(f"close_enough {config.close_enough} px must be positive and at most goal_step {config.goal_step} px")
    path = resample_closed(visual_path, config.goal_step)
    w, h = puppet.camera_size(env.mj_model)
    if path.min() < 0 or path[:, 0].max() > w - 1 or path[:, 1].max() > h - 1:
        raise InputError(f"visual path leaves the {w}x{h} image: give pixel coordinates inside it")
    cache_key = (id(env), config, len(path))
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = _babbler(env, config)
    keys = jax.random.split(key, config.batch)
    with jax.enable_x64(False):
        log, done, used, m0, n_app, entry = _COMPILED[cache_key](keys, jnp.asarray(path, jnp.float32))
    command, marker, goal, gidx, keep, active = (np.asarray(a) for a in log)
    return BabbleLog(command, marker, goal, gidx, keep, active, np.asarray(done), np.asarray(used), np.asarray(m0), np.asarray(n_app), np.asarray(entry), path, config)


def interesting(log: BabbleLog, puppet_index: int | None = None, sweep_only: bool = True):
    """(marker [n, 2], command [n, k]) pairs logged within ``interesting`` px
    of their temporary goal; ``sweep_only`` keeps those of the path goals (the
    entry point comes back as the lap's last goal). A kept pair that the next
    kept move superseded without changing the picture (a slack string reeled
    in, within ``neutral`` px) is left out: its command is the slack branch.
    ``puppet_index`` None pools every puppet."""
    near = log.active & (np.linalg.norm(log.marker - log.goal, axis=-1) < log.config.interesting)
    if sweep_only:
        near &= log.goal_index >= log.n_approach[:, None]
    near &= ~_slack_superseded(log)
    if puppet_index is not None:
        mask = np.zeros_like(near)
        mask[puppet_index] = near[puppet_index]
        near = mask
    return log.marker[near], log.command[near]


def _slack_superseded(log: BabbleLog) -> np.ndarray:
    """[B, T] True on the trials whose setting a later kept move replaced
    while the marker stayed within ``neutral`` px of where it was."""
    acc = log.accepted & log.active
    t = np.arange(acc.shape[1])
    last = np.maximum.accumulate(np.where(acc, t, -1), axis=1)  # latest kept trial up to t
    prev = np.concatenate([np.full((acc.shape[0], 1), -1), last[:, :-1]], axis=1)  # ... before t
    rows = np.arange(acc.shape[0])[:, None]
    p = np.maximum(prev, 0)
    still = np.linalg.norm(log.marker - log.marker[rows, p], axis=-1) < log.config.neutral
    moved = np.any(log.command != log.command[rows, p], axis=-1)
    hit = acc & (prev >= 0) & still & moved
    out = np.zeros_like(acc)
    b, tt = np.nonzero(hit)
    out[b, p[b, tt]] = True
    return out


class InverseModel(NamedTuple):
    """Standardised MLP: command = y_mean + y_std * mlp(params, (uv - x_mean) / x_std)."""

    params: dict
    x_mean: np.ndarray  # (2,) px
    x_std: np.ndarray
    y_mean: np.ndarray  # (k,) m
    y_std: np.ndarray


def fit_inverse(log_or_pairs, key=None, *, puppet_index: int | None = 0, width: int = 32, steps: int = 3000, lr: float = 3e-3) -> InverseModel:
    """Train the inverse model (visual position -> servo commands) on the
    interesting pairs of one puppet's trail (or on given (marker, command))."""
    if isinstance(log_or_pairs, BabbleLog):
        x, y = interesting(log_or_pairs, puppet_index)
    else:
        x, y = (np.asarray(a, np.float64) for a in log_or_pairs)
    if len(x) < 8:
        raise InputError(f"only {len(x)} interesting babbling pairs: babble longer or loosen 'interesting'")
    key = jax.random.PRNGKey(0) if key is None else key
    xm, xs = x.mean(0), x.std(0) + 1e-6
    ym, ys = y.mean(0), y.std(0) + 1e-6
    with jax.enable_x64(False):
        params, _ = mlp.fit_regression(key, (x - xm) / xs, (y - ym) / ys, width=width, steps=steps, lr=lr)
    return InverseModel(mlp.to_numpy(params), xm, xs, ym, ys)


def predict(inv: InverseModel, uv) -> np.ndarray:
    """Servo commands for marker pixels [..., 2]."""
    x = (np.asarray(uv, np.float64) - inv.x_mean) / inv.x_std
    with jax.enable_x64(False):
        y = np.asarray(mlp.apply(inv.params, jnp.asarray(x, jnp.float32)), np.float64)
    return inv.y_mean + inv.y_std * y


def reprojection(env: menv.Env, inv: InverseModel, path, settle_frames: int = 10) -> np.ndarray:
    """Predicted servos -> simulated marker, point by point along ``path``
    [P, 2] in plain MuJoCo (each command held ``settle_frames`` frames, as
    in babbling). Returns the marker pixels reached [P, 2]."""
    path = np.asarray(path, np.float64)
    lo, hi = np.asarray(env.config.low), np.asarray(env.config.high)
    cmds = np.clip(predict(inv, path), lo, hi)
    full = np.tile(np.asarray(env.commands(jnp.asarray(cmds[0]))), (len(path), 1))
    full[:, list(env.config.active)] = cmds
    d = menv.mj_reset_to(env, full[0])
    out = np.empty_like(path)
    for i, c in enumerate(full):
        uv = menv.mj_replay(env, d, np.tile(c, (settle_frames, 1)))
        out[i] = uv[-1]
    return out
