"""CPG networks on two learned units (the session's small ellipse CPG, twice): the contract and the invariants.

Horizons and tolerances come from the dynamics (cpgjax/network/build.py's defaults):
phase differences relax at rate N W = w (one e-fold per T / 2 pi), a bias change moves at
1 / tau_gait = w, the modulation filters settle to 2 % in 5.83 tau = 0.42 T. Steps: a unit's speed
is the steady one where it does not speed up, and a speed-up stops 1 % under the steady peak
speed, while the steady cycle sampled at dt = T / 200 loses only ~(2 pi / 200)^2 / 24 x the speed's
curvature of its peak, so no step may exceed the steady cycle's largest (over every alignment of the
samples to it, ``measure.steady_step``) beyond float32 round-off.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import network
from cpgjax.errors import InputError
from cpgjax.network import gaits, measure
from cpgjax.network import units as un

STEP_TOL = 1e-4  # float32 and steady_step's spectral interpolation of the cycle (~1e-5 of a step)
PATTERN_TOL = np.radians(2.0)  # the target; the lock itself is exact (coupling vanishes on the pattern)


@pytest.fixture(scope="module")
def pair(small_model_2d):
    return network.couple([small_model_2d, small_model_2d], "antiphase", names=("a", "b"))


@pytest.fixture(scope="module")
def locked(pair):
    """The pair run 4 periods from phases 1 rad off the pattern: its state and trace."""
    p = pair.params
    return network.run(p, network.init(p, theta=[0.0, np.pi - 1.0]), 800, pair.period / 200)


def _steady_steps(pair, factor=1.0):
    return measure.steady_step(pair.params, pair.period / 200, factor * np.asarray(pair.params.omega))


def test_step_is_pure_jit_and_vmap(pair):
    p, dt = pair.params, pair.period / 200
    s = network.init(p)
    s1 = jax.jit(network.step)(p, s, dt)
    assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(s)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in jax.tree_util.tree_leaves(s1))
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 3), s)
    batch = batch._replace(x=batch.x + jnp.array([[0.0], [0.05], [-0.05]]))
    out = jax.jit(jax.vmap(lambda st: network.step(p, st, dt)))(batch)
    assert out.x.shape == (3, 4) and out.omega.value.shape == (3, 2)
    assert np.allclose(out.x[0], s1.x, atol=1e-6)


@pytest.mark.slow  # grad through a rollout compiles the network's step a third time, its reverse pass too
def test_grad_reaches_the_network_params(pair):
    p, dt = pair.params, pair.period / 200
    s = network.init(p)

    def loss(params):
        last, _ = network.rollout(params, s, 40, dt)
        th = network.phases(params, last.x)
        return jnp.sin(th[1] - th[0]) + jnp.sum(network.output(params, last))

    g = jax.grad(loss)(p)
    for leaf in (g.biases, g.weights, g.omega, g.amplitude, g.offset):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert float(jnp.abs(g.omega).sum()) > 0 and float(jnp.abs(g.biases).sum()) > 0


def test_unit_phase_is_time_uniform_on_its_cycle(pair):
    u = pair.params.units[0]
    m = u.cycle.shape[0]
    th = np.asarray(jax.vmap(lambda x: un.phase(u, x))(u.cycle), np.float64)
    # Exact at the table's samples up to float32 round-off of angles ~2 pi (a few 1e-7 rad).
    assert np.abs(gaits.wrap(th - 2 * np.pi * np.arange(m) / m)).max() < 1e-4
    # Between samples the cycle is followed to the learned cycle's own accuracy.
    mid = np.asarray(jax.vmap(lambda t: un.phase(u, un.on_cycle(u, t)))(jnp.linspace(0.1, 6.0, 50)))
    assert np.abs(gaits.wrap(mid - np.linspace(0.1, 6.0, 50))).max() < 1e-3


def test_a_lock_is_exact_and_keeps_each_units_shape(pair, locked):
    p = pair.params
    _, tr = locked
    tail = slice(-200, None)
    assert measure.pattern_error(tr.theta[tail], p.biases).max() < PATTERN_TOL
    # Coupling rescales time only: each unit stays on its own orbit, to RK4 and float32 round-off (~1e-5).
    assert measure.shape_error(p, tr.q[tail]).max() < 0.005
    # From 1 rad off, the difference relaxes at N W = w: e^-w t below 2 deg after ln(57) / 2 pi = 0.64 T; 2 T is ample.
    err = measure.pattern_error(tr.theta, p.biases)
    assert measure.settle_time(tr.t, err, PATTERN_TOL) < 2 * pair.period
    rate = measure.phase_rate(tr.t, tr.theta)[tail]
    assert np.allclose(np.median(rate, axis=0), np.asarray(p.omega), rtol=1e-3)


def test_gait_change_through_the_half_cycle_saddle(pair, locked):
    """In phase -> antiphase is an exact half-cycle swap: the elementwise Kuramoto equilibrium is a saddle,
    the consistent bias path is not."""
    p = network.with_gait(pair.params, "inphase")
    s, tr0 = network.run(p, locked[0], 800, pair.period / 200)
    assert measure.pattern_error(tr0.theta[-200:], p.biases).max() < PATTERN_TOL
    p2 = network.with_gait(p, "antiphase")
    _, tr = network.run(p2, s, 600, pair.period / 200)
    err = measure.pattern_error(tr.theta, p2.biases)
    assert measure.settle_time(tr.t, err, np.radians(5.0)) - tr.t[0] <= 2 * pair.period
    assert np.all(measure.max_steps(p, tr.q) <= _steady_steps(pair) * (1 + STEP_TOL))


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_frequency_change_settles_within_a_period(pair, locked, factor):
    p = pair.params
    T, dt = pair.period, pair.period / 200
    p2 = network.modulate(p, omega=factor * p.omega)
    _, tr = network.run(p2, locked[0], 400, dt)
    # The phase rate over a tenth of a period (one sample's rate carries the table's seam, ~1e-3 rad).
    k = 10
    rate = (np.unwrap(tr.theta, axis=0)[2 * k:] - np.unwrap(tr.theta, axis=0)[:-2 * k]) / (tr.t[2 * k:] - tr.t[:-2 * k])[:, None]
    err = np.abs(rate / (factor * np.asarray(p.omega)) - 1).max(axis=1)
    # 5.83 tau = 0.42 T to 2 % (critically damped), plus half the rate window.
    assert measure.settle_time(tr.t[k:-k], err, 0.02) - tr.t[0] <= 0.42 * T + k * dt + dt
    steady = np.maximum(_steady_steps(pair), _steady_steps(pair, factor=factor))
    assert np.all(measure.max_steps(p, tr.q) <= steady * (1 + STEP_TOL))
    assert measure.pattern_error(tr.theta, p.biases).max() < PATTERN_TOL  # both units change together


@pytest.mark.parametrize("amplitude", [0.5, 1.5])
def test_amplitude_and_offset_changes_are_continuous(pair, locked, amplitude):
    p = pair.params
    T, dt = pair.period, pair.period / 200
    off = np.array([0.1, -0.05, 0.0, 0.08])
    p2 = network.modulate(p, amplitude=amplitude, offset=off)
    _, tr = network.run(p2, locked[0], 400, dt)
    d = measure.distance_to_own(p, tr.q, amplitude=[amplitude] * 2, offset=off).max(axis=1)
    # Critically damped: the output is off its new cycle by F(t) (do + da scale x), F = (1 + t/tau) e^(-t/tau),
    # so by at most F(t) g with g the largest |do + da scale x| on the cycle over the new cycle's size.
    old_c, new_c = measure.own_cycles(p), measure.own_cycles(p, [amplitude] * 2, off)
    g = max(np.linalg.norm(b - a, axis=1).max() / cyc.size(b) for a, b in zip(old_c, new_c))
    u = np.linspace(0, 20, 20001)
    t_settle = u[np.argmax((1 + u) * np.exp(-u) <= 0.01 / g)] * float(p.tau)
    assert measure.settle_time(tr.t, d, 0.01) - tr.t[0] <= t_settle + dt
    assert t_settle <= T  # the target: within one period
    # Bounded velocity: |dq/dt| <= a_max |scale g|_max + |da/dt|_max |scale x|_max + |do/dt|_max, the filters'
    # peak rates being |change| / (e tau).
    u = p.units[0]
    reach = float(np.linalg.norm(np.asarray(u.cycle) * np.asarray(u.cpg.scale), axis=1).max())
    tau = float(p.tau)
    bound = dt * (max(1, amplitude) * float(u.peak_norm) + abs(amplitude - 1) / (np.e * tau) * reach
                  + np.linalg.norm(off[:2]) / (np.e * tau))
    assert measure.max_steps(p, tr.q).max() <= bound * (1 + STEP_TOL)


@pytest.mark.parametrize("ratio", [0.7, 1.4])
def test_entrainment_locks_frequency_and_phase(pair, locked, ratio):
    p = network.entrain(pair.params)
    w_e = ratio * float(np.mean(np.asarray(p.omega)))
    T_e, dt = 2 * np.pi / w_e, pair.period / 200
    n = int(12 * T_e / dt)
    t = locked[0].t + dt * (np.arange(n) + 0.5)
    start = network.listen(p, locked[0], np.cos(w_e * float(locked[0].t)))
    _, tr = network.run(p, start, n, dt, signal=np.cos(w_e * t))
    err = np.abs(measure.signal_error(tr.theta, w_e * tr.t, np.asarray(p.entrain.lead))).max(axis=1)
    # Every estimator rate is in units of w: the lock takes the same number of periods at any frequency.
    assert measure.settle_time(tr.t, err, np.radians(5.0)) - tr.t[0] <= 10 * T_e
    assert np.degrees(err[-int(T_e / dt):]).max() < 1.0  # a sinusoid leaves no ripple: the residual is RK4's
    assert abs(tr.omega[-1, 0] / w_e - 1) < 1e-3


def test_phase_reset_shifts_the_pattern_without_a_jump(pair, locked):
    p = pair.params
    dt = pair.period / 200
    s = locked[0]
    th0 = np.asarray(network.phases(p, s.x), np.float64)
    s2 = network.reset_phase(p, s, 0, th0[0] + np.pi / 2)
    _, free = network.run(p, s, 400, dt)
    _, tr = network.run(p, s2, 400, dt)
    # The debt e-folds at reset_rate = w: within 2 deg after ln(45) / 2 pi = 0.6 T; compare at 2 T.
    shift = gaits.wrap(tr.theta[-1] - free.theta[-1])
    assert np.allclose(shift, np.pi / 2, atol=PATTERN_TOL)
    assert measure.pattern_error(tr.theta, p.biases).max() < PATTERN_TOL  # the whole pattern moved together
    assert np.all(measure.max_steps(p, tr.q) <= _steady_steps(pair) * (1 + STEP_TOL))


def test_a_held_limb_waits_and_resumes_without_a_jump(pair, locked):
    p = pair.params
    T, dt = pair.period, pair.period / 200
    hold_step = jax.jit(lambda s, m: network.step(p, network.hold(p, s, m), dt))
    s = locked[0]
    hand = np.asarray(network.output(p, s))  # the hand grabs limb a where it is, limb b stays free
    qs, release = [], int(0.5 * T / dt)
    for k in range(release + int(T / dt)):
        q = np.asarray(network.output(p, s))
        measured = q.copy()
        if k < release:
            measured[:2] = hand[:2]
        qs.append(q)
        s = hold_step(s, jnp.asarray(measured, jnp.float32))
    qs = np.array(qs)
    size = float(network.feedback.sizes(p, s)[0])
    held = qs[1:release, :2]
    steady = _steady_steps(pair)
    # Waits beside the hand: hold puts the command 0.05 size from it, the step after moves it one step at most.
    assert np.linalg.norm(held - hand[:2], axis=1).max() <= 0.05 * size + steady[0] * (1 + STEP_TOL)
    after = measure.distance_to_own(p, qs[release:])[:, 0]
    back = measure.settle_time(np.arange(len(after)) * dt, after, 0.01)
    assert back <= 0.2 * T  # resumes on its own cycle: it was held on it
    assert np.all(measure.max_steps(p, qs) <= steady * (1 + STEP_TOL))


def _shifted(model, by):
    p = model.params
    coef = model.cycle.coef.copy()
    coef[0] = coef[0] + by
    return model._replace(params=p.replace(center=p.center + by), cycle=model.cycle._replace(coef=coef))


def test_switch_report_says_whether_the_old_cycle_is_in_the_new_basin(small_model_2d):
    size = np.ptp(np.asarray(small_model_2d.cycle.coef[1:3]), axis=0).max() * 2
    near = network.switch_report(small_model_2d, _shifted(small_model_2d, np.array([0.03, 0.0]) * size), n=32)
    # 20 sizes away: at the CPG's speeds (a few sizes a period at most) no start can arrive within one period.
    far = network.switch_report(small_model_2d, _shifted(small_model_2d, np.array([20.0, 0.0]) * size), n=32, periods=1.0)
    assert near["safe"] and near["converged_fraction"] == 1.0
    assert not far["safe"] and far["converged_fraction"] < 1.0


def test_switch_keeps_the_output_and_reaches_the_new_cycle(pair, locked, small_model_2d):
    new = _shifted(small_model_2d, np.array([0.05, 0.02]))
    s = locked[0]
    net2, s2 = network.switch(pair, s, 0, new)
    assert np.allclose(network.output(net2.params, s2), network.output(pair.params, s), atol=1e-5)
    _, tr = network.run(net2.params, s2, 600, pair.period / 200)
    assert measure.distance_to_own(net2.params, tr.q[-100:]).max() < 0.01


@pytest.mark.slow  # compiles the network's steady field inside the sweep
def test_network_basin_sweep(pair):
    c = network.locked_cycle(pair)
    pts = cyc.sample(c, 16)
    rng = np.random.default_rng(0)
    starts = pts + 0.03 * cyc.size(c) * rng.standard_normal(pts.shape)
    res = network.sweep(pair, starts, duration=4 * pair.period)
    assert res.converged.all()
    assert res.final_state.shape == (16, 4)


def test_simulate_and_check(pair):
    x0 = cyc.sample(network.locked_cycle(pair), 3)
    traj = network.simulate(pair, x0, pair.period, pair.period / 100)
    assert traj.shape == (3, 101, 4) and np.allclose(traj[:, 0], x0, atol=1e-5)
    rep = network.check(pair, periods=4)
    assert rep["lock"]["locked"] and max(rep["shape_nrmse"]) < 0.005
    with pytest.raises(InputError, match="starts must be"):
        network.simulate(pair, np.zeros((2, 3)), 1.0, 0.01)


def test_gait_matrices():
    for name, lags in gaits.LAGS.items():
        phi = gaits.preset(name, len(lags))
        assert np.allclose(phi, -phi.T) and gaits.inconsistency(phi) < 1e-12
        assert np.allclose(gaits.wrap(2 * np.pi * (gaits.lags(phi) - np.asarray(lags))), 0, atol=1e-12)
    with pytest.raises(InputError, match="do not add up"):
        gaits.biases(np.array([[0, 1, 2], [-1, 0, 0], [-2, 0, 0.0]]), 3)
    with pytest.raises(InputError, match="antisymmetric"):
        gaits.biases(np.array([[0, 1.0], [1.0, 0]]), 2)
    with pytest.raises(InputError, match="is for 4 units"):
        gaits.preset("trot", 2)


def test_nearest_point_phase_units_lock_too(small_model_2d):
    """The phase of a unit whose f1 angle backtracks is its nearest cycle point's: exact on the cycle as well."""
    net = network.couple([small_model_2d] * 2, "antiphase", phase="nearest")
    u = net.params.units[0]
    assert u.angle.shape == (0,)
    m = u.cycle.shape[0]
    th = np.asarray(jax.vmap(lambda x: un.phase(u, x))(u.cycle), np.float64)
    assert np.abs(gaits.wrap(th - 2 * np.pi * np.arange(m) / m)).max() < 1e-4
    p = net.params
    _, tr = network.run(p, network.init(p, theta=[0.0, np.pi - 1.0]), 800, net.period / 200)
    assert measure.pattern_error(tr.theta[-200:], p.biases).max() < PATTERN_TOL
    assert measure.shape_error(p, tr.q[-200:]).max() < 0.005
