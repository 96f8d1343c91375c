"""Sharp turns are learned (cpgjax.rounding and the band's floor): strokes that double back are spread to
2 x radius apart, a noise loop at a pointed tip is undone without cutting the tip off, a smooth cycle is
left exactly as it is, and the model file keeps the demo's own loop, which the report measures against."""
import os

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import fit
from cpgjax import demonstration as dm
from cpgjax import margins, report, rounding, shapes
from cpgjax import model as model_io
from cpgjax.basin import testing
from cpgjax.errors import InputError
from cpgjax.fit import default_config
from cpgjax.fit.pipeline import prepare
from cpgjax.fit.tube import normalisation
from tests.test_proximity import PH, _normalised  # the same phases and normalised shapes as the turn/contact tests


def test_a_smooth_cycle_is_left_exactly_as_it_is():
    coef = _normalised(shapes.get("bean"), 12)
    out, cut, spread = rounding.round_turns(coef)
    assert out is coef and cut == 0 and spread == 0.0
    assert rounding.measure(coef, out, rounding.RADIUS, cut, spread) is None


def test_strokes_that_double_back_are_spread_to_the_radius_and_no_further():
    # A 3-D loop whose stroke runs out and back 0.01 % of the size apart: the band had no room (refused before).
    f = lambda p: np.stack([np.cos(p), 1e-4 * np.sin(p), 0.5 * np.cos(p)], -1)  # noqa: E731
    coef, _ = cyc.fit_fourier(PH, f(PH), max_harmonics=3)
    _, scale = normalisation(coef)
    coef[0] = 0.0
    coef = coef / scale
    with pytest.raises(InputError, match="doubles back"):
        margins.build(coef, n=256)
    out, cut, spread = rounding.round_turns(coef)
    rec = rounding.measure(coef, out, rounding.RADIUS, cut, spread)
    assert cut == 0 and rec is not None and rec.spread_fraction > 0.5  # the whole stroke doubles back
    pts = cyc.evaluate(out, PH)
    size = cyc.size(cyc.Cycle(coef, 1.0))
    # Opposite points of the two strokes (phase p and -p, away from the tips at 0 and pi) are now 2 R apart,
    # within 15 % (the last pass stops once no point lacks more than 5 % of R; the refit's ripple is the rest).
    far = (PH > 0.6) & (PH < np.pi - 0.6)
    gap = np.linalg.norm(pts[far] - pts[(-np.flatnonzero(far)) % len(PH)], axis=1) / size
    assert np.all(gap > 0.85 * 2 * rounding.RADIUS) and np.all(gap < 1.15 * 2 * rounding.RADIUS)
    assert rec.max_shift < 1.5 * rounding.RADIUS  # each stroke moved by about R: the smallest change
    # The band has room between the strokes now (alpha = 0.45 of a half-gap of R, less its smoothing); only the
    # two tips, where a stroke meets itself, keep to the floor (the learned cycle rounds them).
    b = margins.build(out, n=256, floor=default_config().turn_floor)
    w = np.minimum(b.inner, b.outer)
    assert np.all(w[(b.phase > 0.6) & (b.phase < np.pi - 0.6)] > 0.3 * rounding.RADIUS * size)
    assert w.min() >= 0.999 * default_config().turn_floor * size


@pytest.mark.slow
def test_a_noise_loop_at_a_pointed_tip_is_undone_and_the_tip_kept():
    cf = dm.extract_cycle(shapes.make_demo("teardrop", noise=0.005, seed=0), 100.0)
    with pytest.raises(InputError, match="tiny loop at a sharp turn"):
        dm.check_planar_simple(cf.cycle)
    _, scale = normalisation(cf.cycle.coef)
    coef = cf.cycle.coef.copy()
    coef[0] = 0.0
    coef = coef / scale
    out, cut, spread = rounding.round_turns(coef)
    assert cut >= 1
    dm.check_planar_simple(cyc.Cycle(out, 1.0))  # no crossing left
    before, after = cyc.evaluate(coef, PH), cyc.evaluate(out, PH)
    size = cyc.size(cyc.Cycle(coef, 1.0))
    assert after[:, 0].max() > before[:, 0].max() - 0.01 * size  # the tip (at x max) is kept, not cut off
    assert cyc.hausdorff(after, before) < 0.02 * size


@pytest.mark.slow
def test_cusps_and_a_spike_fit_with_a_recorded_rounding():
    # The heart with both cusps: the band thins to its floor there and the learned cycle rounds them.
    cf = dm.extract_cycle(shapes.make_demo("heart_cusps", noise=0.005, seed=0), 100.0)
    setup = prepare(cf.cycle, default_config(), "heart")
    assert setup.problem is not None
    # The teardrop's tip: a loop undone and its strokes spread, recorded where and by how much.
    cf = dm.extract_cycle(shapes.make_demo("teardrop", noise=0.005, seed=0), 100.0)
    setup = prepare(cf.cycle, default_config(), "teardrop")
    r = setup.rounding
    assert r is not None and r.loops_cut >= 1 and 0 < r.max_shift < 0.02
    assert abs(np.angle(np.exp(1j * r.phase))) < 2.0  # near the tip (phase 0 of the teardrop)
    assert "rounded by up to" in r.describe()


def test_a_rounded_cusp_is_refit_with_as_many_harmonics_as_it_needs():
    # The peer suite's heart with cusps (seed 105, 2 % period jitter): its cycle has 4 harmonics, so the
    # rounding's refit took 24, and at that length the series of the rounded bottom cusp rang into a
    # tiny loop again after every pass; the fit refused it ("the fit's rounding could not undo it").
    cf = dm.extract_cycle(shapes.make_demo("heart_cusps", loops=5, noise=0.005, seed=105), 100.0)
    _, scale = normalisation(cf.cycle.coef)
    coef = cf.cycle.coef.copy()
    coef[0] = 0.0
    coef = coef / scale
    assert cyc.n_harmonics(coef) * rounding._GROW < rounding._MIN_HARMONICS  # the refit starts at the floor
    out, cut, spread = rounding.round_turns(coef)
    k = cyc.n_harmonics(out)
    assert k > rounding._MIN_HARMONICS and spread > 0  # the harmonics grew
    dm.check_planar_simple(cyc.Cycle(out, 1.0))  # no crossing left
    # The same points refit at the floor's length still ring into a loop: the growth is what undid it.
    phase = 2 * np.pi * np.arange(2048) / 2048
    pts = cyc.evaluate(out, phase)
    short = cyc.basis(phase, rounding._MIN_HARMONICS)
    ringing = (short.T @ pts) / np.sum(short * short, 0)[:, None]
    with pytest.raises(InputError, match="tiny loop at a sharp turn"):
        dm.check_planar_simple(cyc.Cycle(ringing, 1.0))
    size = cyc.size(cyc.Cycle(coef, 1.0))  # the change is the spread's (strokes 2 % apart), no more
    assert cyc.hausdorff(cyc.evaluate(out, PH), cyc.evaluate(coef, PH)) < 1.5 * rounding.RADIUS * size
    prepare(cf.cycle, default_config(), "heart_cusps")  # and the fit takes it


def test_the_model_file_keeps_the_demo_loop_and_the_report_measures_against_it(tmp_path):
    m = testing.circle_model()
    demo = m.cycle.coef.copy()
    demo[1, 0] = 1.02  # the demo's loop, 2 % wider in x than the cycle the CPG learned
    rec = rounding.Rounding(radius=0.005, max_shift=0.01, phase=0.0, rms_shift=0.007, spread_fraction=0.1, loops_cut=0)
    m = m._replace(demo_coef=demo, meta={**m.meta, "info": {"rounding": rec._asdict()}})
    path = str(tmp_path / "m.npz")
    model_io.save(path, m)
    back = model_io.load(path)
    np.testing.assert_array_equal(back.demo_coef, demo)
    np.testing.assert_array_equal(back.cycle.coef, m.cycle.coef)
    learned = cyc.sample(m.cycle, 512)  # a CPG that follows the learned cycle exactly ...
    err = report.orbital_error(back, learned)
    size = cyc.size(cyc.Cycle(demo, 1.0))
    assert err["hausdorff"] == pytest.approx(0.02 / size, rel=0.02)  # ... is 2 % (of the x radius) off the demo's loop
    assert report.orbital_error(back._replace(demo_coef=None), learned)["hausdorff"] < 1e-4  # a 512-gon's chords
    assert rounding.describe(back.meta["info"]["rounding"]).startswith("rounded by up to 1.00% of the size")
    assert "not readable" in rounding.describe({"radius": "x"})


def test_a_figure_eight_and_loops_half_a_percent_apart_are_still_refused():
    eight = lambda p: np.stack([np.sin(p), np.sin(2 * p) / 2], -1)  # noqa: E731
    coef, _ = cyc.fit_fourier(PH, eight(PH), max_harmonics=4)
    with pytest.raises(InputError, match="crosses itself"):  # rounding runs first and leaves a true crossing alone
        prepare(cyc.Cycle(coef, 1.0), default_config(), "eight")
    coil = lambda p: np.stack([np.cos(2 * p) * (1 + 0.0087 * np.cos(p)), np.sin(2 * p) * (1 + 0.0087 * np.cos(p)),  # noqa: E731
                               0.5 * np.sin(p)], -1)  # two strands 0.50 % of the size apart
    coef, _ = cyc.fit_fourier(PH, coil(PH), max_harmonics=6)
    with pytest.raises(InputError, match="two distinct parts"):  # a contact is never spread apart
        prepare(cyc.Cycle(coef, 1.0), default_config(), "coil")


MOCAP = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "mocap")


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists(os.path.join(MOCAP, "humanoid3d_walk.npy")), reason="../shared/data/mocap not here")
def test_the_human_hip_knee_loop_is_learned_to_the_targets():
    # One gait cycle tiled 5 times, 0.5 % noise and a start-up transient, 30 Hz (benchmarks/fit_quality.py --corners):
    # refused before ("doubles back", strokes 0.004 % apart); learned with its spike's strokes spread to 1 %.
    a = np.load(os.path.join(MOCAP, "humanoid3d_walk.npy"))[:, [0, 1]]
    rng = np.random.default_rng(0)
    x = np.tile(a, (5, 1))
    size = np.linalg.norm(a.max(0) - a.min(0))
    off = rng.standard_normal(2)
    x = x + 0.3 * size * off / np.linalg.norm(off) * np.exp(-np.arange(len(x)) / (len(a) / 3.0))[:, None]
    x = x + 0.005 * size * rng.standard_normal(x.shape)
    res = fit.fit(x, 30.0, name="walk2d")
    assert res.model.demo_coef is not None and res.model.meta["info"]["rounding"]["spread_fraction"] > 0
    rep = report.check(res.model, grid=24, n_recovery=100)
    # The targets: nRMSE <= 0.5 %, Hausdorff <= 2 % (against the demo's loop), period within 1 %, every
    # displaced start recovered (measured: 0.15 %, 0.50 %, 0.02 %, 100 %).
    assert rep["orbital_nrmse"] <= 0.005 and rep["hausdorff"] <= 0.02 and rep["period_error"] <= 0.01
    assert rep["recovery"]["recovered_fraction"] == 1.0
