"""Demo input hardening: long recordings, time columns, absurd offsets and scales, CSV parsing, bad files."""
import glob
import os

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration as dm
from cpgjax import shapes
from cpgjax.errors import InputError


def _csv(tmp_path, name, header, rows, fmt="{:.6f}", sep=","):
    p = tmp_path / name
    lines = ([header] if header is not None else []) + [sep.join(fmt.format(v) for v in r) for r in rows]
    p.write_text("\n".join(lines) + "\n")
    return str(p)


def _refused(path, match):
    with pytest.raises(InputError, match=match) as e:
        dm.read(path)
    assert "\n" not in str(e.value)
    return str(e.value)


# --- 1. long recordings ------------------------------------------------------------------------------


def _count_work(monkeypatch):
    """Record the samples every Fourier fit and the starts x shifts every spatial-return scan work on."""
    work = {"fit": [], "rec": []}
    fit_fourier, recurrence = dm.cyc.fit_fourier, dm.recurrence

    def counted_fit(phase, values, **kw):
        work["fit"].append(len(phase))
        return fit_fourier(phase, values, **kw)

    def counted_rec(y, lag, stride=1, segments=False):
        lo, hi = int(np.floor(0.85 * lag)), int(np.ceil(1.15 * lag))
        shifts = min(hi - lo + 1, dm._REC_SHIFTS + 2 * (-(-(hi - lo + 1) // dm._REC_SHIFTS)))
        work["rec"].append(len(range(0, max(len(y) - hi, 0), stride)) * shifts * (2 if segments else 1))  # a segment: two samples' work
        return recurrence(y, lag, stride, segments)

    monkeypatch.setattr(dm.cyc, "fit_fourier", counted_fit)
    monkeypatch.setattr(dm, "recurrence", counted_rec)
    return work


@pytest.mark.parametrize("loops,rate", [
    (1000, 100.0),  # 2e5 rows
    pytest.param(5000, 100.0, marks=pytest.mark.slow),  # 100 Hz x 10 000 s: 1e6 rows, 5 000 loops of 200 samples
    pytest.param(50, 10_000.0, marks=pytest.mark.slow),  # 1e6 rows, 50 loops of 20 000 samples
])
def test_long_demo_period_right_with_bounded_work(monkeypatch, loops, rate):
    demo = shapes.make_demo("bean", loops=loops, period=2.0, rate=rate, jitter=0.0, seed=3)
    assert len(demo) == loops * 200 * rate / 100
    work = _count_work(monkeypatch)
    cf = dm.extract_cycle(dm.validate(demo), rate)
    assert abs(cf.cycle.period / 2.0 - 1) < 1e-3
    assert cf.loops >= loops - 4  # the period is the mean over all loops
    truth = shapes.bean(np.linspace(0, 2 * np.pi, 1024, endpoint=False))
    assert cyc.polyline_distance(truth, cyc.sample(cf.cycle, 2048)).max() < 0.02 * cyc.size(truth)
    # The work of a ~2e4-row demo, not of 1e6 rows (the old code scanned all rows for every shift and peak).
    assert max(work["fit"]) <= 1.05 * dm._FIT_SAMPLES
    assert max(work["rec"]) <= (dm._HEAD_ROWS + 2048) * (dm._REC_SHIFTS + 1)
    assert sum(work["rec"]) < 6e7


def test_decimated_demo_keeps_the_period():
    # 2 400 samples a period is decimated by 2 for extraction: the period still within the 0.3 % a
    # 6-loop noisy demo gives undecimated, and the shape within 1 % of the size.
    demo = shapes.make_demo("heart", loops=6, period=2.0, rate=1200.0, jitter=0.0, seed=1)
    cf = dm.extract_cycle(dm.validate(demo), 1200.0)
    assert abs(cf.cycle.period / 2.0 - 1) < 3e-3
    truth = shapes.heart(np.linspace(0, 2 * np.pi, 1024, endpoint=False))
    assert cyc.polyline_distance(truth, cyc.sample(cf.cycle, 2048)).max() < 0.01 * cyc.size(truth)
    assert cf.harmonics >= 6


def test_progress_note_on_stderr_when_slow(monkeypatch, capsys):
    demo = shapes.make_demo("ellipse", seed=0)
    monkeypatch.setattr(dm, "_PROGRESS_AFTER_S", 600.0)
    dm.extract_cycle(demo, 100.0)
    assert "extracting the cycle" not in capsys.readouterr().err  # done before the delay: no note
    monkeypatch.setattr(dm, "_PROGRESS_AFTER_S", 0.0)
    dm.extract_cycle(demo, 100.0)
    assert "demo: extracting the cycle from 1000 samples" in capsys.readouterr().err


# --- 3. time columns ---------------------------------------------------------------------------------


def test_time_column_by_header_name_removed_and_rate_recovered(tmp_path):
    demo = shapes.make_demo("bean", rate=50.0, seed=0)
    t = np.arange(len(demo)) / 50.0
    path = _csv(tmp_path, "t.csv", "t,x,y", np.column_stack([t, demo]), fmt="{:.10g}")
    rec = dm.read(path)
    assert rec.data.shape == demo.shape and np.allclose(rec.data, demo, atol=1e-8)
    assert abs(rec.rate - 50.0) < 1e-9 and "'t'" in rec.source
    assert np.array_equal(dm.load(path), rec.data)  # load: the data only, time removed
    cf = dm.extract_cycle(rec.data, rec.rate)
    assert abs(cf.cycle.period - 2.0) < 0.05


def test_time_column_in_npy_is_the_increasing_first_column(tmp_path):
    demo = shapes.make_demo("ellipse", seed=1)
    path = str(tmp_path / "t.npy")
    np.save(path, np.column_stack([1.7e9 + np.arange(len(demo)) / 100.0, demo]))  # unix-time stamps
    rec = dm.read(path)
    assert rec.data.shape == demo.shape and np.allclose(rec.data, demo)
    assert abs(rec.rate - 100.0) < 1e-4 and "first column" in rec.source
    # A periodic joint is never monotonic over several loops: a plain demo has no time column.
    np.save(path, demo)
    rec = dm.read(path)
    assert rec.data.shape == demo.shape and rec.rate is None and rec.source == ""


@pytest.mark.parametrize("header,scale", [("x,time (ms),y", 1e-3), ("x,timestamp,y", 1.0), ("x,Seconds,y", 1.0)])
def test_time_column_named_anywhere(tmp_path, header, scale):
    demo = shapes.make_demo("ellipse", seed=2)
    t = np.arange(len(demo)) * 0.004 / scale  # 250 Hz
    path = _csv(tmp_path, "t.csv", header, np.column_stack([demo[:, 0], t, demo[:, 1]]), fmt="{:.10g}")
    rec = dm.read(path)
    assert np.allclose(rec.data, demo, atol=1e-8) and abs(rec.rate - 250.0) < 1e-6


def test_frame_index_column_has_no_rate(tmp_path):
    demo = shapes.make_demo("ellipse", seed=0)
    path = _csv(tmp_path, "f.csv", "frame,x,y", np.column_stack([np.arange(len(demo)), demo]), fmt="{:.10g}")
    rec = dm.read(path)
    assert rec.data.shape == demo.shape and rec.rate is None and "frame" in rec.source
    # pandas' DataFrame(arr).to_csv(): header ",0,1" and an index column
    p = tmp_path / "pd.csv"
    p.write_text(",0,1\n" + "\n".join(f"{i},{a:.17g},{b:.17g}" for i, (a, b) in enumerate(demo)) + "\n")
    rec = dm.read(str(p))
    assert rec.data.shape == demo.shape and np.allclose(rec.data, demo) and rec.rate is None


@pytest.mark.parametrize("rate,decimals", [(30.0, 3), (120.0, 3), (100.0, 2)])
def test_rounded_stamps_are_uniform_and_give_the_exact_rate(tmp_path, rate, decimals):
    # ms stamps at 30 / 120 Hz step 33/34 ms and 8/9 ms: up to 12 % step "jitter", but the samples are uniform.
    demo = shapes.make_demo("ellipse", rate=rate, seed=0)
    t = np.round(np.arange(len(demo)) / rate, decimals)
    rec = dm.read(_csv(tmp_path, "r.csv", "time,x,y", np.column_stack([t, demo]), fmt="{:.10g}"))
    assert "resampled" not in rec.source and np.allclose(rec.data, demo, atol=1e-8)
    assert abs(rec.rate / rate - 1) < 1e-4


def test_dropped_samples_are_resampled_uniformly(tmp_path):
    demo = shapes.make_demo("bean", noise=0.0, seed=0)
    t = np.arange(len(demo)) / 100.0
    keep = np.ones(len(demo), bool)
    keep[[100, 400, 401, 402, 700]] = False  # one, three and one samples dropped
    rec = dm.read(_csv(tmp_path, "d.csv", "t,x,y", np.column_stack([t, demo])[keep], fmt="{:.10g}"))
    assert "resampled" in rec.source and "5 samples missing" in rec.source
    assert rec.data.shape == demo.shape and abs(rec.rate - 100.0) < 1e-9
    # linear interpolation at 200 samples a period: the filled-in samples within 0.2 % of the size
    assert np.abs(rec.data - demo).max() < 2e-3 * cyc.size(demo)
    assert np.allclose(rec.data[keep], demo[keep], atol=1e-8)  # the recorded samples themselves


def test_irregular_stamps_are_resampled_at_their_mean_rate(tmp_path):
    demo_t = np.cumsum(np.random.default_rng(0).uniform(0.007, 0.013, 1000))  # 100 Hz on average, +-30 %
    phase = 2 * np.pi * demo_t / 2.0
    pts = shapes.ellipse(phase)
    rec = dm.read(_csv(tmp_path, "j.csv", "t,x,y", np.column_stack([demo_t, pts]), fmt="{:.10g}"))
    assert "resampled" in rec.source and abs(rec.rate / (999 / (demo_t[-1] - demo_t[0])) - 1) < 1e-9
    tu = demo_t[0] + np.arange(len(rec.data)) / rec.rate
    assert np.abs(rec.data - shapes.ellipse(2 * np.pi * tu / 2.0)).max() < 0.01  # the true path, uniformly
    cf = dm.extract_cycle(rec.data, rec.rate)
    assert abs(cf.cycle.period - 2.0) < 0.01


def test_time_gap_and_non_increasing_named_time_refused(tmp_path):
    demo = shapes.make_demo("bean", seed=0)
    t = np.arange(len(demo)) / 100.0
    keep = np.ones(len(demo), bool)
    keep[300:306] = False
    msg = _refused(_csv(tmp_path, "g.csv", "t,x,y", np.column_stack([t, demo])[keep], fmt="{:.10g}"), "6 samples missing")
    assert "line 301 to line 302" in msg and "split the recording" in msg  # row 299 is on line 301
    t2 = t.copy()
    t2[50] = t2[49]
    msg = _refused(_csv(tmp_path, "n.csv", "t,x,y", np.column_stack([t2, demo]), fmt="{:.10g}"), "does not increase")
    assert "line 52" in msg and "line 51" in msg
    _refused(_csv(tmp_path, "tx.csv", "t,x", np.column_stack([t, demo[:, 0]]), fmt="{:.10g}"), "leaves D = 1")


# --- 4. offsets and scales ---------------------------------------------------------------------------


def test_huge_offset_refused_with_the_reason():
    demo = shapes.make_demo("bean", seed=0)
    with pytest.raises(InputError, match="subtract the offset") as e:
        dm.validate(demo + 1e9)
    assert "float32" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError, match="joint 1 .*subtract the offset"):
        dm.validate(demo + np.array([0.0, 1e6]))  # one joint far off is enough
    assert np.allclose(dm.validate(demo + 1e3), demo + 1e3)  # 1e-3 relative: float32 resolves it


@pytest.mark.parametrize("scale", [1e-12, 1e12])
def test_tiny_and_huge_scales_are_fine(scale):
    demo = shapes.make_demo("bean", seed=0)
    x = dm.validate(demo * scale)  # 1e-12: not "constant"
    cf = dm.extract_cycle(x, 100.0)
    ref = dm.extract_cycle(dm.validate(demo), 100.0)
    assert abs(cf.cycle.period / ref.cycle.period - 1) < 1e-9
    assert np.allclose(cf.cycle.coef, ref.cycle.coef * scale, rtol=1e-6, atol=1e-9 * scale)
    eight = lambda ph: np.stack([np.sin(ph), np.sin(2 * ph) / 2], -1)  # noqa: E731
    c8 = dm.extract_cycle(dm.validate(scale * shapes.make_demo(eight, seed=0)), 100.0)
    with pytest.raises(InputError, match="crosses itself"):  # the crossing test is relative too
        dm.check_planar_simple(c8.cycle)


def test_constant_and_float32_unresolvable_data():
    with pytest.raises(InputError, match="constant"):
        dm.validate(np.full((500, 2), 1e-12))
    noise = np.random.default_rng(0).standard_normal((500, 2))
    with pytest.raises(InputError, match="subtract the offset"):
        dm.validate(1.0 + 1e-12 * noise)  # moving, but 1e-12 of its value
    with pytest.raises(InputError, match="rescale"):
        dm.validate(1e-40 * noise)


# --- 5. CSV parsing and bad files ---------------------------------------------------------------------


@pytest.mark.parametrize("header", ["x;y", None])
def test_decimal_comma_csv(tmp_path, header):
    demo = shapes.make_demo("ellipse", seed=0)
    p = tmp_path / "dc.csv"
    rows = [f"{a:.6f};{b:.6f}".replace(".", ",") for a, b in demo]
    p.write_text("\n".join(([header] if header else []) + rows) + "\n")
    x = dm.load(str(p))
    assert x.shape == demo.shape and np.allclose(x, demo, atol=1e-6)
    t = 2 * np.pi * np.arange(400) / 100
    p.write_text("".join(f"{1.5 + np.cos(a):.4f};{2.25 + np.sin(a):.4f}\n".replace(".", ",") for a in t))
    rec = dm.read(str(p))  # "1,5;2,25": two joints with decimal commas, not four columns
    assert rec.data.shape == (400, 2) and rec.rate is None
    assert np.allclose(rec.data.mean(0), [1.5, 2.25], atol=1e-3) and rec.data[0].tolist() == [2.5, 2.25]


def test_whitespace_csv_with_savetxt_header(tmp_path):
    demo = shapes.make_demo("ellipse", seed=0)
    p = str(tmp_path / "w.csv")
    np.savetxt(p, np.column_stack([np.arange(len(demo)) / 100.0, demo]), header="t x y")  # "# t x y", spaces
    rec = dm.read(p)
    assert np.allclose(rec.data, demo) and abs(rec.rate - 100.0) < 1e-9 and "'t'" in rec.source


def test_csv_line_numbers_count_blank_and_comment_lines(tmp_path):
    p = tmp_path / "b.csv"
    p.write_text("# recorded today\n\nx,y\n\n1,2\n3,4\n\n# a pause\n5,abc\n6,7\n")
    msg = _refused(str(p), "line 9")
    assert "'abc'" in msg
    p.write_text("1,2\n3,4\n\n5,6,7\n")
    _refused(str(p), "line 4 has 3 fields, line 1 has 2")


@pytest.mark.parametrize("first", ["1.0,2x", "0.5,,0.3", "0.1,abc"])
def test_partly_numeric_first_row_is_an_error_not_a_header(tmp_path, first):
    demo = shapes.make_demo("ellipse", seed=0)
    p = tmp_path / "c.csv"
    p.write_text("\n# comment\n" + first + "\n" + "\n".join(f"{a},{b}" for a, b in demo) + "\n")
    _refused(str(p), "line 3 mixes numbers and text")


def test_non_utf8_csv_one_line(tmp_path):
    p = tmp_path / "l.csv"
    p.write_bytes("x,y\n1,2\n".encode() + "caf\xe9,3\n".encode("latin-1"))
    _refused(str(p), r"not UTF-8 text \(byte 0xe9 on line 3\)")
    p.write_bytes("\ufeffx,y\n".encode() + b"\n".join(b"%f,%f" % (a, b) for a, b in shapes.make_demo("ellipse")))
    assert dm.load(str(p)).shape == (1000, 2)  # a UTF-8 byte-order mark (Excel) is fine


def test_random_bytes_npy_is_not_called_pickled(tmp_path):
    p = tmp_path / "r.npy"
    p.write_bytes(np.random.default_rng(0).bytes(1000))
    msg = _refused(str(p), "is not a valid .npy array")
    assert "pickle" not in msg
    np.savez(tmp_path / "z.npz", a=np.zeros((100, 2)))
    os.replace(tmp_path / "z.npz", tmp_path / "z.npy")
    _refused(str(tmp_path / "z.npy"), r"\.npz archive")
    p.write_bytes(b"")
    _refused(str(p), "is empty")


@pytest.mark.skipif(not glob.glob(os.path.join(os.path.dirname(__file__), "../../shared/data/iflow/*.npy")),
                    reason="../shared/data/iflow absent")
def test_real_demo_with_a_time_column(tmp_path):
    a = np.load(sorted(glob.glob(os.path.join(os.path.dirname(__file__), "../../shared/data/iflow/RShape.npy")))[0])[0]
    t = np.arange(len(a)) * 0.01
    rec = dm.read(_csv(tmp_path, "r.csv", "time,x,y", np.column_stack([t, a]), fmt="{:.17g}"))
    assert np.array_equal(rec.data, a) and abs(rec.rate - 100.0) < 1e-9
    ref = dm.extract_cycle(dm.validate(a), 100.0)
    assert dm.extract_cycle(rec.data, rec.rate).cycle.period == pytest.approx(ref.cycle.period, rel=1e-12)
