"""Imitation on the real rig (issue 20, part 2): `cpgjax imitate --inverse DIR`, `cpgjax stream --record`
and `cpgjax demo --rig`.

Fast: the pure pieces (the recording resampled onto the puppet's time, the babbling folder read back,
old and new) and bad input, each one line and exit 2 before anything heavy. Slow: `cpgjax demo --rig`
shrunk (a small loop, few trials, the rig at 4x), end to end over the pty and the MJPEG stream."""
import contextlib
import json
import os
import re
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax import cli  # noqa: E402
from cpgjax.errors import InputError  # noqa: E402
from cpgjax.live import recording as rec_io  # noqa: E402
from tests.conftest import alone  # noqa: E402


def _one_line_error(capsys, pattern):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cpgjax: error: "), err
    assert re.search(pattern, err), err
    return err


def _video(path, size=(160, 120), frames=60, fps=20.0, centre=(80, 60), radius=20.0):
    """A red disk going round a circle on grey: a mentor video of ``size``."""
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        img = np.full((size[1], size[0], 3), 90, np.uint8)
        a = 2 * np.pi * i / 20
        cv2.circle(img, (int(centre[0] + radius * np.cos(a)), int(centre[1] + radius * np.sin(a))), 6, (20, 20, 215), -1)
        w.write(img)
    w.release()
    return str(path)


def _babble_dir(folder, size=(160, 120), path_centre=(80, 60), with_size=True, preview=None):
    """A babbling folder as `cpgjax babble` leaves it: the log's header, an inverse model, a report."""
    from cpgjax.imitation import babbling as bab
    from cpgjax.imitation import inverse
    from cpgjax.live import record

    os.makedirs(folder)
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    path = np.stack([path_centre[0] + 20 * np.cos(a), path_centre[1] + 20 * np.sin(a)], 1)
    header = {"path": path.tolist(), "seed": 0, "config": {}, "low": [0.0, 0.0], "high": [0.13, 0.25],
              "prototype": [215.0, 20.0, 20.0]}
    if with_size:
        header["camera_size"] = list(size)
    record.create(str(folder), header).close()
    params = {"0": {"w": np.zeros((2, 2), np.float32), "b": np.zeros(2, np.float32)}}
    inverse.save_inverse(os.path.join(folder, "inverse.npz"), bab.InverseModel(params, np.zeros(2), np.ones(2), np.zeros(2), np.ones(2)))
    if preview is not None:
        _video(os.path.join(folder, "preview-1.avi"), size=preview, frames=2)
    return str(folder)


# ---------------------------------------------------------------- the recording, resampled


def test_frames_that_come_when_they_come_are_resampled_onto_the_puppets_time():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.05, 0.09, 60))  # a camera's irregular arrivals (wall s)
    uv = [(10.0 * t, 5.0 - t) for t in times]
    uv[7] = uv[30] = None  # two frames without the marker
    at = rec_io.grid(times[5], times[50], rate=20.0, factor=2.0)
    assert np.allclose(np.diff(at), 1 / 40) and at[-1] <= times[50]  # 20 samples a puppet s = 40 a wall s at 2x
    out, idx = rec_io.resample(times, uv, at)
    assert np.allclose(out[:, 0], 10 * at) and np.allclose(out[:, 1], 5 - at)  # linear between the frames it was found in
    assert np.all(times[idx] <= at + 1e-12) and np.all((idx == len(times) - 1) | (times[np.minimum(idx + 1, 59)] > at))


def test_a_recording_that_mostly_lost_the_marker_is_one_line():
    times = np.arange(40) * 0.1
    uv = [None if i % 2 else (1.0, 2.0) for i in range(40)]
    with pytest.raises(InputError, match="missing from 4[89]% of the frames"):
        rec_io.resample(times, uv, rec_io.grid(0.0, 3.9, 10.0, 1.0))
    with pytest.raises(InputError, match="no marker found"):
        rec_io.resample(times, [None] * 40, rec_io.grid(0.0, 3.9, 10.0, 1.0))
    with pytest.raises(InputError, match="too few ticks"):
        rec_io.playing([(0.0, 0, np.zeros(2))], None)


def test_only_the_ticks_that_played_the_cpg_count():
    ticks = [(0.01 * k, k, np.array([k, -k], float)) for k in range(300)]
    assert rec_io.playing(ticks, 200) == (0.0, 1.99)  # ticks 200.. are the ramp to rest
    q = rec_io.commands_at(ticks, np.array([0.005, 1.0]), [1, 0])
    assert np.allclose(q, [[-0.5, 0.5], [-100, 100]])


def test_the_recorded_frames_become_a_video_at_the_samples_rate(tmp_path):
    import cv2
    from cpgjax.live.camera import Frame

    rec = rec_io.Recording(str(tmp_path), fps=15.0)
    for i in range(4):
        img = np.full((48, 64, 3), 40 * i, np.uint8)
        rec.on_frame(Frame(i + 1, 0.1 * i, (float(i), 2.0) if i != 2 else None, (64, 48)), img)
    rec.close()
    rec.on_frame(Frame(5, 0.5, None, (64, 48)), img)  # a frame after the close is dropped
    assert np.allclose(rec.times, [0.0, 0.1, 0.2, 0.3]) and rec.uv[2] is None and rec.size == (64, 48)
    n = rec_io.write_video(rec.avi, np.array([0, 0, 1, 3, 3]), str(tmp_path / "imitator.mp4"), 20.0)
    cap = cv2.VideoCapture(str(tmp_path / "imitator.mp4"))
    grey = [cap.read()[1][..., 0].mean() for _ in range(n)]
    assert n == 5 and np.allclose(grey, [0, 0, 40, 120, 120], atol=6) and cap.get(cv2.CAP_PROP_FPS) == 20.0
    rec.remove()
    assert not os.path.exists(rec.avi)


def test_the_ramp_onto_the_cpg_ends_with_the_first_run_of_slew_limited_ticks():
    bound = np.array([0.001, 0.002])
    q = [np.array([0.0, 0.0])]
    for k in range(1, 200):  # slewing at the bound for 50 ticks, then a slow CPG, then one fast stretch
        step = bound if k <= 50 else (bound * 0.5 if not 120 <= k < 125 else bound)
        q.append(q[-1] + step * np.sign(np.sin(k / 20.0) + 2))
    ticks = [(0.01 * k, k, x) for k, x in enumerate(q)]
    assert rec_io.caught_up(ticks, bound) == pytest.approx(0.50)  # not the fast stretch at 1.2 s
    assert rec_io.caught_up([(0.0, 0, np.zeros(2)), (0.01, 1, np.zeros(2))], bound) == 0.0  # no ramp at all


# ---------------------------------------------------------------- the babbling folder


def test_a_babbling_folder_records_its_cameras_size_and_an_old_one_is_read_from_its_preview(tmp_path):
    from cpgjax.live import imitate
    from cpgjax.live.babble import _with_camera_size

    assert _with_camera_size({"seed": 0}, None, (320, 240), "0") == {"seed": 0, "camera_size": [320, 240]}
    old = type("D", (), {"header": {"camera_size": [640, 480]}})
    with pytest.raises(InputError, match="gives 320x240 frames but the log began with 640x480"):
        _with_camera_size(None, old, (320, 240), "0")
    assert _with_camera_size(None, type("D", (), {"header": {}}), (320, 240), "0") is None  # an old log: resumed as it is
    b = imitate.babbled(_babble_dir(tmp_path / "new"))
    assert b.kind == "rig" and b.camera_size == (160, 120) and np.allclose(b.prototype, [215, 20, 20]) and b.high.tolist() == [0.13, 0.25]
    assert imitate.babbled(_babble_dir(tmp_path / "old", with_size=False, preview=(176, 144))).camera_size == (176, 144)
    with pytest.raises(InputError, match="does not record the camera's frame size"):
        imitate.babbled(_babble_dir(tmp_path / "older", with_size=False))
    sim = _babble_dir(tmp_path / "sim")  # a simulated run's folder: an inverse model and the pipeline's report, no log
    os.remove(os.path.join(sim, "babble.jsonl"))
    with pytest.raises(InputError, match="neither a babble.jsonl .* nor a report.json of a simulated babbling"):
        imitate.babbled(sim)
    with open(os.path.join(sim, "report.json"), "w") as f:
        json.dump({"babbling": {"finished": 8}}, f)
    b = imitate.babbled(sim)
    assert b.kind == "simulated" and b.camera_size == (640, 480) and b.prototype is None and b.path is None


@pytest.mark.parametrize("case, pattern", [
    ("missing", "is not a folder"),
    ("unfinished", "holds no inverse.npz: its babbling did not finish: `cpgjax babble --resume"),
    ("size", "is 320x240 but the camera that babbled in .* is 160x120: film the mentor with the same camera at the same size"),
    ("elsewhere", "lies .* from the path babbled in .*: babble along it \\(cpgjax babble --path .*mentor_path.npy"),
    ("both", "one arm's inverse model: imitate with --limbs left"),
    ("batch", "drop --babble-batch and --babble-trials"),
])
def test_imitate_with_a_bad_inverse_folder_or_video_is_one_line_and_exit_2(tmp_path, capsys, case, pattern):
    video = _video(tmp_path / "mentor.mp4", size=(320, 240) if case == "size" else (160, 120))
    folder = str(tmp_path / "bab")
    if case == "unfinished":
        _babble_dir(folder)
        os.remove(os.path.join(folder, "inverse.npz"))
    elif case != "missing":
        _babble_dir(folder, path_centre=(40, 30) if case == "elsewhere" else (80, 60))
    extra = {"both": ["--limbs", "both"], "batch": ["--babble-batch", "4"]}.get(case, [])
    assert cli.main(["imitate", video, "--inverse", folder, "--out", str(tmp_path / "out"), "--quiet", *extra]) == 2
    _one_line_error(capsys, pattern)
    assert not os.path.exists(tmp_path / "out" / "cpg.npz")


def test_the_mentor_and_the_filming_camera_must_agree_in_size(tmp_path):
    from cpgjax.imitation import pipeline
    from cpgjax.live import imitate
    from cpgjax.vision import marker

    video = _video(tmp_path / "m.mp4", size=(160, 120))
    det = marker.Detector(np.array([215.0, 20, 20]), position="centroid")
    with pytest.raises(InputError, match="is 160x120 but --camera http://x is 640x480"):
        imitate.watch(video, det, (640, 480), pipeline.default_config(progress=False), "--camera http://x")
    loop = imitate.watch(video, det, (160, 120), pipeline.default_config(progress=False), "--camera x")
    assert abs(loop.fit.cycle.period - 1.0) < 0.02 and np.allclose(loop.visual.mean(0), (80, 60), atol=1.5)


@pytest.mark.parametrize("extra, pattern", [
    (["--camera", "0"], "--camera only go with --record DIR"),
    (["--mentor", "m.mp4", "--time-factor", "2"], "--mentor, --time-factor only go with --record DIR"),
    (["--record", "{tmp}/r"], "--record needs --camera SOURCE .* and --mentor VIDEO"),
    (["--record", "{tmp}/r", "--camera", "0", "--mentor", "m.mp4", "--dry-run"], "drop --dry-run"),
])
def test_stream_record_options_are_checked_before_anything_opens(tmp_path, capsys, extra, pattern):
    argv = ["stream", str(tmp_path / "none.npz"), "--device", "maestro:/dev/null", "--calibration", str(tmp_path / "none.toml")]
    assert cli.main(argv + [a.format(tmp=tmp_path) for a in extra]) == 2
    _one_line_error(capsys, pattern)


def test_demo_rig_options_are_checked_before_anything_starts(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--trials", "5"]) == 2
    _one_line_error(capsys, "--trials only go with --rig")
    assert cli.main(["demo", "--rig", "--limbs", "both", "--out", str(tmp_path / "d")]) == 2
    _one_line_error(capsys, "drop --limbs both")
    assert cli.main(["demo", "--rig", "--time-factor", "9", "--out", str(tmp_path / "d")]) == 2
    _one_line_error(capsys, "time factor 9.0 must be a number in \\(0, 4\\]")
    assert not os.path.exists(tmp_path / "d")
    os.makedirs(tmp_path / "d" / "babble")
    (tmp_path / "d" / "babble" / "babble.jsonl").write_text("{}\n")
    assert cli.main(["demo", "--rig", "--out", str(tmp_path / "d")]) == 2
    _one_line_error(capsys, "holds an earlier run's babbling: give demo --rig a new --out folder")


# ---------------------------------------------------------------- on the rig


@pytest.fixture(scope="module")
def rig_demo(tmp_path_factory):
    """`cpgjax demo --rig` shrunk: a small ellipse at the demo's place, 400 trials at most, the rig at 4x. Seed 2's
    random start has both strings taut, 14 px below the ellipse (every move shows in the picture): on a loaded
    host seed 0's start, where the hand's string hangs slack, once met no approach goal in 300 trials."""
    from cpgjax.imitation import mentor as mt
    from cpgjax.live import demo

    out = str(tmp_path_factory.mktemp("rig") / "demo")
    run_cli = demo._cli

    def played_alone(argv, what, timeout=None):  # the filmed stream's period is a wall-clock figure
        with (alone() if argv[0] == "stream" else contextlib.nullcontext()):
            return run_cli(argv, what, timeout)

    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(demo, "_cli", played_alone)
    d = demo.RigDemo(time_factor=4.0, trials=400, seed=2, inverse_steps=800, fit_steps=1000, progress=False,
                     mentor=mt.default_config(shape="ellipse", size=14.0, period=4.0, loops=4.0))
    try:
        return out, demo.run(out, d)
    finally:
        monkeypatch.undo()


@pytest.mark.slow
@pytest.mark.xdist_group("rig")  # one worker builds the rig demo for all three
def test_demo_rig_shrunk_runs_the_whole_real_robot_path_and_reports_the_imitator_against_the_mentor(rig_demo):
    """Babbling over the pty and the MJPEG stream, imitate --inverse, the CPG streamed over the pty while
    the rig's stream is filmed: the outputs `cpgjax demo` writes, and the imitator's loop near the mentor's."""
    out, s = rig_demo
    for name in ("mentor.mp4", "imitator.mp4", "report.json", "fig8.png", "cpg.npz", "babble/inverse.npz", "babble/babble.jsonl"):
        assert os.path.isfile(os.path.join(out, name)), name
    rep = json.load(open(os.path.join(out, "report.json")))
    assert rep == json.loads(json.dumps(s, default=float))
    assert rep["babbling"]["swept"] and rep["inverse"]["kind"] == "rig" and rep["inverse"]["camera_size"] == [640, 480]
    c = rep["imitator_tracked"]
    # At 4x the rig films its 15 wall frames a second, under 4 a puppet second: the loose bounds of a shrunk run.
    assert c["nrmse"] < 0.15 and c["period_error"] < 0.05 and rep["camera"]["frames"] > 20, c
    assert rep["stream"]["reason"] == "duration reached" and rep["stream"]["released"]
    import cv2  # OpenCV reads the imitator's video back

    cap = cv2.VideoCapture(os.path.join(out, "imitator.mp4"))
    assert cap.read()[1].shape == (480, 640, 3) and abs(cap.get(cv2.CAP_PROP_FPS) - 20.0) < 0.01
    assert not any(f.startswith(".camera-recording") for f in os.listdir(out))


@pytest.mark.slow
@pytest.mark.xdist_group("rig")  # one worker builds the rig demo for all three
def test_the_rig_demos_babbling_swept_its_path_saved_the_inverse_and_reprojected_it(rig_demo):
    """`cpgjax babble` on the rig at 4x, as the demo ran it (a process of its own over the pty and the MJPEG
    stream): Table I to the end, then the inverse model (the file `cpgjax imitate` loads) commanded along the
    path, as the camera sees it, and the preview it filmed."""
    import cv2  # OpenCV reads the preview back
    from cpgjax.imitation import babbling as bab
    from cpgjax.imitation import inverse
    from cpgjax.live import record

    out = os.path.join(rig_demo[0], "babble")
    rep = json.load(open(os.path.join(out, "report.json")))
    assert rep["swept"] and rep["exit_status"] == 0 and rep["reprojection_points"] >= 5 and rep["reprojection_px"] < 1.0, rep
    log = record.read(out)
    cmds = bab.predict(inverse.load_inverse(os.path.join(out, "inverse.npz")), np.asarray(log.header["path"]))
    assert cmds.shape[1] == 2 and np.all(np.isfinite(cmds))
    assert sum(x["kind"] == "reproject" for x in log.records) == rep["reprojection_points"]
    cap = cv2.VideoCapture(os.path.join(out, "preview-1.avi"))
    ok, frame = cap.read()
    assert ok and frame.shape == (480, 640, 3) and cap.get(cv2.CAP_PROP_FRAME_COUNT) > 50


@pytest.mark.slow
@pytest.mark.xdist_group("rig")  # one worker builds the rig demo for all three
def test_a_camera_dropped_while_the_cpg_plays_ends_the_record_in_one_line_and_the_servos_rest(rig_demo, tmp_path):
    import subprocess
    import sys
    from cpgjax.rig import config as rc
    from cpgjax.rig.rig import Rig

    out, _ = rig_demo
    with alone(), Rig(rc.default_config(time_factor=4.0)) as r:
        argv = [sys.executable, "-m", "cpgjax.cli", "stream", os.path.join(out, "cpg.npz"), "--device", r.device, "--calibration",
                r.calibration_path, "--record", str(tmp_path / "rec"), "--camera", r.url, "--mentor", os.path.join(out, "mentor.mp4"),
                "--marker-samples", os.path.join(out, "marker_samples.npy"), "--time-factor", "4", "--duration", "6"]
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + 60
        while r.maestro.target_packets < 100 and time.monotonic() < end:  # the stream has played for a second
            time.sleep(0.1)
        r.drop_camera()
        _, err = p.communicate(timeout=60)
        assert r.maestro.released
    lines = err.strip().splitlines()
    assert p.returncode == 1 and "Traceback" not in err, err
    assert "ramped to rest and released 2 servo(s)" in lines[-2] and lines[-1].startswith("cpgjax: record: camera lost while the CPG played"), err
    assert not os.path.exists(tmp_path / "rec" / "report.json")
