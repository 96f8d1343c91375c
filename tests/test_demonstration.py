"""Demos: period, transient, averaging, and every bad input."""
import os

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration as dm
from cpgjax import shapes
from cpgjax.errors import InputError


@pytest.mark.parametrize("shape", ["ellipse", "bean", "heart", "trefoil3d"])
def test_extract_cycle_recovers_shape_and_period(shape):
    # 5 loops of a 2 s period at 100 Hz, 1 % noise, a transient, 2 % loop-to-loop jitter.
    demo = shapes.make_demo(shape, period=2.0, noise=0.01, seed=4)
    cf = dm.extract_cycle(demo, 100.0)
    # Jittered loops have periods 2 s x (1 + 0.02 N(0,1)): the mean of 4-5 is within ~2 % of 2 s.
    assert abs(cf.cycle.period - 2.0) < 0.05
    assert cf.loops >= 3
    # The averaged cycle is close to the true shape: every true point within 2 % of the size.
    truth = shapes.get(shape)(np.linspace(0, 2 * np.pi, 1024, endpoint=False))
    d = cyc.polyline_distance(truth, cyc.sample(cf.cycle, 2048))
    assert d.max() < 0.02 * cyc.size(truth)


def test_period_in_seconds_follows_rate():
    demo = shapes.make_demo("bean", period=1.0, rate=50.0, jitter=0.0, seed=0)
    cf = dm.extract_cycle(demo, 50.0)
    assert abs(cf.cycle.period - 1.0) < 0.01


def test_transient_dropped():
    demo = shapes.make_demo("ellipse", transient=0.5, seed=2, jitter=0.0)
    cf = dm.extract_cycle(demo, 100.0)
    assert cf.transient_s > 0.1


def _write(tmp_path, name, arr):
    p = tmp_path / name
    if name.endswith(".npy"):
        np.save(p, arr)
    else:
        np.savetxt(p, arr, delimiter=",")
    return str(p)


def test_csv_and_npy_load_alike(tmp_path):
    demo = shapes.make_demo("ellipse", seed=0)
    a = dm.load(_write(tmp_path, "d.npy", demo))
    b = dm.load(_write(tmp_path, "d.csv", demo))
    assert a.shape == b.shape == demo.shape and np.allclose(a, b, atol=1e-12)
    p = tmp_path / "h.csv"
    p.write_text("q1,q2\n" + "\n".join(f"{x},{y}" for x, y in demo))
    assert dm.load(str(p)).shape == demo.shape


@pytest.mark.parametrize("case,match", [
    ("missing", "does not exist"),
    ("ext", "extension"),
    ("one_d", "1-D"),
    ("d1", "D = 1"),
    ("nan", "NaN or inf"),
    ("constant", "constant"),
    ("short", "periods recorded|no detectable period"),
    ("noise", "no detectable period"),
    ("corrupt", "cannot read"),
])
def test_bad_demo_inputs(tmp_path, case, match):
    demo = shapes.make_demo("ellipse", seed=0)
    if case == "missing":
        path = str(tmp_path / "nope.npy")
    elif case == "ext":
        path = str(tmp_path / "d.txt")
        np.savetxt(path, demo)
    elif case == "one_d":
        path = _write(tmp_path, "d.npy", demo[:, 0])
    elif case == "d1":
        path = _write(tmp_path, "d.npy", demo[:, :1])
    elif case == "nan":
        bad = demo.copy()
        bad[17, 1] = np.nan
        path = _write(tmp_path, "d.npy", bad)
    elif case == "constant":
        path = _write(tmp_path, "d.npy", np.ones((500, 2)))
    elif case == "short":
        path = _write(tmp_path, "d.npy", shapes.make_demo("ellipse", loops=1.2, transient=0, seed=0))
    elif case == "noise":
        path = _write(tmp_path, "d.npy", np.random.default_rng(0).standard_normal((800, 2)))
    else:
        path = str(tmp_path / "d.npy")
        open(path, "wb").write(b"\x93NUMPY garbage")
    with pytest.raises(InputError, match=match) as e:
        x = dm.load(path)
        dm.extract_cycle(x, 100.0)
    assert "\n" not in str(e.value)


def test_figure_eight_is_rejected():
    eight = lambda ph: np.stack([np.sin(ph), np.sin(2 * ph) / 2], -1)
    cf = dm.extract_cycle(shapes.make_demo(eight, seed=0), 100.0)
    with pytest.raises(InputError, match="crosses itself"):
        dm.check_planar_simple(cf.cycle)


def test_figure_eight_in_3d_is_fine():
    eight3 = lambda ph: np.stack([np.sin(ph), np.sin(2 * ph) / 2, 0.4 * np.cos(ph)], -1)
    cf = dm.extract_cycle(shapes.make_demo(eight3, seed=0), 100.0)
    assert cf.cycle.coef.shape[1] == 3


def test_a_joint_that_only_jitters_does_not_count_in_the_period():
    rng = np.random.default_rng(0)
    ph = 2 * np.pi * np.arange(2000) / 100.0
    x = np.stack([np.cos(ph), np.sin(ph), rng.standard_normal(len(ph))], 1)
    w = dm._signal_weights(x)
    assert w[0] > 0.99 and w[1] > 0.99  # a smooth joint: its differences are small against its range
    assert w[2] == pytest.approx(np.sqrt(0.05))  # white noise: all its variance is sample-to-sample


_LAIKAGO = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "mocap", "laikago_walk.npy")


@pytest.mark.skipif(not os.path.exists(_LAIKAGO), reason="../shared/data/mocap/laikago_walk.npy absent")
def test_a_quadruped_s_stride_is_its_whole_gait_cycle_not_half():
    # All 12 joints of the Laikago walk (its 4 abduction joints barely move: at 0.5 % noise they are noise),
    # tiled 5 times at 16 Hz: the stride is the clip (1.312 s, 21 samples); half of it returned nearly as well
    # once the noise joints counted in full, and the fit learned a 0.656 s half-stride loop.
    a = np.load(_LAIKAGO)
    rng = np.random.default_rng(0)
    x = np.tile(a, (5, 1))
    x = x + 0.005 * np.linalg.norm(a.max(0) - a.min(0)) * rng.standard_normal(x.shape)
    assert abs(dm.estimate_period(x) - len(a)) <= 1



@pytest.mark.skipif(not os.path.exists(_LAIKAGO), reason="../shared/data/mocap/laikago_walk.npy absent")
def test_the_whole_stride_under_a_noise_floor_that_covers_the_half_strides_mismatch():
    """The peer suite's 12-D Laikago recordings (a start-up transient 30 % of the size off, 0.5 % noise) at 10
    noise draws. Their noise floor (the whole stride's median return, ~0.9 standardised) made the old margin
    (1.5 x the best + 0.05) wider than the half stride's mismatch, so 6 of the 10 were taken at half the stride.
    What the noise does not explain, sqrt(r^2 - best^2), must now stay within 0.6 x the best + 0.05."""
    from cpgjax.bench import demos

    for seed in range(10):
        d = demos.mocap_demo("laikago12d", _LAIKAGO, tuple(range(12)), seed)
        assert abs(dm.estimate_period(d.x) - 21) <= 1, seed  # the clip: 21 samples at 16 Hz, 1.312 s


@pytest.mark.parametrize("per_period", [20.5, 40.25, 60.3, 60.5, 121.5])
def test_a_period_that_is_no_whole_number_of_samples_is_not_taken_at_its_multiple(per_period):
    """A clean track in half or whole pixels whose period falls between samples: at the period the nearest
    sample of the next loop sits up to half a step from where the path returns, while at two periods
    (60.5 samples: 121) it returns exactly, so returns to the samples took two periods at 62 of 144 such
    tracks (8 periods of 20.5-121.5 samples, 3.5-6 loops, radii 10-40 px, half or whole pixels; 71 before the
    starts rule). Returns are now measured to the polyline through the samples: 0 of the 144."""
    for loops in (3.5, 6.0):
        for radius in (10.0, 40.0):
            for pixel in (0.5, 1.0):
                ph = 2 * np.pi * np.arange(int(loops * per_period)) / per_period
                x = np.stack([radius * (np.cos(ph) + 0.3 * np.cos(2 * ph)), 0.8 * radius * np.sin(ph)], 1) + 100.0
                x = np.round(x / pixel) * pixel
                assert abs(dm.estimate_period(x) - per_period) <= 1.0, (loops, radius, pixel)

def test_a_camera_track_whose_pixels_repeat_exactly_still_has_its_loops():
    """A real marker track (tests/data/imitator_track_20hz.npy: the shrunken imitation pipeline's
    imitator filmed at 320x240, 20 frames/s, 4.5 loops of 3 s, the palm's centroid in half pixels).
    Its spatial recurrence is exact (the pixels repeat: median 0), so the old return threshold
    (0.05 standardised units over 3 x that median) was below the distance from the reference state
    to the nearest sample of the next loop (0.07-0.08: the samples fall at other phases each loop)
    and the extraction found no loop at all. A return may now sit half a median step further."""
    x = np.load(os.path.join(os.path.dirname(__file__), "data", "imitator_track_20hz.npy"))
    cf = dm.extract_cycle(dm.validate(x, "imitator video"), 20.0, "imitator video")
    assert cf.loops >= 3
    assert abs(cf.cycle.period - 3.0) < 0.03  # the CPG's period, within 1 %
    loop = cyc.sample(cf.cycle, 256)
    assert 15.0 < loop[:, 0].max() - loop[:, 0].min() < 25.0 and 17.0 < loop[:, 1].max() - loop[:, 1].min() < 27.0
