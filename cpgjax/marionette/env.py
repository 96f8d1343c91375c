"""The marionette as a pure MJX environment, plus the same physics in plain
MuJoCo for rendering and comparison.

One control step is one camera frame (``control_dt``, 20 FPS by default) made
of ``substeps`` physics steps in ``lax.scan``. An action is the 8 servo
targets (m of string reeled in); each spool's setpoint follows its target at
most ``servo_speed`` m/s (a hobby servo's speed limit), and the spool's
position actuator is limited to its stall force by ``forcerange``.

    env = make()
    state = env.reset(key)                      # random start, settled
    state = env.step(state, action)             # one frame
    uv = env.observe(state)                     # exact marker pixel(s)
    jax.vmap(env.step)(states, actions)         # a batch of puppets

With ``impl="warp"`` (MuJoCo Warp's CUDA kernels; CPU too, slowly) some Data
fields stay per model (sparsity indices) and must not carry a batch axis: build
the states inside the vmapped function (``jax.vmap(env.reset)(keys)``, or start
from one unbatched ``env.put_data(d)`` closed over), not by broadcasting all
leaves outside it.

MJX fails under ``jax_enable_x64`` (integer index fields mix widths in
``scan``): call it with x64 off.
"""
from __future__ import annotations

import importlib.util
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from cpgjax.errors import InputError
from cpgjax.marionette import puppet


class EnvConfig(NamedTuple):
    control_dt: float = 0.05  # s per control step = one camera frame (20 FPS)
    servo_speed: float = 0.10  # m/s, spool slew limit
    iterations: int = 4  # constraint solver iterations (MJX and C alike)
    ls_iterations: int = 4  # line-search iterations
    solver: str = "newton"  # constraint solver, "newton" or "cg" (MJX and C alike)
    hold: float = 0.02  # m reeled on servos that an experiment does not move
    # Range of the active servos (m reeled), for random starts and babbling.
    # The left elbow string stops at 0.13 m: beyond it the arm passes 90 deg of
    # abduction, where it can roll over to either side of the shoulder.
    low: tuple = (0.0, 0.0)
    high: tuple = (0.13, 0.25)
    reset_time: float = 3.0  # s to reel from slack to any command (2.5 s at full speed) and settle
    active: tuple = puppet.LEFT_ARM  # servos a random start (and babbling) moves
    marker_rgb: tuple = puppet.MARKER_RGB
    marker_rgb_right: tuple = puppet.MARKER_RGB_RIGHT
    markers: tuple = (puppet.MARKER_SITE,)  # marker sites ``observe`` projects, in this order (the others' stickers are hidden)
    integrator: str = "implicitfast"  # MuJoCo integrator, "implicitfast" (the asset's) or "euler" (MJX and C alike)
    impl: str = "jax"  # MJX implementation: "jax", or "warp" (MuJoCo Warp kernels; needs mujoco-mjx[warp])
    njmax: int = 64  # constraint rows MuJoCo Warp allocates per puppet (the strings and joint limits need 30 at most)


def default_config() -> EnvConfig:
    return EnvConfig()


class State(NamedTuple):
    data: mjx.Data  # MJX physics state
    setpoint: jax.Array  # (8,) spool setpoints after the slew limit, m


class Env(NamedTuple):
    config: EnvConfig
    mj_model: mujoco.MjModel  # plain MuJoCo model with the same options
    model: mjx.Model
    substeps: int
    reset: Callable  # key -> State (random start)
    reset_to: Callable  # command (8,) -> State
    step: Callable  # (State, action (8,)) -> State
    observe: Callable  # State -> (2m,) pixels (u, v) of the m observed markers
    commands: Callable  # active values (k,) -> full command (8,)
    put_data: Callable  # mujoco.MjData -> mjx.Data in the env's MJX implementation


SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
INTEGRATORS = {"implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "euler": mujoco.mjtIntegrator.mjINT_EULER}
IMPLS = ("jax", "warp")


def mj_model(config: EnvConfig | None = None, path=None) -> mujoco.MjModel:
    """The plain MuJoCo model with the env's solver options applied."""
    config = default_config() if config is None else config
    _check_options(config)
    m = puppet.load(path, marker_rgb=config.marker_rgb, marker_rgb_right=config.marker_rgb_right, markers=config.markers)
    m.opt.iterations = int(config.iterations)
    m.opt.ls_iterations = int(config.ls_iterations)
    m.opt.solver = SOLVERS[config.solver]
    m.opt.integrator = INTEGRATORS[config.integrator]
    return m


def _check_options(config: EnvConfig) -> None:
    if config.solver not in SOLVERS:
        raise InputError(f"solver {config.solver!r} is not one MJX runs: use {' or '.join(SOLVERS)}")
    if config.integrator not in INTEGRATORS:
        raise InputError(f"integrator {config.integrator!r} is not offered: use {' or '.join(INTEGRATORS)}")
    if config.impl not in IMPLS:
        raise InputError(f"MJX implementation {config.impl!r} is unknown: use {' or '.join(IMPLS)}")
    if config.impl == "warp":
        if importlib.util.find_spec("warp") is None:
            raise InputError("impl='warp' needs MuJoCo Warp: pip install 'mujoco-mjx[warp]' (warp-lang), or use impl='jax'")
        if config.njmax < 1:
            raise InputError(f"njmax {config.njmax} must be at least 1 (constraint rows per puppet)")


def _check(config: EnvConfig, m: mujoco.MjModel, name: str = "the puppet model") -> int:
    n = round(config.control_dt / m.opt.timestep)
    if n < 1 or abs(n * m.opt.timestep - config.control_dt) > 1e-9:
        raise InputError(f"control_dt {config.control_dt} s is not a whole number of {m.opt.timestep} s physics steps: pick a multiple")
    if config.servo_speed <= 0:
        raise InputError(f"servo_speed {config.servo_speed} must be positive (m/s of string)")
    lo, hi = m.actuator_ctrlrange[0]
    if not config.markers:
        raise InputError("the env observes no marker: give at least one marker site")
    for s in config.markers:
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) < 0:
            raise InputError(f"{name} has no {s!r} site to track: mark that palm with a {s!r} site, geom and material "
                             "like the 'marker' ones, or imitate with --limbs left")
    if any(not 0 <= i < m.nu for i in config.active) or len(set(config.active)) != len(config.active):
        raise InputError(f"active servos {config.active} must be distinct indices in 0..{m.nu - 1}")
    if not len(config.low) == len(config.high) == len(config.active):
        raise InputError(f"low/high give {len(config.low)}/{len(config.high)} values for {len(config.active)} active servos: give one each")
    if not all(lo <= a < b <= hi for a, b in zip(config.low, config.high)):
        raise InputError(f"active servo range {config.low}..{config.high} leaves the servo range [{lo}, {hi}] or is empty")
    return n


def slew(setpoint, target, max_delta, xp=jnp):
    """One physics step of the servo speed limit: s' = s + clip(t - s, ±max_delta)."""
    return setpoint + xp.clip(target - setpoint, -max_delta, max_delta)


def make(config: EnvConfig | None = None, path=None) -> Env:
    """Build the env's pure functions over one puppet (callers vmap them)."""
    config = default_config() if config is None else config
    m = mj_model(config, path)
    substeps = _check(config, m, "the built-in marionette" if path is None else str(path))
    model = mjx.put_model(m, impl=config.impl)
    sizes = {"njmax": int(config.njmax)} if config.impl == "warp" else {}
    cam_id = m.camera(puppet.CAMERA).id
    sites = [m.site(s).id for s in config.markers]
    site_ix = sites[0] if len(sites) == 1 else jnp.asarray(sites)
    focal = puppet.focal_px(m)
    width, height = puppet.camera_size(m)
    spool_q = jnp.asarray([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])
    max_delta = config.servo_speed * m.opt.timestep
    lo, hi = (float(x) for x in m.actuator_ctrlrange[0])
    active = jnp.asarray(config.active)
    reset_steps = max(1, round(config.reset_time / config.control_dt))

    def commands(values):
        full = jnp.full((m.nu,), config.hold, jnp.float32)
        return full.at[active].set(jnp.asarray(values, jnp.float32))

    def step(state: State, action) -> State:
        target = jnp.clip(jnp.asarray(action, jnp.float32), lo, hi)

        def sub(carry, _):
            data, sp = carry
            sp = slew(sp, target, max_delta)
            data = mjx.step(model, data.replace(ctrl=sp))
            return (data, sp), None

        (data, sp), _ = jax.lax.scan(sub, (state.data, state.setpoint), None, length=substeps)
        return State(data, sp)

    def start(spools) -> State:
        # Spools start where they are commanded, so no string is yanked; the
        # puppet then settles from hanging straight down.
        data = mjx.make_data(m, impl=config.impl, **sizes)
        data = data.replace(qpos=data.qpos.at[spool_q].set(spools), ctrl=spools)
        return State(mjx.forward(model, data), spools)

    def reset_to(command) -> State:
        command = jnp.clip(jnp.asarray(command, jnp.float32), lo, hi)
        # Reel from the slack hanging pose at the servo speed, then settle.
        state = start(jnp.zeros((m.nu,), jnp.float32))

        def body(s, _):
            return step(s, command), None

        state, _ = jax.lax.scan(body, state, None, length=reset_steps)
        return state

    def reset(key) -> State:
        values = jax.random.uniform(key, (len(config.active),), jnp.float32, jnp.asarray(config.low), jnp.asarray(config.high))
        return reset_to(commands(values))

    def observe(state: State):
        d = state.data
        uv = puppet.project(d.cam_xpos[cam_id], d.cam_xmat[cam_id], d.site_xpos[site_ix], focal, width, height, xp=jnp)
        return uv.reshape(-1)

    def put_data(d: mujoco.MjData) -> mjx.Data:
        return mjx.put_data(m, d, impl=config.impl, **sizes)

    return Env(config, m, model, substeps, reset, reset_to, step, observe, commands, put_data)


# --- the same physics in plain MuJoCo -------------------------------------------


def setpoints(env: Env, targets, start=None) -> np.ndarray:
    """Per-physics-step spool setpoints [T*substeps, 8] for control targets
    [T, 8]: the speed limit is open loop, so C rollouts can take it as ctrl."""
    m = env.mj_model
    targets = np.clip(np.asarray(targets, np.float64), *m.actuator_ctrlrange[0])
    if targets.ndim != 2 or targets.shape[1] != m.nu:
        raise InputError(f"servo targets have shape {targets.shape}: expected [T, {m.nu}]")
    sp = np.zeros(m.nu) if start is None else np.array(start, np.float64)
    out = np.empty((targets.shape[0] * env.substeps, m.nu))
    max_delta = env.config.servo_speed * m.opt.timestep
    k = 0
    for t in targets:
        for _ in range(env.substeps):
            sp = slew(sp, t, max_delta, xp=np)
            out[k] = sp
            k += 1
    return out


def mj_reset_to(env: Env, command) -> mujoco.MjData:
    """Plain-MuJoCo twin of ``env.reset_to``: same start, same settling."""
    m = env.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    reset_steps = max(1, round(env.config.reset_time / env.config.control_dt))
    targets = np.tile(np.asarray(command, np.float64), (reset_steps, 1))
    for c in setpoints(env, targets):
        d.ctrl[:] = c
        mujoco.mj_step(m, d)
    return d


def mj_replay(env: Env, data: mujoco.MjData, targets, start=None, on_frame=None) -> np.ndarray:
    """Play servo targets [T, 8] at the control rate on plain MuJoCo ``data``
    (in place); returns the exact pixels of the env's markers after each
    frame [T, 2m].
    ``on_frame(data)`` is called after each frame (e.g. to render it)."""
    m = env.mj_model
    start = np.array(data.ctrl) if start is None else start
    sp = setpoints(env, targets, start)
    uv = np.empty((len(targets), 2 * len(env.config.markers)))
    for t in range(len(targets)):
        for k in range(env.substeps):
            data.ctrl[:] = sp[t * env.substeps + k]
            mujoco.mj_step(m, data)
        uv[t] = puppet.project_markers(m, data, env.config.markers)
        if on_frame is not None:
            on_frame(data)
    return uv


def set_mentor(model: mujoco.MjModel, data: mujoco.MjData, pos, quat=(1.0, 0.0, 0.0, 0.0), control: str = "mentor"):
    """Move one of the mentor's hand-held controls (a mocap body) in plain MuJoCo."""
    mid = model.body_mocapid[model.body(control).id]
    data.mocap_pos[mid] = pos
    data.mocap_quat[mid] = quat


def mentor_state(env: Env, state: State, pos, quat=(1.0, 0.0, 0.0, 0.0), control: str = "mentor") -> State:
    """Pure MJX twin of ``set_mentor``: the control's pose for the next steps."""
    mid = int(env.mj_model.body_mocapid[env.mj_model.body(control).id])
    d = state.data
    d = d.replace(mocap_pos=d.mocap_pos.at[mid].set(jnp.asarray(pos, jnp.float32)), mocap_quat=d.mocap_quat.at[mid].set(jnp.asarray(quat, jnp.float32)))
    return State(d, state.setpoint)
