"""The mentor, the pipeline's pieces and its bad-input errors (no babbling here)."""
import os

import cv2
import numpy as np
import pytest
from matplotlib.path import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
from mujoco import mjx  # noqa: E402

from cpgjax import cli  # noqa: E402
from cpgjax import cycle as cyc  # noqa: E402
from cpgjax import demonstration  # noqa: E402
from cpgjax.errors import InputError  # noqa: E402
from cpgjax.imitation import babbling as bab  # noqa: E402
from cpgjax.imitation import mentor as mt  # noqa: E402
from cpgjax.imitation import pipeline as pl  # noqa: E402
from cpgjax.marionette import env as menv  # noqa: E402
from cpgjax.marionette import puppet  # noqa: E402
from cpgjax.vision import marker  # noqa: E402


@pytest.fixture(scope="module")
def env():
    return menv.make()


@pytest.fixture(scope="module")
def region(env):
    return mt.reachable_region(env, mt.default_config().probe)


def _one_line(e):
    msg = str(e.value)
    assert msg and "\n" not in msg
    return msg


def _write_video(path, frames, fps=20.0):
    with mt.VideoWriter(str(path), fps, (frames[0].shape[1], frames[0].shape[0])) as w:
        for f in frames:
            w.write(f)


def _disc_frames(centres, size=(640, 480), rgb=(217, 13, 13)):
    out = []
    for u, v in centres:
        f = np.full((size[1], size[0], 3), 110, np.uint8)
        cv2.circle(f, (int(round(u)), int(round(v))), 9, rgb, -1)
        out.append(f)
    return out


# --- the mentor ---------------------------------------------------------------------


@pytest.mark.slow
def test_region_and_placed_heart_keep_the_margin(region):
    cfg = mt.default_config()
    path = mt.place_path(mt.shape_loop("heart"), region, cfg)
    assert Path(region).contains_points(path).all()
    assert cyc.polyline_distance(path, region).min() >= cfg.margin - 1e-6
    size = path.max(0) - path.min(0)
    assert 35 <= size.max() <= cfg.max_size  # a decent size, not a few pixels
    with pytest.raises(InputError) as e:
        mt.place_path(mt.shape_loop("heart"), region, cfg._replace(size=400.0))
    assert "smaller" in _one_line(e)


def test_shape_loop_options(tmp_path):
    assert mt.shape_loop("bean").shape == (512, 2)
    p = tmp_path / "square.npy"
    t = np.arange(4) / 4
    square = np.vstack([np.stack([t, 0 * t], 1), np.stack([1 + 0 * t, t], 1), np.stack([1 - t, 1 + 0 * t], 1), np.stack([0 * t, 1 - t], 1)])
    np.save(p, square)
    loop = mt.shape_loop(str(p), n=40)
    assert loop.shape == (40, 2) and np.allclose(loop.min(0), 0) and np.allclose(loop.max(0), 1, atol=0.11)
    # Points every 0.1 of the 4-long perimeter: uniform in arc length.
    steps = np.linalg.norm(np.diff(np.vstack([loop, loop[:1]]), axis=0), axis=1)
    assert np.allclose(steps[steps > 0.09], 0.1, atol=0.03)
    with pytest.raises(InputError):
        mt.shape_loop("trefoil3d")
    with pytest.raises(InputError):
        mt.shape_loop("no-such-shape")


def test_mentor_draws_the_path_periodically(env, region):
    cfg = mt.default_config(loops=2.0)
    path = mt.place_path(mt.shape_loop("heart"), region, cfg)
    perf = mt.perform(env, path, cfg)
    per = int(round(cfg.period * perf.rate))
    assert perf.uv.shape == (2 * per, 2)
    d = cyc.polyline_distance(perf.uv[per:], path)
    back = cyc.polyline_distance(path, perf.uv[per:])
    size = bab.path_size(path)
    assert np.sqrt(np.mean(d**2)) < 0.05 * size and back.max() < 0.15 * size
    # Same place one period later: the drawing repeats.
    assert np.median(np.linalg.norm(perf.uv[per:] - perf.uv[:per], axis=1)) < 0.08 * size


def test_video_writer_is_atomic_and_reads_back(tmp_path):
    frames = _disc_frames([(100 + 5 * i, 200) for i in range(12)])
    out = tmp_path / "v.mp4"
    _write_video(out, frames)
    cap = cv2.VideoCapture(str(out))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 12 and abs(cap.get(cv2.CAP_PROP_FPS) - 20.0) < 1e-6
    cap.release()
    bad = tmp_path / "w.mp4"
    with pytest.raises(RuntimeError):
        with mt.VideoWriter(str(bad), 20.0, (640, 480)) as w:
            w.write(frames[0])
            raise RuntimeError("boom")
    assert not bad.exists() and [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


# --- pipeline pieces ---------------------------------------------------------------


def test_fill_gaps_and_settle_time():
    uv = np.array([[0.0, 0.0], [np.nan, np.nan], [2.0, 4.0], [3.0, 6.0]])
    assert np.allclose(pl.fill_gaps(uv, "v", 0.3)[1], [1.0, 2.0])
    with pytest.raises(InputError) as e:
        pl.fill_gaps(np.full((5, 2), np.nan), "v.mp4", 0.3)
    assert "no palm marker" in _one_line(e)
    with pytest.raises(InputError):
        pl.fill_gaps(np.array([[0.0, 0.0], [np.nan, np.nan], [np.nan, np.nan], [1.0, 1.0]]), "v", 0.25)
    th = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    loop = np.stack([np.cos(th), np.sin(th)], 1)
    run = np.vstack([loop * (1 + 0.5 * np.exp(-np.arange(100) / 5))[:, None], loop])
    t = pl.settle_time(run, loop, 0.05, 20.0)
    assert 0 < t < 1.5  # the excess 0.5 exp(-k/5) drops below 0.05 after ~12 frames
    assert pl.settle_time(run * 2, loop, 0.05, 20.0) == float("inf")


def test_compare_identical_and_shifted_loops():
    th = 2 * np.pi * np.arange(400) / 80  # 5 loops of 80 frames
    uv = np.stack([300 + 30 * np.cos(th), 200 + 20 * np.sin(th) + 5 * np.cos(2 * th)], 1)
    cf = demonstration.extract_cycle(uv, 20.0)
    r = pl.compare(cf.cycle, uv, 20.0, 80, "same")
    assert r["nrmse"] < 0.005 and r["period_error"] < 0.005
    r2 = pl.compare(cf.cycle, uv + np.array([3.0, 0.0]), 20.0, 80, "shifted")
    assert 0.02 < r2["nrmse"] < 0.06  # 3 px off a ~64 px loop


def test_inverse_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.uniform(400, 500, (40, 2))
    y = np.stack([x[:, 0] * 1e-3, x[:, 1] * 2e-3], 1)
    inv = bab.fit_inverse((x, y), steps=50, width=8)
    p = tmp_path / "inv.npz"
    pl.save_inverse(str(p), inv)
    back = pl.load_inverse(str(p))
    assert np.allclose(bab.predict(back, x), bab.predict(inv, x))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        pl.load_inverse(str(tmp_path / "junk.npz"))


# --- bad input: each one clear line, and exit 2 from the CLI --------------------------


def _quick():
    return pl.default_config(colour_samples=3, progress=False)


def test_unreadable_video(tmp_path, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x01 definitely not a video" * 100)
    with pytest.raises(InputError) as e:
        pl.imitate(str(bad), _quick(), str(tmp_path / "out"))
    assert "cannot read" in _one_line(e)
    assert not (tmp_path / "out").exists()
    assert cli.main(["imitate", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cpgjax: error:") and "\n" not in err
    assert cli.main(["imitate", str(tmp_path / "missing.mp4"), "--quiet"]) == 2


def test_video_without_marker(tmp_path):
    v = tmp_path / "plain.mp4"
    _write_video(v, [np.full((480, 640, 3), 120, np.uint8)] * 30)
    with pytest.raises(InputError) as e:
        pl.imitate(str(v), _quick(), str(tmp_path / "out"))
    assert "no palm marker found" in _one_line(e)


def test_wrong_resolution_video(tmp_path):
    v = tmp_path / "small.mp4"
    _write_video(v, _disc_frames([(50, 50)] * 5, size=(320, 240)))
    with pytest.raises(InputError) as e:
        pl.imitate(str(v), _quick(), str(tmp_path / "out"))
    assert "320x240" in _one_line(e)


def test_too_short_and_aperiodic_paths(tmp_path):
    short = tmp_path / "short.mp4"
    th = np.linspace(0, 2 * np.pi, 12)
    _write_video(short, _disc_frames(np.stack([450 + 20 * np.cos(th), 170 + 20 * np.sin(th)], 1)))
    with pytest.raises(InputError) as e:
        pl.imitate(str(short), _quick(), str(tmp_path / "out"))
    assert "samples" in _one_line(e) or "period" in str(e.value)
    drift = tmp_path / "drift.mp4"
    _write_video(drift, _disc_frames([(300 + 3 * i, 150 + i) for i in range(80)]))
    with pytest.raises(InputError) as e:
        pl.imitate(str(drift), _quick(), str(tmp_path / "out"))
    assert "period" in _one_line(e)


def test_puppet_without_expected_sites(tmp_path):
    xml = open(puppet.ASSET).read().replace('<site name="marker"', '<site name="sticker"')
    bad = tmp_path / "nomarker.xml"
    bad.write_text(xml)
    v = tmp_path / "plain.mp4"
    _write_video(v, [np.full((480, 640, 3), 120, np.uint8)] * 3)
    with pytest.raises(InputError) as e:
        pl.imitate(str(v), _quick()._replace(puppet=str(bad)), str(tmp_path / "out"))
    assert "'marker'" in _one_line(e)
    assert cli.main(["imitate", str(v), "--puppet", str(bad), "--quiet"]) == 2
    nomentor = tmp_path / "nomentor.xml"
    nomentor.write_text(open(puppet.ASSET).read().replace('name="mentor"', 'name="bar"'))
    with pytest.raises(InputError) as e:
        pl.record_mentor(str(tmp_path / "m.mp4"), config=_quick()._replace(puppet=str(nomentor)))
    assert "mentor" in _one_line(e)


def test_cli_option_errors(tmp_path, capsys):
    v = tmp_path / "plain.mp4"
    _write_video(v, [np.full((480, 640, 3), 120, np.uint8)] * 3)
    assert cli.main(["imitate", str(v), "--marker-rgb", "1.5,0,0", "--quiet"]) == 2
    assert "marker-rgb" in capsys.readouterr().err
    assert cli.main(["imitate", str(v), "--limbs", "both", "--marker-rgb-right", "bluish", "--quiet"]) == 2
    assert "--marker-rgb-right 'bluish'" in capsys.readouterr().err
    assert cli.main(["imitate", str(v), "--limbs", "both", "--marker-rgb-right", "red", "--quiet"]) == 2
    assert "too alike" in capsys.readouterr().err
    assert cli.main(["imitate", str(v), "--limbs", "both", "--quiet"]) == 2  # runs, and finds no marker in the plain video
    assert "no left palm marker found" in capsys.readouterr().err
    assert cli.main(["mentor", "--out", str(tmp_path / "m.mp4"), "--lag", "half", "--quiet"]) == 2
    assert cli.main(["imitate", str(v), "--babble-batch", "0", "--quiet"]) == 2
    assert cli.main(["mentor", "--out", str(tmp_path / "nofolder" / "m.mp4")]) == 2


# --- two limbs: both palms marked, each arm on its own env ---------------------------------


def _both(**over):
    return pl.default_config(limbs="both", colour_samples=5, progress=False, **over)


@pytest.fixture(scope="module")
def both_envs():
    return pl.make_envs(_both())


def test_both_envs_split_the_servos_and_markers(both_envs):
    limbs, env, arms = both_envs
    assert [l.name for l in limbs] == ["left", "right"]
    assert env.config.active == (0, 1, 2, 3) and env.config.markers == ("marker", "marker_right")
    assert [a.config.active for a in arms] == [puppet.LEFT_ARM, puppet.RIGHT_ARM]
    assert [a.config.markers for a in arms] == [("marker",), ("marker_right",)]
    # The left-only env is the seed's: same servos, range and observed marker as the default env.
    left = pl.make_env(pl.default_config())
    assert left.config == menv.default_config()


def test_two_markers_projected_and_detected(both_envs):
    _, env, _ = both_envs
    m = env.mj_model
    protos = pl.prototypes_of(env, _both().colour_samples)
    assert len(protos) == 2 and protos[0][0] > 2 * protos[0][2] and protos[1][2] > 2 * protos[1][0]  # red, then blue
    d = menv.mj_reset_to(env, np.asarray(env.commands(np.array([0.05, 0.15, 0.09, 0.08]))))
    rng = np.random.default_rng(5)
    arms = [[m.joint(f"{s}_{j}").qposadr[0] for j in ("shoulder_flex", "shoulder_abd", "elbow")] for s in "lr"]
    errs = []
    with puppet.FrameRenderer(m) as r:
        for _ in range(12):
            # Both arms in independent poses within their joint ranges, both stickers facing the camera.
            for adr in arms:
                d.qpos[adr] = np.deg2rad(rng.uniform([-20, -10, 0], [20, 110, 120]))
            mujoco.mj_forward(m, d)
            exact = puppet.project_markers(m, d, env.config.markers)
            assert np.allclose(exact[:2], puppet.project_marker(m, d)) and np.allclose(exact[2:], puppet.project_marker(m, d, site="marker_right"))
            if any(puppet.marker_visibility(m, d, marker=s) != "visible" for s in env.config.markers):
                continue
            frame = r.render(d)
            found = [marker.detect(frame, p) for p in protos]
            errs.append([np.hypot(*(np.array(uv) - exact[2 * k: 2 * k + 2])) for k, uv in enumerate(found)])
    errs = np.array(errs)
    assert len(errs) >= 6 and errs.max() < 2.0  # each prototype finds its own palm, not the other one
    # The MJX env observes both markers in the same order (u, v, u, v).
    state = menv.State(mjx.put_data(m, d), np.zeros(m.nu, np.float32))
    assert np.allclose(np.asarray(env.observe(state)), puppet.project_markers(m, d, env.config.markers), atol=1e-2)


def test_left_only_puppet_hides_the_right_sticker(both_envs):
    _, env2, _ = both_envs
    blue = pl.prototypes_of(env2, _both().colour_samples)[1]
    command = np.array([0.06, 0.15, 0.06, 0.15])
    d2 = menv.mj_reset_to(env2, np.asarray(env2.commands(command)))
    assert marker.detect(puppet.render(env2.mj_model, d2), blue) is not None
    # Left only: the right palm's sticker is not drawn, so no other marker can
    # be mistaken for the tracked one (even one of the same colour).
    env = pl.make_env(pl.default_config())
    d = menv.mj_reset_to(env, np.asarray(env.commands(command[:2])))
    m = env.mj_model
    assert m.geom_group[m.geom("marker_right").id] == 3
    assert marker.detect(puppet.render(m, d), blue) is None
    # So is the mentor's idle control for the right arm, with its strings; the left one stays.
    assert (m.geom_group[m.geom_bodyid == m.body("mentor_right").id] == 3).all()
    assert m.tendon_group[m.tendon("m_rhand").id] == m.tendon_group[m.tendon("m_relbow").id] == 3
    assert (m.geom_group[m.geom_bodyid == m.body("mentor").id] == 0).all() and m.tendon_group[m.tendon("m_lhand").id] == 0
    assert (env2.mj_model.tendon_group == 0).all()


def test_track_and_fill_two_markers(tmp_path):
    frames = []
    for i in range(20):
        f = _disc_frames([(400 + 3 * i, 200)])[0]
        if i not in (4, 5):  # the blue marker hides for two frames
            cv2.circle(f, (200 - 3 * i, 210), 9, (13, 38, 230), -1)
        frames.append(f)
    v = tmp_path / "two.mp4"
    _write_video(v, frames)
    protos = [np.array([217.0, 13, 13]), np.array([13.0, 38, 230])]
    uv = pl.track(str(v), protos, (640, 480), "two markers", show_progress=False)
    assert uv.shape == (20, 4)
    assert np.isnan(uv[4:6, 2:]).all() and np.isfinite(uv[:, :2]).all()
    assert np.abs(uv[:, 0] - (400 + 3 * np.arange(20))).max() < 1.5 and np.abs(uv[~np.isnan(uv[:, 2]), 3] - 210).max() < 1.5
    filled = pl.fill_gaps(uv, "two.mp4", 0.25, ("left", "right"))
    assert np.isfinite(filled).all() and np.allclose(filled[:, :2], uv[:, :2])
    assert abs(filled[4, 2] - (200 - 12)) < 2.0  # interpolated between its neighbours
    gone = uv.copy()
    gone[:, 2:] = np.nan
    with pytest.raises(InputError) as e:
        pl.fill_gaps(gone, "two.mp4", 0.25, ("left", "right"))
    assert "no right palm marker" in _one_line(e) and "--marker-rgb-right" in str(e.value)


@pytest.mark.slow
def test_place_paths_mirrors_the_left_path(region):
    cfg = mt.default_config()
    right_region = mt.mirror_u(region, 640)
    both = mt.place_paths(mt.shape_loop("heart"), [region, right_region], [1, -1], 640, cfg)
    left = mt.place_path(mt.shape_loop("heart"), region, cfg)
    assert both.shape == (512, 4) and np.allclose(both[:, :2], left)
    assert np.allclose(both[:, 2:], mt.mirror_u(left, 640))
    fixed = cfg._replace(centre=tuple((left.max(0) + left.min(0)) / 2), size=bab.path_size(left), lag=0.25)  # skips the search
    lagged = mt.place_paths(mt.shape_loop("heart"), [region, right_region], [1, -1], 640, fixed)
    assert np.allclose(lagged[:, :2], left) and np.allclose(lagged[128:, 2:], both[:-128, 2:])  # a quarter period behind


def test_missing_right_marker_or_control(tmp_path):
    xml = open(puppet.ASSET).read()
    nomarker = tmp_path / "nomarker_right.xml"
    nomarker.write_text(xml.replace('<site name="marker_right"', '<site name="sticker_right"'))
    v = tmp_path / "plain.mp4"
    _write_video(v, [np.full((480, 640, 3), 120, np.uint8)] * 3)
    with pytest.raises(InputError) as e:
        pl.imitate(str(v), _both(puppet=str(nomarker)), str(tmp_path / "out"))
    assert "'marker_right'" in _one_line(e) and str(nomarker) in str(e.value)
    assert not (tmp_path / "out").exists()
    # The left-only pipeline does not need it.
    assert pl.make_env(pl.default_config(puppet=str(nomarker))).config.markers == ("marker",)
    nocontrol = tmp_path / "nocontrol.xml"
    nocontrol.write_text(xml.replace('name="mentor_right"', 'name="bar_right"'))
    with pytest.raises(InputError) as e:
        pl.record_mentor(str(tmp_path / "m.mp4"), config=_both(puppet=str(nocontrol)))
    assert "'mentor_right'" in _one_line(e) and "right arm" in str(e.value)
    with pytest.raises(InputError) as e:
        pl.make_envs(_both(marker_rgb_right=(0.8, 0.1, 0.1)))
    assert "too alike" in _one_line(e)


@pytest.mark.slow  # 6-7 s: in the full suite, so the fast lane stays near 3 minutes on a fresh machine
def test_mentor_draws_with_both_palms(both_envs):
    limbs, env, arms = both_envs
    cfg = mt.default_config(loops=2.0, lead_in=3.0)
    regions = [mt.reachable_region(a, 6) for a in arms]
    path = mt.place_paths(mt.shape_loop("heart"), regions, [l.side for l in limbs], 640, cfg)
    perf = mt.perform(env, path, cfg, limbs=limbs)
    per = int(round(cfg.period * perf.rate))
    assert perf.uv.shape == (2 * per, 4) and perf.control.shape == (2 * per, 10)
    for k in range(2):
        uv, p = perf.uv[per:, 2 * k: 2 * k + 2], path[:, 2 * k: 2 * k + 2]
        d = cyc.polyline_distance(uv, p)
        assert np.sqrt(np.mean(d**2)) < 0.05 * bab.path_size(p), k
    # Each control moved, and toward its own side: the right one is the left one's mirror image.
    ctl = perf.control
    assert np.ptp(ctl[:, 2]) > 0.01 and np.ptp(ctl[:, 7]) > 0.01
    assert np.all(ctl[:, 0] > 0) and np.all(ctl[:, 5] < 0)
