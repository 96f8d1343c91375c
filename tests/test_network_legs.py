"""The network targets on learned shapes: four Laikago leg CPGs (width-16 maps, 1000 steps), a mixed-dimension
network, and the two experiments' shrunken runs. Slow: the module fits five CPGs.

Horizons and tolerances as in test_network.py (from build.py's defaults): phase differences relax at w
(T / 2 pi an e-fold), a bias change at 1 / tau_gait = w; a half-cycle change is within 5 deg after
ln(180 / 5) T / 2 pi = 0.57 T of the bias and as much again of the lag behind it, under the 2-period target;
the filters settle to 2 % in 0.42 T; steps are bounded by the steady cycle's largest (measure.steady_step).
"""
import hashlib
import importlib.util
import json
import os

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration, fit, shapes
from cpgjax import model as model_io
from cpgjax import network
from cpgjax.network import gaits, legs as leg_data, measure, scenarios
from tests.conftest import shared_fit

pytestmark = pytest.mark.slow
# The Laikago clip is read from ../shared/data/mocap beside the repo; where it is absent these tests skip.
needs_laikago = pytest.mark.skipif(not os.path.isfile(leg_data.DEFAULT_PATH),
                                   reason="../shared/data/mocap/laikago_walk.npy absent")

ROOT = os.path.join(os.path.dirname(__file__), "..")
STEP_TOL = 1e-4
SPP = 200  # steps per period


def _save_legs(path, fits):
    for i, f in enumerate(fits):
        model_io.save(f"{path}-{i}.npz", f.model)
        cf = f.cycle_fit
        np.savez(f"{path}-{i}-demo.npz", demo=f.demo, coef=cf.cycle.coef, period=cf.cycle.period, loops=cf.loops,
                 transient_s=cf.transient_s, noise=cf.noise, harmonics=cf.harmonics)


def _load_legs(path):
    out = []
    for i in range(len(gaits.LEGS)):
        z = np.load(f"{path}-{i}-demo.npz")
        cf = demonstration.CycleFit(cyc.Cycle(z["coef"], float(z["period"])), int(z["loops"]), float(z["transient_s"]),
                                    float(z["noise"]), int(z["harmonics"]))
        out.append(leg_data.LegFit(model_io.load(f"{path}-{i}.npz"), z["demo"], cf))
    return out


@pytest.fixture(scope="module", autouse=True)
def _legs_fitted_once():
    """The module's fixture and both experiments fit the same four legs (57 s on 2 cores): the first
    to ask fits them, every other test of the run, on either worker, loads that fit (conftest.shared_fit).
    The fit itself is tested here too: the first test to ask runs it."""
    fit_legs = leg_data.fit_legs

    def shared(clip, config=None, seed=0, loops=4, noise=0.005):
        key = "legs-" + hashlib.sha1(repr((clip.tobytes(), config, seed, loops, noise)).encode()).hexdigest()[:16]
        return shared_fit(key, lambda: fit_legs(clip, config, seed, loops, noise), _save_legs, _load_legs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(leg_data, "fit_legs", shared)
        yield


@pytest.fixture(scope="module")
def legs():
    if not os.path.isfile(leg_data.DEFAULT_PATH):
        pytest.skip("../shared/data/mocap/laikago_walk.npy absent")
    cfg = scenarios.quick(scenarios.gait_config())
    net, fits = scenarios.leg_network(cfg)
    return net


@pytest.fixture(scope="module")
def walking(legs):
    p = network.with_gait(legs.params, "walk")
    start = network.init(p, np.asarray(p.biases[0]) + network.analysis.start_offsets(4))
    return network.run(p, start, 6 * SPP, legs.period / SPP)[0]


@pytest.mark.parametrize("gait", ["walk", "trot", "pace", "bound", "gallop"])
def test_every_preset_locks_within_2_deg_and_keeps_the_shapes(legs, walking, gait):
    p = network.with_gait(legs.params, gait)
    T = legs.period
    _, tr = network.run(p, walking, 5 * SPP, T / SPP)
    tail = slice(-SPP, None)
    assert np.degrees(measure.pattern_error(tr.theta[tail], p.biases).max()) < 2.0
    assert measure.shape_error(p, tr.q[tail]).max() < 0.005
    assert np.all(measure.max_steps(p, tr.q) <= measure.steady_step(p, T / SPP) * (1 + STEP_TOL))


def test_walk_trot_bound_within_5_deg_in_2_periods(legs, walking):
    T = legs.period
    s = walking
    for gait in ("trot", "bound"):
        p = network.with_gait(legs.params, gait)
        s, tr = network.run(p, s, 4 * SPP, T / SPP)
        err = measure.pattern_error(tr.theta, p.biases)
        assert measure.settle_time(tr.t, err, np.radians(5.0)) - tr.t[0] <= 2 * T, gait
        assert np.all(measure.max_steps(p, tr.q) <= measure.steady_step(p, T / SPP) * (1 + STEP_TOL)), gait


@pytest.mark.parametrize("change", [("omega", 0.5), ("omega", 2.0), ("amplitude", 0.5), ("amplitude", 1.5)])
def test_modulation_settles_within_a_period(legs, walking, change):
    p = network.with_gait(legs.params, "walk")
    T, dt = legs.period, legs.period / SPP
    what, f = change
    p2 = network.modulate(p, **{what: f * np.asarray(p.omega) if what == "omega" else f})
    _, tr = network.run(p2, walking, 2 * SPP, dt)
    if what == "omega":
        k = SPP // 20
        th = np.unwrap(tr.theta, axis=0)
        rate = (th[2 * k:] - th[:-2 * k]) / (tr.t[2 * k:] - tr.t[:-2 * k])[:, None]
        err = np.abs(rate / (f * np.asarray(p.omega)) - 1).max(axis=1)
        settle = measure.settle_time(tr.t[k:-k], err, 0.02) - tr.t[0]
    else:
        d = measure.distance_to_own(p, tr.q, amplitude=[f] * 4).max(axis=1)
        settle = measure.settle_time(tr.t, d, 0.01) - tr.t[0]
    assert settle <= T
    assert measure.pattern_error(tr.theta, p.biases).max() < np.radians(2.0)


@pytest.mark.parametrize("ratio", [0.7, 1.4])
def test_entrainment_locks_in_10_periods(legs, walking, ratio):
    p = network.entrain(network.with_gait(legs.params, "walk"))
    w_e = ratio * 2 * np.pi / legs.period
    dt = legs.period / SPP
    n = int(11 * 2 * np.pi / w_e / dt)
    t = float(walking.t) + dt * (np.arange(n) + 0.5)
    signal = lambda t: 1.0 + 0.3 * np.cos(w_e * t)  # noqa: E731 - an offset over three times the swing
    _, tr = network.run(p, network.listen(p, walking, signal(float(walking.t))), n, dt, signal=signal(t))
    err = np.abs(measure.signal_error(tr.theta, w_e * tr.t, np.asarray(p.entrain.lead))).max(axis=1)
    assert measure.settle_time(tr.t, err, np.radians(5.0)) - tr.t[0] <= 10 * 2 * np.pi / w_e


def test_a_held_leg_resumes_within_a_fifth_of_a_period(legs, walking):
    cfg = scenarios.quick(scenarios.entrain_config())
    from cpgjax.network import trials

    r = trials.hold_run(legs._replace(params=network.with_gait(legs.params, "walk")), walking, cfg, 0.0)
    assert r.figures["resume_periods"] <= 0.2
    assert r.figures["largest_step_ratio"] <= 1 + STEP_TOL


def test_units_of_any_dimension(legs):
    demo = shapes.make_demo("trefoil3d", loops=4, noise=0.005, period=1.0, seed=2)
    # 16/300 misses the knot; no displaced-start check (nor its retry and refinement): the coupling is tested here
    knot = fit.fit(demo, 100.0, config=fit.default_config(width=32, steps=1000, refine_steps=0)).model
    net = network.couple([legs.models[0], knot], "antiphase", names=("fr", "knot"))
    assert net.dims == (2, 3)
    T = net.period
    s = network.init(net.params, [0.0, 2.0])
    _, tr = network.run(net.params, s, 8 * SPP, T / SPP)
    tail = slice(-SPP, None)
    assert np.degrees(measure.pattern_error(tr.theta[tail], net.params.biases).max()) < 2.0
    # Both run at the mean frequency (the knot faster than its own, the leg slower): their orbits are unchanged.
    assert measure.shape_error(net.params, tr.q[tail]).max() < 0.005


def _experiment(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "experiments", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@needs_laikago
def test_gait_transitions_experiment_quick(tmp_path):
    cfg = _experiment("gait_transitions").get_config(quick=True)
    summary = scenarios.gait_transitions(cfg, str(tmp_path))
    assert os.path.exists(summary["figure"]) and json.load(open(tmp_path / "gaits.json"))["presets"]
    assert all(c["settle_5deg_periods"] <= 2 for c in summary["transitions"])
    assert all(os.path.exists(tmp_path / f"{leg}.npz") for leg in gaits.LEGS)
    assert network.load(str(tmp_path / "legs.npz")).names == gaits.LEGS
    assert "walk" not in scenarios.format_gaits(summary).split("\n")[0]


@needs_laikago
def test_entrainment_experiment_quick(tmp_path):
    cfg = _experiment("entrainment").get_config(quick=True)
    summary = scenarios.entrainment(cfg, str(tmp_path))
    assert os.path.exists(summary["figure"])
    assert all(r["lock_periods"] <= 10 and r["steady_error_deg"] <= 5 for r in summary["entrainment"]["sine"])
    assert summary["held"][0]["resume_periods"] <= 0.2
    assert "locked" in scenarios.format_entrainment(summary)


def test_a_van_der_pol_unit_has_a_time_uniform_phase_and_locks():
    """Van der Pol's plane angle is not time-uniform (and turns clockwise): the table makes the phase so."""
    demo = shapes.make_demo("bean", loops=4, noise=0.005, seed=1)
    m = fit.fit(demo, 100.0, config=fit.default_config(base="vanderpol", width=16, steps=300, refine_steps=0)).model
    net = network.couple([m, m], "antiphase")
    u = net.params.units[0]
    assert float(u.turn) == -1.0 and u.angle.shape[0] > 0
    k = u.cycle.shape[0]
    th = np.asarray([float(network.units.phase(u, x)) for x in np.asarray(u.cycle)[::16]])
    assert np.abs(gaits.wrap(th - 2 * np.pi * np.arange(0, k, 16) / k)).max() < 1e-4
    p = net.params
    _, tr = network.run(p, network.init(p, theta=[0.0, 2.0]), 8 * SPP, net.period / SPP)
    assert np.degrees(measure.pattern_error(tr.theta[-SPP:], p.biases).max()) < 2.0
    assert measure.shape_error(p, tr.q[-SPP:]).max() < 0.005
