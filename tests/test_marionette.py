"""The marionette model: structure, strings, long runs, mentor, MJX == C."""
import os
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpgjax.errors import InputError
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


@pytest.fixture(scope="module")
def env():
    return menv.make()


def _hold(env, d, command, frames):
    return menv.mj_replay(env, d, np.tile(command, (frames, 1)))


def test_model_structure(env):
    m = env.mj_model
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 10  # the puppet's DoF; the torso has no joint
    assert m.nu == 8 and m.ntendon == 12  # 8 servo strings + 2 strings from each of the mentor's two controls
    assert m.tendon_limited.all()
    assert (m.actuator_forcelimited == 1).all() and np.all(m.actuator_forcerange[:, 1] > 0)
    assert m.body("mentor").mocapid[0] >= 0 and m.body("mentor_right").mocapid[0] >= 0
    assert puppet.camera_size(m) == (640, 480)


def test_strings_go_slack_and_taut(env):
    m = env.mj_model
    i = m.tendon("lhand").id
    # Reeled out: the hand string is longer than needed, so it hangs slack.
    d = menv.mj_reset_to(env, np.asarray(env.commands(jnp.array([0.0, 0.0]))))
    assert d.ten_length[i] < m.tendon_range[i, 1] - 2e-3
    uv0 = puppet.project_marker(m, d)
    # Reeling the slack string in a little changes nothing the camera sees ...
    c = np.asarray(env.commands(jnp.array([0.0, 0.004])))
    uv1 = _hold(env, d, c, 30)[-1]
    assert np.linalg.norm(uv1 - uv0) < 0.05
    # ... reeling it further makes it taut at its length limit and lifts the hand.
    c = np.asarray(env.commands(jnp.array([0.0, 0.12])))
    uv2 = _hold(env, d, c, 60)[-1]
    assert abs(d.ten_length[i] - m.tendon_range[i, 1]) < 2e-3
    assert uv0[1] - uv2[1] > 30  # the marker rose by more than 30 px


def test_no_nan_over_long_random_run(env):
    m = env.mj_model
    rng = np.random.default_rng(0)
    d = menv.mj_reset_to(env, np.asarray(env.commands(jnp.array([0.05, 0.1]))))
    # 60 s of jerky random targets on all 8 servos, each held 0.5 s.
    targets = np.repeat(rng.uniform(0, 0.25, (120, 8)), 10, axis=0)
    uv = menv.mj_replay(env, d, targets)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(uv).all()
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < 640).all() and (uv[:, 1] > 0).all() and (uv[:, 1] < 480).all()
    # Stall force bounds every servo.
    assert np.all(np.abs(d.actuator_force) <= m.actuator_forcerange[:, 1] + 1e-9)


def test_mentor_control_moves_the_palm_without_servos(env):
    m = env.mj_model
    cmd = np.asarray(env.commands(jnp.array([0.0, 0.0])))
    d = menv.mj_reset_to(env, cmd)
    uv0 = _hold(env, d, cmd, 20)[-1]
    # Lift the hand-held control: its own strings pull the arm up.
    menv.set_mentor(m, d, (0.17, -0.02, 1.10))
    uv1 = _hold(env, d, cmd, 40)[-1]
    assert uv0[1] - uv1[1] > 20
    assert np.allclose(d.ctrl, cmd, atol=1e-9)  # the servos never moved


def test_bad_config_raises(env):
    with pytest.raises(InputError):
        menv.make(menv.EnvConfig(control_dt=0.033))
    with pytest.raises(InputError):
        menv.make(menv.EnvConfig(low=(0.0, 0.2), high=(0.1, 0.1)))
    with pytest.raises(InputError):
        puppet.load("/nonexistent/puppet.xml")
    with pytest.raises(InputError):
        menv.setpoints(env, np.zeros((3, 5)))


_ROLL = {}


def _mjx_vs_c(env, T=20, tol_px=0.05, tol_q=1e-3):
    """Same model, same commands: MJX (float32, vmapped) tracks C MuJoCo."""
    B = 2
    rng = np.random.default_rng(1)
    starts = np.stack([np.asarray(env.commands(jnp.array(c))) for c in ([0.06, 0.15], [0.02, 0.2])])
    targets = np.repeat(starts[:, None], T, axis=1)
    # Within the active range: past it the arm can roll over either way, a
    # bistable region where float32 and float64 may legitimately part.
    walk = starts[:, None, :2] + np.cumsum(rng.normal(0, 0.01, (B, T, 2)), axis=1)
    targets[:, :, :2] = np.clip(walk, env.config.low, env.config.high)

    def roll(command, targets):
        s = env.reset_to(command)

        def frame(s, a):
            s = env.step(s, a)
            return s, env.observe(s)

        return jax.lax.scan(frame, s, targets)

    key = (env.config.impl, env.config.integrator)
    with jax.enable_x64(False):
        if key not in _ROLL:
            _ROLL[key] = jax.jit(jax.vmap(roll))
        state, uv_mjx = _ROLL[key](jnp.asarray(starts, jnp.float32), jnp.asarray(targets, jnp.float32))
    uv_mjx = np.asarray(uv_mjx)
    assert np.isfinite(uv_mjx).all() and np.isfinite(np.asarray(state.data.qpos)).all()
    for b in range(B):
        d = menv.mj_reset_to(env, starts[b])
        uv_c = menv.mj_replay(env, d, targets[b])  # continues from the reset's setpoints
        assert np.abs(uv_mjx[b] - uv_c).max() < tol_px  # px
        assert np.abs(np.asarray(state.data.qpos[b]) - d.qpos).max() < tol_q


@pytest.mark.slow
def test_mjx_matches_mujoco_and_stays_finite(env):
    _mjx_vs_c(env)


@pytest.mark.slow
def test_mujoco_warp_matches_mujoco():
    """MJX's MuJoCo Warp implementation (here on Warp's CPU backend; the same kernels run on a
    GPU), with the Euler integrator the fast GPU settings may use: the same physics as C."""
    pytest.importorskip("warp", reason="mujoco-mjx[warp] is part of the test extra; install it with pip install -e '.[test]'")
    _mjx_vs_c(menv.make(menv.EnvConfig(impl="warp", integrator="euler")), T=10)


def test_physics_options_reach_c_and_bad_ones_raise():
    m = menv.make(menv.EnvConfig(integrator="euler", iterations=2, ls_iterations=3)).mj_model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and m.opt.iterations == 2 and m.opt.ls_iterations == 3
    for bad in (dict(integrator="rk4"), dict(impl="cuda"), dict(solver="pgs")):
        with pytest.raises(InputError):
            menv.make(menv.EnvConfig(**bad))


def test_renders_headless_without_mujoco_gl_set():
    """The README's demo command sets no MUJOCO_GL: importing cpgjax must pick EGL before
    any module imports MuJoCo (MuJoCo fixes its OpenGL backend at import)."""
    import subprocess
    import sys

    code = ("from cpgjax.imitation import pipeline\n"
            "import mujoco, os\n"
            "from cpgjax.marionette import env as menv, puppet\n"
            "e = menv.make(); d = mujoco.MjData(e.mj_model); mujoco.mj_forward(e.mj_model, d)\n"
            "print(os.environ['MUJOCO_GL'], puppet.render(e.mj_model, d).shape)\n")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split()[-4:] == ["egl", "(480,", "640,", "3)"]
