"""`cpgjax bench peers`: the measures, the AFO pool, the DMP wrapper, and the --quick suite end to end."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration, fit, shapes
from cpgjax.bench import afo, dmp, metrics, peers, report
from cpgjax.cli import main


def _circle(r=1.0, n=512, phase0=0.0, center=(0.0, 0.0)):
    t = phase0 + 2 * np.pi * np.arange(n) / n
    return np.stack([center[0] + r * np.cos(t), center[1] + r * np.sin(t)], 1)


def _circle_cycle(r=1.0):
    coef = np.zeros((3, 2))
    coef[1, 0] = r  # a_1 cos
    coef[2, 1] = r  # b_1 sin
    return cyc.Cycle(coef=coef, period=1.0)


# ---------------------------------------------------------------- metrics

def test_orbital_matches_the_report_definition():
    ref = _circle_cycle()
    size = cyc.size(ref)  # 2 sqrt 2
    same = metrics.orbital(_circle(n=777, phase0=0.3), ref)
    assert same["nrmse"] < 1e-4 and same["hausdorff"] < 1e-4
    # A circle 1 % of the radius larger: every point 0.01 off (polyline chords add < 1e-5).
    big = metrics.orbital(_circle(1.01), ref)
    assert big["nrmse"] == pytest.approx(0.01 / size, rel=2e-3)
    assert big["hausdorff"] == pytest.approx(0.01 / size, rel=2e-3)


def test_frechet_and_dtw_ignore_start_and_sampling_but_see_shape():
    ref = _circle_cycle()
    size = cyc.size(ref)
    same = metrics.frechet_dtw(_circle(n=333, phase0=1.7), ref)
    # Resampled to 200 points by arc length: the two point sets differ by at most the spacing (~3 % of r).
    assert same["frechet"] < 0.035 / size and same["dtw"] < 0.02 / size
    shifted = metrics.frechet_dtw(_circle(n=333, center=(0.05, 0.0)), ref)
    assert shifted["frechet"] == pytest.approx(0.05 / size, rel=0.1)
    assert shifted["dtw"] > 5 * same["dtw"]


def test_distance_to_cycle_is_close_to_the_polyline_distance():
    rng = np.random.default_rng(0)
    c = _circle(n=64)
    pts = rng.uniform(-1.5, 1.5, (500, 2))
    exact = cyc.polyline_distance(pts, c)
    approx = metrics.distance_to_cycle(pts[None], c)[0]
    # Nearest vertex of the 8x-upsampled polyline: at most half a sub-segment (~0.006) too far.
    assert np.all(approx >= exact - 1e-12) and np.max(approx - exact) < 0.007


def test_recovery_time_and_returns():
    dt, period, tol = 0.01, 1.0, 0.1
    n = 301  # 3 periods
    dist = np.full((3, n), 0.05)
    dist[0, :20] = 0.5  # leaves the band for good after step 19: time 0.20 T
    dist[1, :] = 0.5  # never back
    dist[2, 270:] = 0.5  # back early but out again at the end: not returned (hold 0.5 T)
    ret, t = metrics.recovery(dist, dt, period, tol, hold=0.5)
    assert ret.tolist() == [True, False, False]
    assert t[0] == pytest.approx(0.20) and np.isinf(t[1]) and np.isinf(t[2])
    s = metrics.summarise_recovery(ret, t, np.array([0.02, 0.02, 0.05]))
    assert s["2%"]["returned_fraction"] == 0.5 and s["5%"]["returned_fraction"] == 0.0 and not s["all_returned"]


def test_perturbations_are_normal_pushes_of_the_given_sizes():
    demo = shapes.make_demo("bean", noise=0.0, jitter=0.0, transient=0.0)
    cf = demonstration.extract_cycle(demo, 100.0)
    norm = metrics.Normaliser(*fit.normalisation(cf.cycle.coef))
    p = metrics.perturbations(cf.cycle, norm, (0.02, 0.1), phases=4)
    assert len(p.magnitude) == 2 * 4 * 2
    size_n = cyc.size(norm.to(cyc.sample(cf.cycle, 512)))
    push_n = np.linalg.norm(p.delta / norm.scale, axis=1)
    np.testing.assert_allclose(push_n, p.magnitude * size_n, rtol=1e-9)
    tan = cyc.evaluate(cf.cycle, p.phase, 1) / norm.scale
    cosang = np.sum(tan * p.delta / norm.scale, 1) / (np.linalg.norm(tan, axis=1) * push_n)
    assert np.max(np.abs(cosang)) < 1e-9  # along a normal (in normalised coordinates)


# ---------------------------------------------------------------- the AFO pool

def test_afo_learns_the_frequency_of_a_sine():
    """One adaptive Hopf oscillator told a period 20 % too short learns the sine's own to within 1 %.

    Righetti et al. (2006) prove the frequency converges for the Hopf AFO; it is slow at eps = 0.3 (the
    default): measured on this signal, 13 % off after 42 s of learning, 4 % after 83 s, 0.01 % after 167 s and
    1e-6 from 250 s on. 240 estimated periods (200 s) leave a margin of ~100x on the 1 % tolerance, while a
    pool that did not learn keeps its 20 % error.
    """
    rate, f = 100.0, 1.0
    t = np.arange(int(220 * rate)) / rate  # 220 s: learning (240 estimated periods = 200 s) never repeats it
    x = np.stack([np.sin(2 * np.pi * f * t), 0.5 * np.cos(2 * np.pi * f * t)], 1)
    m = afo.learn(x, rate, period=1.0 / (1.2 * f), config=afo.AFOConfig(oscillators=1, learn_periods=240))
    assert abs(m.period * f - 1.0) < 0.01
    # And it plays the sine back: the free run's loop within 2 % of the size (amplitude learning is Hebbian).
    k = int(round(m.period / m.dt))
    _, _, q = afo.rollout(m, 2 * k)
    ref = cyc.Cycle(coef=np.array([[0.0, 0.0], [0.0, 0.5], [1.0, 0.0]]), period=1.0)
    assert metrics.orbital(q[k:], ref)["nrmse"] < 0.02


def test_afo_pool_reproduces_harmonics_and_push_moves_the_output_exactly():
    rate = 200.0
    t = np.arange(int(60 * rate)) / rate
    w = 2 * np.pi / 1.0
    x = np.stack([np.sin(w * t) + 0.3 * np.cos(2 * w * t), np.cos(w * t) - 0.2 * np.sin(3 * w * t)], 1)
    # 150 periods: the 60 s recording, then its whole periods repeated (seamlessly: it is exactly periodic).
    # Measured: nRMSE 0.7 % (60 periods, no repetition: 2.7 %; the frequencies are still settling).
    m = afo.learn(x, rate, period=1.0, config=afo.AFOConfig(oscillators=4, learn_periods=150))
    assert m.config.oscillators == 4 and abs(m.period - 1.0) < 0.01
    k = int(round(m.period / m.dt))
    xs, ys, q = afo.rollout(m, 2 * k)
    ph = 2 * np.pi * np.arange(4096) / 4096
    truth = np.stack([np.sin(ph) + 0.3 * np.cos(2 * ph), np.cos(ph) - 0.2 * np.sin(3 * ph)], 1)
    coef, _ = cyc.fit_fourier(ph, truth, 5)
    assert metrics.orbital(q[k:], cyc.Cycle(coef, 1.0))["nrmse"] < 0.02
    delta = np.array([[0.05, -0.02]])
    moved = afo.push(m, xs[k : k + 1], delta)
    q_moved = afo.outputs(m, moved, ys[k : k + 1], 0)[0, 0]
    np.testing.assert_allclose(q_moved - q[k], delta[0], atol=1e-5)


def test_afo_pool_is_no_larger_than_the_recording_resolves():
    rate = 20.0  # 20 samples a period: at most 9 harmonics
    t = np.arange(200) / rate
    x = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)], 1)
    m = afo.learn(x, rate, period=1.0, config=afo.AFOConfig(oscillators=20, learn_periods=5))
    assert m.config.oscillators == 9


# ---------------------------------------------------------------- the DMP wrapper

def test_dmp_batch_step_is_pydmps_step():
    pytest.importorskip("pydmps")
    t = np.arange(300) / 100.0
    x = np.stack([np.sin(2 * np.pi * t / 2), np.cos(2 * np.pi * t / 2) ** 3], 1)
    f = dmp.fit(x, 100.0, 2.0, 0, 50)
    tr = dmp.rollout(f, 250)
    y, dy, ph = tr.y[:1].copy(), tr.dy[:1].copy(), np.array(tr.x[:1])
    ys = dmp.run_batch(f, y, dy, ph, 250)[0]
    np.testing.assert_allclose(ys, tr.y, atol=1e-12, rtol=0)


def test_dmp_reproduces_a_period_and_returns_after_a_push():
    pytest.importorskip("pydmps")
    rate, period = 100.0, 2.0
    t = np.arange(int(3 * period * rate)) / rate
    x = np.stack([np.cos(2 * np.pi * t / period), 0.6 * np.sin(2 * np.pi * t / period)], 1)
    f = dmp.fit(x, rate, period, 0, 100)
    assert f.steps == 200 and f.dt == pytest.approx(period / 200) and f.cut == (0, 200)
    tr = dmp.rollout(f, 3 * f.steps)
    cycle = tr.y[2 * f.steps : 3 * f.steps]
    ref = cyc.Cycle(coef=np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.6]]), period=period)
    # pydmps' imitate_path prepends a zero velocity to the period: a kink of a few % where it starts.
    assert metrics.orbital(cycle, ref)["nrmse"] < 0.03
    # The period is the one it was handed: the rollout repeats after exactly f.steps steps.
    np.testing.assert_allclose(tr.y[f.steps : 2 * f.steps], cycle, atol=1e-6)
    j = np.array([50])
    tracks = dmp.run_batch(f, cycle[j] + np.array([[0.2, 0.0]]), tr.dy[2 * f.steps + j], tr.x[2 * f.steps + j], 400)
    assert np.linalg.norm(tracks[0, 0] - cycle[50]) == pytest.approx(0.2)
    assert np.linalg.norm(tracks[0, -1] - tr.y[2 * f.steps + (50 + 400) % f.steps]) < 1e-3  # back on its clock


# ---------------------------------------------------------------- the suite

def test_suite_demos_and_quick_pick():
    demos, notes = peers.suite()
    names = [d.name for d in demos]
    for s in ("ellipse", "bean", "heart") + tuple(shapes.CORNER_SHAPES):
        assert s in names
    if os.path.isdir(os.path.join(peers.data_dir(), "mocap")):
        walk = next(d for d in demos if d.name == "walk2d")
        assert walk.x.shape == (5 * 39, 2) and walk.rate == pytest.approx(30.001)
        lk = next(d for d in demos if d.name == "laikago8d")
        assert lk.x.shape[1] == 8
    quick, _ = peers.suite(quick=True)
    assert len(quick) == 3 and quick[0].name == "heart"
    # No data: shapes stand in, with a note.
    quick, notes = peers.suite(quick=True, data="/nonexistent")
    assert [d.source for d in quick] == ["shape"] * 3 and any("not found" in n for n in notes)


def test_report_marks_the_best_and_records_refusals():
    rec = {"recovery": {"2%": {"returned_fraction": 1.0, "median": 0.05}, "all_returned": True}, "drift": 0.0,
           "frechet": 0.01, "dtw": 0.01, "period_error": 0.0, "fit_seconds": 1.0, "steps_per_second": 1e5, "extra": {}}
    results = {"command": "x", "settings": {"methods": {"cpgjax_hopf": "cpgjax Hopf", "dmp_50": "DMP 50"}, "vdp_demos": [],
               "dmp_bfs": [50], "afo_sizes": [10], "afo_label": "AFO", "afo_config": {"oscillators": 20, "gamma": 8, "mu": 1, "eps": 0.3,
               "eta": 0.5, "tau": 2, "learn_periods": 300}, "magnitudes": [0.02], "tol": 0.01, "hold_periods": 0.5,
               "horizon_periods": 5, "basin_grid": 96, "basin_starts": 4096},
               "demos": [{"name": "a", "dim": 2, "source": "shape", "note": "", "methods": {
                   "cpgjax_hopf": {"refused": "a: the loop crosses itself"},
                   "dmp_50": dict(rec, nrmse=0.01, hausdorff=0.02)}},
                   {"name": "b", "dim": 2, "source": "shape", "note": "", "methods": {
                       "cpgjax_hopf": dict(rec, nrmse=0.001, hausdorff=0.05, extra={"basin": {
                           "converged_fraction": 1.0, "converged_fraction_band": 1.0}}),
                       "dmp_50": dict(rec, nrmse=0.01, hausdorff=0.02)}}]}
    text = report.render(results)
    assert "refused [1]" in text and "[1] a: the loop crosses itself" in text
    assert "| b | 2 | **0.10** / 5.00 · yes | 1.00 / **2.00** · yes |" in text
    gaps = report.behind(results)
    assert any(g.startswith("a: cpgjax Hopf refused") for g in gaps)
    assert any(g.startswith("b: Hausdorff 5.00 %") for g in gaps) and not any("b: nRMSE" in g for g in gaps)


def test_cli_refuses_bad_outputs_and_arguments(tmp_path, capsys):
    demo = tmp_path / "d.npy"
    np.save(demo, np.zeros((10, 2)))
    assert main(["bench", "peers", "--no-suite"]) == 2
    assert "--no-suite needs DEMO files" in capsys.readouterr().err
    assert main(["bench", "peers", "--no-suite", str(demo), "--out", str(demo)]) == 2
    assert "is the input" in capsys.readouterr().err
    other = tmp_path / "report.txt"
    other.write_text("x")
    assert main(["bench", "peers", "--no-suite", str(demo), "--out", str(other)]) == 2
    assert "not a folder" in capsys.readouterr().err
    for option, bad, says in (("--basin-grid", "1", "must be at least 2, got 1"), ("--basin-grid", "ten", "must be a whole number"),
                              ("--rate", "-1", "must be a positive number, got '-1'")):
        with pytest.raises(SystemExit) as e:
            main(["bench", "peers", "--no-suite", str(demo), option, bad])
        err = capsys.readouterr().err
        assert e.value.code == 2 and f"argument {option}: {says}" in err and len(err.strip().splitlines()) == 1, err
    assert demo.exists() and np.load(demo).shape == (10, 2)  # the input is untouched


@pytest.mark.slow
def test_quick_suite_end_to_end(tmp_path):
    """`cpgjax bench peers --quick`: every file written, every method recorded (a number or a refusal; Van der Pol
    on heart only), the report built from results.json. About 2 minutes on 2 CPU cores."""
    pytest.importorskip("pydmps")
    pytest.importorskip("similaritymeasures")
    out = tmp_path / "out"
    assert main(["bench", "peers", "--quick", "--no-progress", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    names = [d["name"] for d in res["demos"]]
    assert len(names) == 3 and names[0] == "heart"
    assert res["settings"]["basin_grid"] == 48 and res["settings"]["basin_starts"] == 1024  # --quick's smaller sweeps
    for d in res["demos"]:
        assert set(d["methods"]) >= {"cpgjax_hopf", "dmp_50", "dmp_100", "dmp_200", "afo_10", "afo_20"}
        for m in d["methods"].values():
            assert "refused" in m or {"nrmse", "hausdorff", "frechet", "dtw", "recovery", "period_error"} <= set(m)
        assert (out / "figures" / f"{d['name']}.png").exists()
    heart = res["demos"][0]["methods"]
    assert heart["cpgjax_hopf"]["nrmse"] < 0.005 and heart["cpgjax_hopf"]["recovery"]["all_returned"]
    assert "cpgjax_vdp" in heart and heart["cpgjax_hopf"]["extra"]["basin"]["converged_fraction"] > 0.9
    assert res["settings"]["vdp_demos"] == ["heart"] and not any("cpgjax_vdp" in d["methods"] for d in res["demos"][1:])
    assert heart["cpgjax_hopf"]["extra"]["same_reference"]  # fit.fit's cycle is the one everybody is judged by
    for k in ("dmp_50", "dmp_100", "dmp_200"):
        assert heart[k]["recovery"]["all_returned"]  # a clocked DMP returns to its trajectory
    text = (out / "report.md").read_text()
    assert "## Headline" in text and "AFO pool (our reference implementation of Righetti & Ijspeert 2006)" in text
    assert report.render(res) == text  # every number in the report comes from results.json


@pytest.mark.slow
def test_user_demo_alone(tmp_path):
    """A user's CSV (header, no time column) with --no-suite: both cpgjax bases run on it."""
    pytest.importorskip("pydmps")
    pytest.importorskip("similaritymeasures")
    user = tmp_path / "my loop.csv"
    np.savetxt(user, shapes.make_demo("ellipse", loops=4, noise=0.005, seed=5), delimiter=",", header="a,b", comments="")
    out = tmp_path / "out"
    assert main(["bench", "peers", "--no-suite", "--no-figures", "--no-progress", "--basin-grid", "32", "--out", str(out),
                 str(user)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert "--basin-grid 32" in res["command"]
    (d,) = res["demos"]
    assert d["methods"]["cpgjax_hopf"]["extra"]["basin"]["starts"] == 32 * 32
    assert d["name"] == "my_loop" and d["source"] == "user" and d["rate"] == 100.0
    assert {"cpgjax_hopf", "cpgjax_vdp"} <= set(d["methods"]) and not (out / "figures").exists()
    assert d["methods"]["cpgjax_hopf"]["nrmse"] < 0.005
