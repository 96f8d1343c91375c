"""Learned cycles: the demo's shape and period, and band starts that converge fast.

Tolerances are the issue's targets: orbital nRMSE <= 0.5 % and Hausdorff <= 2 %
of the cycle's size, period within 1 %, every start displaced 2-5 % along a
normal back within 1 % of the learned cycle inside 3 periods, median recovery
<= 10 % of the period (the seed's claim).
"""
import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import fit, report, shapes


def _check_targets(rep):
    assert rep["orbital_nrmse"] <= 0.005, rep["orbital_nrmse"]
    assert rep["hausdorff"] <= 0.02, rep["hausdorff"]
    assert rep["period_error"] <= 0.01, rep["period_error"]
    r = rep["recovery"]
    assert r["recovered_fraction"] == 1.0, r
    assert r["median"] <= 0.10, r
    assert rep["basin"]["converged_fraction_band"] >= 0.99, rep["basin"]
    # A stable limit cycle: every nontrivial Floquet multiplier inside the unit circle.
    assert max(rep["floquet_multipliers"]) < 1.0
    assert abs(rep["trivial_multiplier"] - 1.0) < 0.05


@pytest.mark.slow  # a full default fit: the fast lane's fits are small (test_fit_pinned pins the fit itself)
def test_heart_fixture_meets_targets(fitted_model_2d):
    _check_targets(report.check(fitted_model_2d, grid=32, n_recovery=100))


@pytest.mark.slow
@pytest.mark.parametrize("shape,base", [("ellipse", "hopf"), ("bean", "hopf"), ("bean", "vanderpol"), ("trefoil3d", "hopf")])
def test_shapes_meet_targets(shape, base):
    demo = shapes.make_demo(shape, seed=2)
    res = fit.fit(demo, 100.0, config=fit.default_config(base=base))
    rep = report.check(res.model, grid=32, n_tube=256, n_recovery=100)
    _check_targets(rep)
    # The demo's period in seconds is kept: the generator's loops average 2 s within the jitter.
    assert abs(res.model.period - 2.0) < 0.06


def test_units_do_not_matter():
    """Degrees or radians, offsets or not: normalised coordinates make the fit the same."""
    demo = shapes.make_demo("bean", seed=5)
    a = fit.fit(demo, 100.0, config=fit.default_config(width=32, steps=800)).model
    b = fit.fit(np.degrees(demo) + 40.0, 100.0, config=fit.default_config(width=32, steps=800)).model
    ra, rb = report.orbital_error(a, report.basin.reference_cycle(a)), report.orbital_error(b, report.basin.reference_cycle(b))
    assert abs(ra["orbital_nrmse"] - rb["orbital_nrmse"]) < 2e-4
    assert np.isclose(a.period, b.period)


def test_displaced_starts_sit_on_the_normals():
    """The refinement's starts are c(phi) + a N(phi) nu: distance a from the cycle, perpendicular to it."""
    import jax

    from cpgjax import margins, oscillators

    coef = np.zeros((3, 3))
    coef[1, 0], coef[2, 1] = 1.0, 1.0  # unit circle in the x-y plane of 3-D
    band = margins.build(coef, n=256)
    osc = oscillators.get("hopf")
    cfg = fit.default_config()
    tb = fit.build_tables(band, osc, osc.init(), cfg)
    x = np.asarray(fit.displaced(jax.random.PRNGKey(0), tb, 512, 0.02, 0.05))
    r_plane = np.hypot(x[:, 0], x[:, 1])
    offset = np.hypot(r_plane - 1.0, x[:, 2])  # distance to the unit circle
    assert np.all(offset >= 0.02 - 1e-5) and np.all(offset <= 0.05 + 1e-5)
    assert np.std(x[:, 2]) > 0.01  # both normal directions are used, not only the in-plane one


def test_b_phase_is_the_arc_length_phase_in_n_d_and_the_time_phase_in_2_d():
    """For D > 2 f1's targets sit on the base cycle at the arc-length phase: a circle run 3 x faster over
    the first half of the period gives that half 3/4 of B's angle; in 2-D, or with arc_phase 0, B's phase
    is the demo's time phase."""
    from cpgjax import margins, oscillators
    from cpgjax.fit.tube import base_phase

    m = 512
    phi = 2 * np.pi * np.arange(m) / m
    s = np.where(phi < np.pi, 1.5 * phi, 1.5 * np.pi + 0.5 * (phi - np.pi))  # the circle's angle: fast, then slow
    pts = np.stack([np.cos(s), np.sin(s), np.full(m, 0.2)], 1)
    dc = np.gradient(pts, phi, axis=0)
    ones = np.ones(m)
    band = margins.Band(phi, pts, dc, np.zeros_like(pts), np.zeros((m, 3, 2)), ones, ones, ones, ones, np.zeros((m, 1, 2)))
    theta = base_phase(band, 1.0)
    assert np.all(np.diff(theta) > 0) and theta[0] == phi[0] and 2 * np.pi - 0.02 < theta[-1] < 2 * np.pi
    assert abs(theta[m // 2] - 1.5 * np.pi) < 0.02  # the fast half: 3/4 of the length (1/2 of the time)
    np.testing.assert_array_equal(base_phase(band, 0.0), phi)
    np.testing.assert_array_equal(base_phase(band._replace(c=pts[:, :2], dc=dc[:, :2]), 1.0), phi)  # 2-D
    # The tables' on-cycle forward targets (u = 0) are the base cycle at theta.
    circle = np.zeros((3, 3))
    circle[1, 0], circle[2, 1] = 1.0, 1.0
    osc = oscillators.get("hopf")
    b3 = margins.build(circle, n=256)
    tb = fit.build_tables(b3, osc, osc.init(), fit.default_config())
    want = oscillators.margin(osc, osc.init(), base_phase(b3, 1.0), 0.0)
    np.testing.assert_allclose(np.asarray(tb.base_pts)[:, len(np.asarray(tb.base_rho)) // 2], want, atol=1e-5)


def test_nd_offsets_die_out_within_half_widths_and_turn_radii_of_travel():
    """decay_limit: tau, or less, so that an offset decays within decay_travel half-widths and decay_turn
    radii of curvature of travel; the N-D sampler's velocity targets only ever pull harder towards the
    cycle with it, and not at all differently on the cycle."""
    import jax

    from cpgjax import margins, oscillators
    from cpgjax.fit.tube import decay_limit, sample

    cfg = fit.default_config(fine=True)
    phi = np.array([0.3, 2.0])
    dc = 3 * np.stack([-np.sin(3 * phi), np.cos(3 * phi), np.zeros(2)], 1)  # a unit circle run 3 x per period
    ddc = -9 * np.stack([np.cos(3 * phi), np.sin(3 * phi), np.zeros(2)], 1)  # speed 3, radius of curvature 1
    tau = np.asarray(decay_limit(np.full(2, 0.25), np.array([0.05, 3.0]), dc, ddc, cfg))
    np.testing.assert_allclose(tau, [2 * 0.05 / 3, 0.4 * 1 / 3], rtol=1e-6)  # travel limits the thin one, the turn the wide one
    off = cfg._replace(decay_travel=0.0, decay_turn=0.0)
    np.testing.assert_allclose(np.asarray(decay_limit(np.full(2, 0.25), np.array([0.05, 3.0]), dc, ddc, off)), 0.25)
    plain = fit.default_config()  # the limits apply only to the fine training
    coef = cyc.fit_fourier(np.linspace(0, 2 * np.pi, 400, endpoint=False),
                           shapes.trefoil3d(np.linspace(0, 2 * np.pi, 400, endpoint=False)), 8)[0]
    from cpgjax.fit.tube import normalisation

    _, scale = normalisation(coef)
    coef = coef.copy()
    coef[0] = 0.0
    osc = oscillators.get("hopf")
    tb = fit.build_tables(margins.build(coef / scale, n=256), osc, osc.init(), cfg)
    key = jax.random.PRNGKey(1)
    x, _, v = (np.asarray(a) for a in sample(key, tb, 2048, cfg, 1.0))
    x0, _, v0 = (np.asarray(a) for a in sample(key, tb, 2048, off, 1.0))
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(v0, np.asarray(sample(key, tb, 2048, plain, 1.0)[2]))
    traced = jax.jit(lambda k, fine: sample(k, tb, 2048, plain, 1.0, fine)[2])  # one program draws both kinds
    # jit fuses the arithmetic differently: float32 rounding of values up to ~3, a few ulps
    np.testing.assert_allclose(np.asarray(traced(key, True)), v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(traced(key, False)), v0, rtol=1e-5, atol=1e-5)
    i = np.asarray(jax.random.randint(jax.random.split(key, 5)[0], (2048,), 0, 256))
    delta = x - np.asarray(tb.c)[i]
    on = np.linalg.norm(delta, axis=1) < 1e-7
    np.testing.assert_allclose(v[on], v0[on], atol=1e-6)
    pull = np.sum(delta * (v - v0), 1)  # < 0: towards the cycle
    assert on.any() and np.all(pull <= 1e-6) and np.mean(pull < -1e-6) > 0.05, np.mean(pull < -1e-6)


def test_spread_first_layer_puts_f1s_units_at_many_scales():
    """Unit j's input weights times finest^(j / (width - 1)), its switch within reach of the origin, the
    rest of the map as init made it; finest 1 leaves it alone."""
    import jax

    from cpgjax.maps import mlp

    p = mlp.init(jax.random.PRNGKey(0), 3, 3, 16)
    q = mlp.spread_first_layer(p, jax.random.PRNGKey(1), 30.0)
    ratio = np.asarray(q["Dense_0"]["kernel"]) / np.asarray(p["Dense_0"]["kernel"])
    np.testing.assert_allclose(ratio, np.broadcast_to(30.0 ** (np.arange(16) / 15), (3, 16)), rtol=1e-5)
    norm = np.linalg.norm(np.asarray(q["Dense_0"]["kernel"]), axis=0)
    b = np.asarray(q["Dense_0"]["bias"])
    assert np.all(np.abs(b) <= 1.5 * norm + 1e-6) and np.std(b / norm) > 0.3  # spread, not all at the origin
    for name in ("Dense_1", "Dense_2"):
        for k in ("kernel", "bias"):
            np.testing.assert_array_equal(np.asarray(q[name][k]), np.asarray(p[name][k]))
    assert mlp.spread_first_layer(p, jax.random.PRNGKey(1), 1.0) is p


@pytest.mark.slow
def test_closed_loop_refinement_recovers_displaced_starts():
    """Drums3 (6-D) with the tube as narrow in every normal direction as in its worst one
    (aniso=False), B's time phase (arc_phase=0) and no retry (a retry comes first by default):
    the open-loop fit leaves displaced starts escaping; refinement brings all back. (With the
    default arc-length phase this case passes open-loop, so it would not reach refinement.)"""
    from tests.conftest import iflow_demo

    demo = iflow_demo("Drums", 3)
    res = fit.fit(demo, 100.0, name="Drums3", config=fit.default_config(aniso=False, retries=0, arc_phase=0.0))
    import threading

    # The compile-ahead thread is done when fit returns: a process exiting under it would abort.
    assert not any(t.name == "cpgjax-fit-compile" and t.is_alive() for t in threading.enumerate())
    info = res.model.meta["info"]["refine"]
    assert info is not None and info["recovered_before"] < 1.0, info  # the case does fail open-loop
    assert info["kept"] and info["recovered_after"] == 1.0, info
    # The fit's own shape measure of the kept attempt is the report's (same units, same cycle).
    kept = info["attempts"][info["kept_attempt"]]
    assert kept["recovered"] == 1.0 and kept["median"] <= fit.REFINE_MEDIAN, info
    # A short attempt comes first exactly where few starts fail open-loop.
    short_first = info["attempts"][0]["steps"] == fit.default_config().refine_short
    assert short_first == (info["recovered_before"] >= fit.REFINE_SHORT_FROM), info
    assert kept["nrmse"] <= max(fit.REFINE_MAX_NRMSE, info["nrmse_before"]), info
    rep = report.check(res.model, grid=32, n_tube=256, n_recovery=200)
    np.testing.assert_allclose(kept["nrmse"], rep["orbital_nrmse"], rtol=0.02)
    assert rep["recovery"]["recovered_fraction"] == 1.0, rep["recovery"]
    assert rep["recovery"]["median"] <= 0.10, rep["recovery"]
    assert rep["orbital_nrmse"] <= 0.005 and rep["hausdorff"] <= 0.02, rep
    assert rep["period_error"] <= 0.01, rep["period_error"]
    off = fit.fit(demo, 100.0, name="Drums3", config=fit.default_config(aniso=False, refine_steps=0, arc_phase=0.0)).model
    assert off.meta["info"]["refine"] is None


def test_an_nd_fit_that_every_training_cuts_trains_once_more_fine():
    """fine_retried: only a D > 2 fit whose every training so far missed its check with its cycle more
    than cut_retry of the size off trains once more, with cfg.fine, as the next retry, and says so;
    a passing fit, a shallower cut in any training, a 2-D fit or cut_retry 0 train nothing."""
    import jax

    from cpgjax import demonstration
    from cpgjax.fit import pipeline
    from cpgjax.fit.training import train_program

    cfg = fit.default_config(width=16, steps=100, batch=128, refine_check=20, polish_above=0.0)
    cf = demonstration.extract_cycle(shapes.make_demo("trefoil3d", seed=4), 100.0)
    setup = pipeline.prepare(cf.cycle, cfg, "trefoil3d")
    key = jax.random.PRNGKey(0)
    own = train_program(setup.problem, cfg)
    first = pipeline.trained(key, setup, cfg, own, "t")
    cut = first._replace(check=fit.CheckRecord(20, 1.0, 0.06, 0.087))  # as walk3d's plain trainings: 8.7 % off
    shallow = cut._replace(check=cut.check._replace(gap=0.03))
    passing = cut._replace(check=cut.check._replace(gap=0.01))
    flat = setup._replace(problem=setup.problem._replace(tb=setup.problem.tb._replace(c=setup.problem.tb.c[:, :2])))
    for best, fits, s, c in ((passing, [passing], setup, cfg), (cut, [cut, shallow], setup, cfg), (cut, [cut], flat, cfg),
                             (cut, [cut], setup, cfg._replace(cut_retry=0.0)), (cut, [cut], setup, cfg._replace(fine=True))):
        numbered = [(r, key, f) for r, f in enumerate(fits)]
        assert pipeline.fine_retried(best, 0, numbered, key, s, c, own, "t") == (best, 0, numbered, None, None)
    best, kept, fits, r, (fine_cfg, program) = pipeline.fine_retried(cut, 0, [(0, key, cut), (1, key, cut)], key, setup, cfg, own, "t")
    assert r == 2 and [f[0] for f in fits] == [0, 1, 2] and fine_cfg == cfg._replace(fine=True)
    assert program is own  # the fit's own program trains it: fine is an argument of its loop, nothing compiles
    from cpgjax.fit.training import train

    leaves = lambda mp: [np.asarray(x) for x in jax.tree_util.tree_leaves(mp)]  # noqa: E731
    shared = leaves(train(key, setup.problem, fine_cfg, own)[0])
    assert all(np.array_equal(a, b) for a, b in zip(shared, leaves(train(key, setup.problem, fine_cfg, train_program(setup.problem, fine_cfg))[0])))
    assert not all(np.array_equal(a, b) for a, b in zip(shared, leaves(train(key, setup.problem, cfg, own)[0])))
    assert fits[2][1] is not key and fits[2][2].check is not None
    assert kept == (2 if fits[2][2].check.score() > cut.check.score() else 0) and best is fits[kept][2]


@pytest.mark.slow
def test_a_fit_that_cuts_a_tight_bend_is_mended():
    """Drums4 at seed 3 with B's time phase (arc_phase=0): the open-loop fit cuts the demo's
    tightest bend (Hausdorff ~5-8 % of the size, 98.5 % of displaced starts recovering). The fit's
    check sees it and trains again and, where that is not enough, refines towards the demo cycle;
    what it keeps passes the full report. (The default arc-length phase fits it at once.)"""
    from tests.conftest import iflow_demo

    res = fit.fit(iflow_demo("Drums", 4), 100.0, name="Drums4", seed=3, config=fit.default_config(arc_phase=0.0))
    info = res.model.meta["info"]
    assert info["retries"] is not None and not fit.CheckRecord(**info["retries"]["fits"][0]["check"]).passes()
    assert fit.CheckRecord(**info["check"]).passes() and fit.check_warning(info, "d") is None
    rep = report.check(res.model, grid=32, n_tube=256, n_recovery=200)
    assert rep["recovery"]["recovered_fraction"] == 1.0 and rep["recovery"]["median"] <= 0.10, rep["recovery"]
    assert rep["orbital_nrmse"] <= 0.005 and rep["hausdorff"] <= 0.02, rep
    assert rep["period_error"] <= 0.01, rep["period_error"]


@pytest.mark.slow
def test_directional_tube_attracts_displaced_starts_open_loop():
    """Drums3 (6-D) as fitted by default: its tube is narrow only on some sides (a tight bend, a
    near pass), so with the directional reach the open-loop fit alone brings every displaced
    start back, where the isotropic tube needs refinement (the test above)."""
    from tests.conftest import iflow_demo

    res = fit.fit(iflow_demo("Drums", 3), 100.0, name="Drums3")
    assert res.model.meta["info"]["refine"] is None
    ck = res.model.meta["info"]["check"]  # the fit's own check, as `cpgjax fit` reads it (no warning here)
    assert ck["recovered"] == 1.0 and ck["gap"] <= fit.CHECK_GAP and fit.check_warning(res.model.meta["info"], "d") is None
    assert res.model.meta["info"]["retries"] is None  # passed: no second training
    rep = report.check(res.model, grid=32, n_tube=256, n_recovery=200)
    assert rep["recovery"]["recovered_fraction"] == 1.0, rep["recovery"]
    assert rep["recovery"]["median"] <= 0.10, rep["recovery"]
    assert rep["orbital_nrmse"] <= 0.005 and rep["hausdorff"] <= 0.02, rep
    assert rep["period_error"] <= 0.01, rep["period_error"]


def test_compile_ahead_prepares_the_check_and_a_refinement_program_refines():
    """The background compile of a fit leaves the period's rollout and the check's sweep compiled;
    a refinement program built for the stand-in's shapes refines the real maps."""
    import jax

    from cpgjax import demonstration, margins, oscillators
    from cpgjax.basin import engine

    cfg = fit.default_config(width=16, steps=50, refine_steps=3, refine_batch=8, batch=64, refine_check=20)
    cf = demonstration.extract_cycle(shapes.make_demo("trefoil3d", seed=4), 100.0)
    center, scale = fit.normalisation(cf.cycle.coef)
    coef = cf.cycle.coef.copy()
    coef[0] = 0.0
    band = margins.build(coef / scale, n=cfg.n_phase)
    osc = oscillators.get("hopf")
    bp = osc.init()
    t_base = osc.period(bp)
    pr = fit.build_problem(band, osc, bp, cfg, t_base / 200, 2 * np.pi / t_base)
    make_model = fit.model_builder(cf.cycle, band, osc, bp, t_base / 200, 2 * np.pi / t_base, center, scale)
    early = fit.CompileAhead(pr, cfg, make_model)
    early.cancel()  # at once: the pieces not yet started are skipped, and close() returns
    early.close()
    assert not early.alive() and early.wait("check") is None
    ahead = fit.CompileAhead(pr, cfg, make_model)
    assert ahead.wait("period") is None and ahead.stand_in is not None
    ahead.wait("check")  # the last piece: everything is compiled once it is
    ahead.close()
    assert not ahead.alive()
    m = report.normalised(ahead.stand_in)
    st = engine.setup(m, cfg.refine_check, duration=3 * m.period, **report.RECOVERY_SWEEP)
    assert st.compiled() >= 1
    from cpgjax.maps import mlp

    program = fit.refine_program(pr, cfg, ahead.maps)

    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    maps = {"forward": mlp.init(k1, 3, 3, cfg.width), "backward": mlp.init(k2, 3, 3, cfg.width)}
    learned = cyc.sample(m.cycle, 512)
    out, (first, last) = fit.refine(jax.random.PRNGKey(1), pr, cfg, maps, learned, program)
    assert np.all(np.isfinite(first + last))
    changed = jax.tree_util.tree_map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))), out, maps)
    assert all(jax.tree_util.tree_leaves(changed))
    # Two segments of the same program; a step size 10^4 too large makes the tube-flow loss explode
    # in the second, and the attempt stops there (no maps) instead of running on.
    out, (first, last) = fit.refine(jax.random.PRNGKey(1), pr, cfg, maps, learned, program, steps=6)
    assert out is not None
    out, (first, last) = fit.refine(jax.random.PRNGKey(1), pr, cfg, maps, learned, program, lr_scale=1e4,
                                    steps=6)
    assert out is None and not last[1] <= fit.REFINE_ABORT * first[1], (first, last)


def test_refinement_schedule_is_optax_warmup_cosine():
    """The traced schedule that lets one compiled segment serve attempts of any length follows
    optax's warmup_cosine_decay_schedule (warm-up over a tenth, decay to a tenth of the peak)."""
    import optax

    for total in (90, 450, 3):
        ref = optax.warmup_cosine_decay_schedule(0.0, 1e-3, max(1, total // 10), total, 1e-4)
        steps = np.arange(total)
        np.testing.assert_allclose(np.asarray(fit.refine_lr(steps, total, 1e-3)), np.asarray(ref(steps)), rtol=1e-5,
                                   atol=1e-9)
    assert fit.refine_lengths(fit.default_config()) == (90, 90)
    assert fit.refine_lengths(fit.default_config(refine_steps=3)) == (3, 3)
    assert fit.refine_lengths(fit.default_config(refine_short=0)) == (0, 450)


def test_the_training_program_is_adam_over_the_same_batches_in_stretches():
    """TrainProgram draws step t + 1's batch beside step t's gradient and runs in stretches of steps
    that the training and each polish half share: the maps are those of optax.adam at the
    warm-up-cosine schedule over batches drawn one per step, to the bit (2-D, where nothing else
    differs), in one stretch or several; a tube with more than its centre line moved is refused."""
    import jax
    import optax

    from cpgjax.fit import pipeline
    from cpgjax.fit.training import TrainProgram, chunk_length, polish_config, schedule, tube_loss
    from cpgjax.maps import mlp

    cfg = fit.default_config(width=8, steps=120, batch=64, polish_steps=80)
    assert chunk_length(cfg) == 120  # gcd(120, 40) = 40 < MIN_CHUNK: the training's own steps
    assert chunk_length(cfg._replace(steps=3000, polish_steps=1000)) == 500
    assert chunk_length(cfg._replace(steps=3000, polish_above=0.0)) == 3000
    from cpgjax import demonstration

    cf = demonstration.extract_cycle(shapes.make_demo("bean", loops=3, seed=1), 100.0)
    pr = pipeline.prepare(cf.cycle, cfg, "bean").problem
    k1, k2, kd = jax.random.split(jax.random.PRNGKey(3), 3)
    maps = {"forward": mlp.init(k1, 2, 2, cfg.width), "backward": mlp.init(k2, 2, 2, cfg.width)}

    tx = optax.adam(optax.warmup_cosine_decay_schedule(0.0, cfg.lr, cfg.steps // 10, cfg.steps, cfg.lr * 0.01))

    @jax.jit
    def plain(mp, key):
        def body(carry, k):
            mp, st = carry
            batch = fit.sample(k, pr.tb, cfg.batch, cfg, pr.base_radius)
            loss, g = jax.value_and_grad(lambda m: tube_loss(pr, cfg, m, batch))(mp)
            u, st = tx.update(g, st, mp)
            return (optax.apply_updates(mp, u), st), loss

        (mp, _), losses = jax.lax.scan(body, (mp, tx.init(mp)), jax.random.split(key, cfg.steps))
        return mp, losses

    ref, losses = plain(maps, kd)
    leaves = lambda m: [np.asarray(a) for a in jax.tree_util.tree_leaves(m)]  # noqa: E731
    for chunk in (None, 40):
        out, loss = TrainProgram(pr, cfg, chunk)(maps, kd)
        for a, b in zip(leaves(out), leaves(ref)):
            np.testing.assert_array_equal(a, b)
        assert np.isclose(float(loss), float(np.mean(np.asarray(losses)[-100:])), rtol=1e-6)
    # The polish's halves run on the same program, at their own schedule.
    half = polish_config(cfg)
    lr = np.asarray(schedule(half))
    assert len(lr) == 40 and lr[0] == 0.0 and np.isclose(lr.max(), cfg.polish_lr, rtol=0.05)
    with pytest.raises(ValueError, match="centre line"):
        TrainProgram(pr, cfg)(maps, kd, pr.tb._replace(w_in=pr.tb.w_in * 2))
    with pytest.raises(ValueError, match="the steps, the learning rate and fine"):
        TrainProgram(pr, cfg)(maps, kd, None, cfg._replace(batch=32))
    # A length the stretch does not divide trains in a stretch of its own, compiled once.
    prog = TrainProgram(pr, cfg)
    a, _ = prog(maps, kd, None, half)
    b, _ = prog(maps, kd, None, half)
    assert list(prog._others) == [40]
    for x, y in zip(leaves(a), leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_the_polish_moves_the_tube_against_the_learned_cycles_offset():
    """learned_offset is the normal part of the offset from the tube's centre to the learned cycle
    (a cycle 1 % wider: 1 % outward everywhere; the same cycle started later in phase: none), and
    moved shifts the centre line and its phase derivatives by minus that offset, low-passed."""
    from cpgjax import margins, oscillators

    coef = np.zeros((5, 3))
    coef[1, 0], coef[2, 1], coef[4, 2] = 1.0, 0.6, 0.2  # an ellipse, bent out of its plane by a second harmonic
    band = margins.build(coef, n=256)
    osc = oscillators.get("hopf")
    tb = fit.build_tables(band, osc, osc.init(), fit.default_config())
    c = np.asarray(tb.c, np.float64)
    phi = 2 * np.pi * np.arange(512) / 512
    wide = cyc.evaluate(coef * np.array([1.01, 1.01, 1.0]), phi)  # x and y 1 % wider
    off = fit.learned_offset(tb, wide)
    frame = np.asarray(tb.frame, np.float64)
    want = np.einsum("mdk,mk->md", frame, np.einsum("mdk,md->mk", frame, cyc.evaluate(coef * [0.01, 0.01, 0.0], band.phase)))
    np.testing.assert_allclose(off, want, atol=2e-4)  # within the learned cycle's sampling (1/512 of the period)
    later = cyc.evaluate(coef, phi + 0.3)  # the same loop, its row 0 0.3 rad on (within the search window)
    assert np.abs(fit.learned_offset(tb, later)).max() < 2e-4
    assert np.abs(np.sum(np.asarray(tb.dc) * off, 1)).max() < 1e-5  # normal: no tangential part
    h = np.zeros((5, 3))
    h[3, 0] = 0.01  # a second-harmonic offset, 1 % in x
    harmonic = cyc.evaluate(h, band.phase)
    mv = fit.moved(tb, harmonic, harmonics=2)
    np.testing.assert_allclose(np.asarray(mv.c), c - harmonic, atol=1e-6)
    np.testing.assert_allclose(np.asarray(mv.dc), np.asarray(tb.dc) - cyc.evaluate(h, band.phase, 1), atol=1e-5)
    np.testing.assert_allclose(np.asarray(mv.ddc), np.asarray(tb.ddc) - cyc.evaluate(h, band.phase, 2), atol=1e-4)
    np.testing.assert_allclose(np.asarray(fit.moved(tb, harmonic, harmonics=1).c), c, atol=1e-6)  # above the cut: dropped
    assert np.array_equal(np.asarray(mv.frame), np.asarray(tb.frame)) and np.array_equal(np.asarray(mv.w_in), np.asarray(tb.w_in))


@pytest.mark.slow  # three short fits, ~9 s of training on both cores: the fast lane's timing-sensitive stream tests share them
def test_a_fit_off_the_demo_by_more_than_the_target_trains_on():
    """A fit that passes its check with its cycle over polish_above (0.5 %) off the demo's trains on
    (cpgjax.fit.polish), and keeps the result only where it passes again and comes closer; under
    the threshold it does not train on. A short training (600 steps, 16 units) ends 0.53 % off on
    this ellipse; 300 more steps (two halves) bring it to 0.17 %, so the margin to either side is wide."""
    from cpgjax import demonstration

    x = demonstration.validate(shapes.make_demo("ellipse", loops=4, noise=0.005, seed=3))
    cf = demonstration.extract_cycle(x, 100.0, "ellipse")
    small = dict(width=16, steps=600, polish_steps=300, polish_above=0.005)
    plain = fit.fit_cycle(cf, 100.0, config=fit.default_config(**{**small, "polish_above": 0.0}), seed=0).model
    assert plain.meta["info"]["polish"] is None
    before = report.check(plain, grid=8, n_tube=64, n_recovery=20)["orbital_nrmse"]
    assert before > 0.005
    res = fit.fit_cycle(cf, 100.0, config=fit.default_config(**small), seed=0).model
    rec = res.meta["info"]["polish"]
    assert rec["steps"] == 300 and rec["kept"], rec
    # Two halves: the first at the same tube (0.53 -> 0.24 %), the second against the offset the cycle
    # then has (the RMS distance the nRMSE measures, the same to within its tangential part and the
    # rounding of 512 samples), which takes it further (0.17 %; 150 more steps at the same tube: 0.20 %).
    assert rec["halves"] == 2 and rec["nrmse_after"] < rec["nrmse_half"] < rec["nrmse_before"], rec
    assert 0.7 * rec["nrmse_half"] < rec["offset"] < 1.3 * rec["nrmse_half"], rec
    assert abs(rec["nrmse_before"] - before) < 1e-3 * before
    assert rec["nrmse_after"] < 0.5 * rec["nrmse_before"]
    assert fit.CheckRecord(**rec["check"]).passes() and res.meta["info"]["check"] == rec["check"]
    after = report.check(res, grid=8, n_tube=64, n_recovery=20)["orbital_nrmse"]
    assert abs(after - rec["nrmse_after"]) < 1e-3 * after
    assert not np.array_equal(np.asarray(res.params.backward["Dense_0"]["kernel"]),
                              np.asarray(plain.params.backward["Dense_0"]["kernel"]))
    high = fit.fit_cycle(cf, 100.0, config=fit.default_config(**{**small, "polish_above": 0.01}), seed=0).model
    assert high.meta["info"]["polish"] is None



@pytest.mark.slow  # one short fit (~4 s)
def test_where_the_moved_tube_misses_the_check_the_first_half_is_kept(monkeypatch):
    """Where the second half's maps miss the check (here: the tube moved by 30 x the offset, ~8 % of
    the size, so the cycle lands that far off the demo's), the first half's maps alone are checked and
    kept where they pass and came closer."""
    from cpgjax import demonstration
    from cpgjax.fit import polish

    x = demonstration.validate(shapes.make_demo("ellipse", loops=4, noise=0.005, seed=3))
    cf = demonstration.extract_cycle(x, 100.0, "ellipse")
    real = polish.moved
    monkeypatch.setattr(polish, "moved", lambda tb, offset, harmonics: real(tb, 30.0 * offset, harmonics))
    res = fit.fit_cycle(cf, 100.0, config=fit.default_config(width=16, steps=600, polish_steps=300), seed=0).model
    rec = res.meta["info"]["polish"]
    assert rec["kept"] and rec["halves"] == 1, rec
    assert rec["nrmse_after"] < rec["nrmse_before"] and abs(rec["nrmse_after"] - rec["nrmse_half"]) < 0.05 * rec["nrmse_half"]
    assert fit.CheckRecord(**rec["check"]).passes() and res.meta["info"]["check"] == rec["check"]

def test_cycle_gap_and_the_fit_warning():
    """The fit's shape gap is the Hausdorff distance of the two sampled cycles; the CLI's warning
    line appears exactly where the fit's own check misses a target."""
    phi = np.linspace(0, 2 * np.pi, 512, endpoint=False)
    c = np.stack([np.cos(phi), np.sin(phi)], 1)
    bent = c.copy()
    bent[100:140] *= 0.9  # a stretch pulled 0.1 towards the centre
    assert fit.cycle_gap(c, c, 2.0) == pytest.approx(0.0, abs=1e-7)
    assert fit.cycle_gap(c, bent, 2.0) == pytest.approx(0.1 / 2.0, rel=0.05)  # that stretch's gap, of size 2
    good = {"check": {"starts": 200, "recovered": 1.0, "median": 0.06, "gap": 0.01}}
    assert fit.check_warning(good, "d") is None and fit.check_warning({"check": None}, "d") is None
    for bad in ({"recovered": 0.985}, {"gap": 0.048}):
        line = fit.check_warning({"check": dict(good["check"], **bad)}, "Drums4.npy")
        assert line.startswith("warning: Drums4.npy: ") and "--seed" in line and "\n" not in line
    # Fits and refinement candidates are ordered by the check: passing first, then the shape kept,
    # then recovery: a cycle that stalls at a fixed point 80 % of the size off, which every start
    # reaches, ranks below one 3 % off that leaves starts behind, and so does a cut 8.7 % deep.
    ck = good["check"]
    score = lambda c: fit.CheckRecord(**c).score()  # noqa: E731
    refine_score = lambda c: fit.CheckRecord(**c).refine_score()  # noqa: E731
    assert score(ck) > score(dict(ck, gap=0.03)) > score(dict(ck, gap=0.03, recovered=0.99))
    assert refine_score(ck) > refine_score(dict(ck, recovered=0.995, median=0.05))
    assert refine_score(ck) > refine_score(dict(ck, median=0.07))
    stalled = dict(ck, gap=0.83, median=1.1)
    assert score(dict(ck, gap=0.03, recovered=0.97)) > score(stalled) and score(stalled) > score(dict(stalled, gap=0.9))
    assert refine_score(dict(ck, gap=0.03, recovered=0.97)) > refine_score(stalled)
    assert score(dict(ck, gap=0.11, recovered=0.94)) > score(stalled)  # of two lost shapes, the nearer
    assert score(dict(ck, gap=0.03, recovered=0.995)) > score(dict(ck, gap=0.087))
    # The check's recovery quantiles: starts that never recover (inf) keep them inf, never nan.
    from cpgjax.report import quantile

    t = np.array([0.06, 0.08, np.inf, np.inf, np.inf])
    assert quantile(t, 0.5) == np.inf and quantile(t[:2], 0.5) == pytest.approx(0.07)
