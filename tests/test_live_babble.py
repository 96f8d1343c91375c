"""cpgjax babble: Table I on real servos through a real camera (issue 20, part 1).

Fast: the pure pieces (settle detection, the log and its torn last line, the trail a log
replays to) with no rig. Slow: the real rig (pty serial bytes, the MJPEG stream through
OpenCV, real files, a real subprocess killed with SIGKILL) and each stop path."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax import cli  # noqa: E402
from cpgjax.errors import InputError  # noqa: E402
from cpgjax.imitation import babbling as bab  # noqa: E402
from cpgjax.live import record, settle  # noqa: E402
from cpgjax.live import trail as tr  # noqa: E402


# ---------------------------------------------------------------- settle detection


def _feed(s, readings):
    for t, uv in readings:
        v = s.feed(t, uv)
        if v is not None:
            return v
    return None


def test_a_swinging_marker_is_judged_once_it_settles():
    c = settle.SettleConfig(tol=0.5, window=0.5, frames=4, dead=0.3, timeout=5.0)
    t = np.arange(0, 4, 1 / 15)
    amp = 20 * np.exp(-t / 0.4)
    swing = np.stack([100 + amp * np.cos(2 * np.pi * t / 0.7), 50 + 0 * t], 1)
    v = _feed(settle.Settler(c, 0.0), zip(t, swing))
    assert v is not None and v.settled
    # Decided once a whole window agrees (a few frames at a turning point of the swing do not):
    # by then the swing is under the tolerance, and not long before.
    k = int(np.searchsorted(t, v.t))
    assert amp[k - 7] < 1.0 and amp[k - 14] > 0.5 and abs(v.uv[0] - 100) < 0.5


def test_frames_before_the_dead_time_and_missing_markers_do_not_count():
    c = settle.SettleConfig(tol=0.5, window=0.1, frames=3, dead=0.3, timeout=5.0)
    s = settle.Settler(c, 10.0)
    # Still at the old pose in the first frames (camera latency): ignored.
    assert _feed(s, [(10.0 + i / 15, (5.0, 5.0)) for i in range(4)]) is None
    # Two readings, a frame without the marker, two more: no three in a row yet.
    assert _feed(s, [(10.4, (7.0, 7.0)), (10.47, (7.0, 7.0)), (10.53, None), (10.6, (7.0, 7.0)), (10.67, (7.1, 7.0))]) is None
    v = s.feed(10.73, (7.0, 7.1))
    assert v is not None and v.settled and np.allclose(v.uv, [7.0333, 7.0333], atol=1e-3)


def test_a_marker_that_never_settles_is_judged_unsettled_at_the_timeout():
    c = settle.SettleConfig(tol=0.5, window=0.5, frames=4, dead=0.3, timeout=2.0)
    t = np.arange(0, 5, 1 / 15)
    v = _feed(settle.Settler(c, 0.0), ((ti, (100 + 5 * np.sin(9 * ti), 50.0)) for ti in t))
    assert v is not None and not v.settled and 2.0 <= v.t < 2.1
    # A covered marker restarts the timeout: the first reading after it is not taken unsettled.
    s = settle.Settler(c, 0.0)
    assert _feed(s, [(0.5 + i * 0.1, None) for i in range(30)]) is None
    assert s.feed(3.6, (100.0, 50.0)) is None


# ---------------------------------------------------------------- the log


def test_the_log_survives_a_torn_last_line_and_appends_after_it(tmp_path):
    a = record.create(str(tmp_path), {"seed": 3})
    recs = [{"kind": "trial", "i": i, "cmd": [0.1 * i, 0.2], "uv": [1.0, 2.0 + i], "t": 1.0 + i, "settled": True, "session": 1}
            for i in range(3)]
    for r in recs:
        a.append(r)
    a.close()
    log = tmp_path / record.LOG_NAME
    whole = log.read_bytes()
    log.write_bytes(whole + b'{"kind":"trial","i":3,"cmd":[0.3,')  # a kill in the middle of a write
    d = record.read(str(tmp_path))
    assert d.header["seed"] == 3 and d.records == recs and d.torn and d.good_bytes == len(whole)
    b = record.open_append(str(tmp_path), d)
    b.append({**recs[0], "i": 3})
    b.close()
    d2 = record.read(str(tmp_path))
    assert not d2.torn and [r["i"] for r in d2.records] == [0, 1, 2, 3]
    assert log.read_bytes().startswith(whole) and log.read_bytes().endswith(b"\n")


def test_a_corrupt_line_before_the_last_is_one_line_error(tmp_path):
    a = record.create(str(tmp_path), {})
    a.append({"kind": "trial", "i": 0})
    a.close()
    log = tmp_path / record.LOG_NAME
    log.write_bytes(log.read_bytes() + b"garbage\n" + record.record_line({"kind": "trial", "i": 1}))
    with pytest.raises(InputError, match="line 3 .*corrupt"):
        record.read(str(tmp_path))
    (tmp_path / record.LOG_NAME).write_bytes(b'{"not": "a log"}\n')
    with pytest.raises(InputError, match="not a cpgjax babbling log"):
        record.read(str(tmp_path))


# ---------------------------------------------------------------- the trail and resume


def _world(cmd):
    """A puppet whose marker is an affine function of the two commands (px)."""
    return np.array([400.0 + 600 * cmd[0] - 100 * cmd[1], 250.0 - 500 * cmd[1] + 80 * cmd[0]])


def _live(trials=600, seed=1):
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    path = bab.resample_closed(np.stack([445 + 15 * np.cos(th), 200 + 10 * np.sin(th)], 1), 4.0)
    return tr.make(bab.BabbleConfig(start_trials=1, trials=trials), path, np.zeros(2), np.array([0.13, 0.25]), seed)


def _babble(live, t, i, n, records, rows=None):
    for _ in range(n):
        if tr.finished(live, t, i):
            break
        plan = tr.propose(live, t, i)
        seen = _world(np.asarray(plan.tried, np.float64))
        records.append({"kind": "trial", "i": i, "cmd": [float(x) for x in np.asarray(plan.tried)], "uv": seen.tolist()})
        t, row = tr.judge(live, t, plan, i, seen)
        if rows is not None:
            rows.append(row)
        i += 1
    return t, i


def test_live_table_one_sweeps_a_path_and_a_replayed_log_goes_on_identically():
    live = _live()
    whole, rows_all = [], []
    t_all, n_all = _babble(live, tr.start(live), 0, 10_000, whole, rows_all)
    assert bool(t_all.done) and n_all < 600  # the path swept within the budget
    # Killed after 37 trials: the replay of what was logged continues exactly as the uninterrupted run.
    part = whole[:37]
    t, rows = tr.replay(live, part)
    assert len(rows) == 37 and all(np.array_equal(a, b) for r1, r2 in zip(rows, rows_all) for a, b in zip(r1, r2))
    rest: list = []
    t_res, n_res = _babble(live, t, 37, 10_000, rest)
    assert part + rest == whole and n_res == n_all and bool(t_res.done)
    # Its training pairs are those of babbling.interesting on the one-trail log, all on the path.
    x, y = bab.interesting(tr.babble_log(live, t_all, rows_all), 0)
    assert len(x) >= 8 and np.allclose(np.array([_world(c) for c in y]), x)
    assert np.min(np.linalg.norm(x[:, None] - live.path[None], axis=-1), axis=1).max() < 3.0


def test_a_log_of_another_seed_or_with_a_gap_is_refused():
    live = _live()
    recs: list = []
    _babble(live, tr.start(live), 0, 20, recs)
    with pytest.raises(InputError, match="another version or seed"):
        tr.replay(_live(seed=2), recs)
    with pytest.raises(InputError, match="index 6, expected 5"):
        tr.replay(live, recs[:5] + recs[6:])


# ---------------------------------------------------------------- bad input (no rig)


@pytest.fixture
def calibration(tmp_path):
    from cpgjax.rig import servos as rs  # the rig's calibration writer (MuJoCo's env config with it)

    smap = rs.ServoMap(1000.0, 2000.0, 0.25, 0.02, 8)
    path = tmp_path / "servos.toml"
    path.write_text(rs.calibration_text(smap, (0, 1), rs.menv.default_config(), lambda s: ((0.0, 0.13), (0.0, 0.25))[s]))
    return str(path)


@pytest.mark.parametrize("extra, message", [
    ([], "give --out DIR for a new run or --resume DIR"),
    (["--out", "{tmp}/a", "--resume", "{tmp}/b"], "give --out DIR for a new run or --resume DIR"),
    (["--resume", "{tmp}"], "no babble.jsonl there"),
    (["--out", "{tmp}/o", "--trials", "0"], "--trials must be at least 1"),
    (["--out", "{tmp}/o", "--centre", "1"], "--centre '1' is not U,V"),
    (["--out", "{tmp}/o", "--camera", "{tmp}/none.mp4"], "no such video file"),
    (["--out", "{tmp}/o", "--device", "dynamixel:/dev/null"], "is a maestro calibration"),
    (["--out", "{tmp}/o", "--path", "{tmp}/servos.toml"], "not available|unknown|shape"),
    (["--resume", "{tmp}", "--seed", "3"], "--resume takes the path, the seed and the rule from the log"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, calibration, capsys, extra, message):
    argv = ["babble", "--device", "maestro:/dev/null", "--calibration", calibration, "--camera", "http://127.0.0.1:9/x.mjpg"]
    argv += [a.format(tmp=tmp_path) for a in extra]
    # later options win: --camera / --device given again in `extra` replace the ones above
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cpgjax: error: "), err
    assert re.search(message, err), err


def test_a_folder_with_files_is_not_babbled_into(tmp_path, calibration, capsys):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    argv = ["babble", "--device", "maestro:/dev/null", "--calibration", calibration, "--camera", "0", "--out", str(tmp_path / "o")]
    assert cli.main(argv) == 2
    assert "is not empty" in capsys.readouterr().err and (tmp_path / "o" / "notes.txt").read_text() == "mine"


# ---------------------------------------------------------------- on the rig


def _rig(**kw):
    from cpgjax.rig import config as rc  # the rig (MuJoCo, its renderer, the pty) only for the slow lane
    from cpgjax.rig.rig import Rig  # the rig (MuJoCo, its renderer, the pty) only for the slow lane

    return Rig(rc.default_config(**{"time_factor": 2.0, "fps": 15.0, **kw}))


def _spawn(r, *args):
    argv = [sys.executable, "-m", "cpgjax.cli", "babble", "--device", r.device, "--calibration", r.calibration_path,
            "--camera", r.url, *args]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _records(out):
    path = os.path.join(out, record.LOG_NAME)
    return record.read(out).records if os.path.exists(path) else []


def _wait_records(p, out, n, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        recs = _records(out)
        if len(recs) >= n:
            return recs
        assert p.poll() is None, p.communicate()[1]
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n} records in {timeout} s")


def _ended(p, timeout=30.0):
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("babble hung after the fault") from None
    assert "Traceback" not in err, err
    return p.returncode, err.strip().splitlines()[-1]


@pytest.mark.slow
def test_kill_9_then_resume_loses_and_doubles_nothing_and_sigterm_rests(tmp_path):
    out = str(tmp_path / "run")
    with _rig() as r:
        p = _spawn(r, "--out", out, "--quiet")
        _wait_records(p, out, 4)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        before = open(os.path.join(out, record.LOG_NAME), "rb").read()
        n0 = len(record.parse(before).records)
        q = _spawn(r, "--resume", out, "--quiet")
        _wait_records(q, out, n0 + 3)
        q.send_signal(signal.SIGTERM)
        code, line = _ended(q)
        assert code == 143 and "stopped by SIGTERM; ramped to rest and released 2 servo(s)" in line, line
        assert r.maestro.released
    after = open(os.path.join(out, record.LOG_NAME), "rb").read()
    data = record.parse(after)
    good = record.parse(before).good_bytes
    assert after[:good] == before[:good]  # every pair logged before the kill is still there, unchanged
    assert [x["i"] for x in data.records] == list(range(len(data.records)))  # none lost, none doubled
    assert {x["session"] for x in data.records[:n0]} == {1} and {x["session"] for x in data.records[n0:]} == {2}
    # The resumed trials are the ones the uninterrupted rule proposes: the whole log replays.
    live = tr.make(bab.BabbleConfig(**data.header["config"]), data.header["path"], data.header["low"], data.header["high"],
                   data.header["seed"])
    tr.replay(live, data.records)
    import cv2  # OpenCV reads the previews back

    for name in ("preview-1.avi", "preview-2.avi"):  # the killed session's preview plays too
        cap = cv2.VideoCapture(os.path.join(out, name))
        assert cap.read()[0], name


@pytest.mark.slow
def test_a_covered_marker_is_waited_out_and_a_dropped_camera_stops_safely(tmp_path):
    out = str(tmp_path / "run")
    with _rig() as r:
        p = _spawn(r, "--out", out, "--quiet")
        n0 = len(_wait_records(p, out, 3))
        t_cover = time.time()
        r.cover_marker(2.0)
        _wait_records(p, out, n0 + 3, timeout=30)
        during = [x for x in _records(out) if t_cover + 0.5 < x["t"] < t_cover + 2.0]
        assert during == [] and p.poll() is None  # waited, not judged blind, not stopped
        r.drop_camera()
        code, line = _ended(p)
        assert r.maestro.released
    assert code == 1 and line.startswith("cpgjax: babble camera lost") and "ramped to rest and released 2 servo(s)" in line, line
    assert json.load(open(os.path.join(out, "report.json")))["exit_status"] == 1


@pytest.mark.slow
def test_a_vanished_port_stops_at_once_with_one_line(tmp_path):
    out = str(tmp_path / "run")
    with _rig() as r:
        p = _spawn(r, "--out", out, "--quiet")
        _wait_records(p, out, 2)
        r.vanish_port()
        code, line = _ended(p, 20)
    assert code == 1 and "serial port lost" in line and "device-side timeout" in line, line


@pytest.mark.slow
def test_a_marker_hidden_past_its_timeout_stops_safely(tmp_path):
    out = str(tmp_path / "run")
    with _rig() as r:
        p = _spawn(r, "--out", out, "--quiet", "--marker-timeout", "1.5")
        _wait_records(p, out, 2)
        r.cover_marker(8.0)
        code, line = _ended(p, 20)
        assert r.maestro.released
    assert code == 1 and "marker not seen for 1.5 s" in line and "ramped to rest and released 2 servo(s)" in line, line


def test_a_shape_path_is_placed_at_its_centre_with_its_longer_side():
    """``--path ellipse --size 8 --centre U,V`` (the babbling of `cpgjax demo --rig` and its test babble a
    recorded path's file instead): the shape's box is centred there, its longer side that size."""
    from cpgjax.live import babble

    for shape, size, centre in (("ellipse", 8.0, (300.5, 210.0)), ("heart", 30.0, (100.0, 400.0))):
        pts = babble.visual_path(shape, centre, size)
        lo, hi = pts.min(0), pts.max(0)
        assert pts.ndim == 2 and pts.shape[1] == 2 and np.all(np.isfinite(pts))
        assert np.allclose((lo + hi) / 2, centre, atol=0.05 * size) and max(hi - lo) == pytest.approx(size, rel=0.02), (shape, lo, hi)


def test_the_servo_side_on_a_dynamixel_bus_moves_holds_rests_and_releases():
    """The babbling's servo side over the DYNAMIXEL emulator's pty: the handshake, a slewed move, the
    command held through a settle wait longer than the Bus Watchdog, the health query, rest, torque off."""
    import tomllib

    from cpgjax.hardware import calibration as calib
    from cpgjax.hardware import emulator
    from cpgjax.hardware.cli import open_port  # pyserial with it
    from cpgjax.hardware.stream_stop import Stop
    from cpgjax.live import servos as sv

    servo = """
[[servo]]
joint = {j}
id = {i}
joint_range = [-1.0, 1.0]
position_range = [1024, 3072]
limits = [-0.6, 0.6]
rest = 0.0
max_speed = 4.0
"""
    cal = calib.parse(tomllib.loads('[controller]\nkind = "dynamixel"\nwatchdog = 0.1\n' + servo.format(j=0, i=1)
                                    + servo.format(j=1, i=2)), "test")
    assert [x.tolist() for x in sv.joint_limits(cal)] == [[-0.6, -0.6], [0.6, 0.6]]
    with emulator.DynamixelEmulator(ids=(1, 2), max_counts_per_s=None) as dev, open_port(dev.port, 57600) as port:
        s = sv.Servos(cal, port, Stop())
        s.start()
        s.move([0.5, -0.9])  # the second joint clamped into its limits
        t_end = time.monotonic() + 0.35  # 3.5 watchdog periods, as a settle wait is
        while time.monotonic() < t_end:
            s.hold()
            time.sleep(0.01)
        s.check()  # no Bus Watchdog error: the held command kept the bus alive
        assert dev.state()["goal"] == {1: 2560, 2: 1434}
        assert s.rest() is True and s.release()
        time.sleep(0.05)
        assert dev.state()["goal"] == {1: 2048, 2: 2048} and dev.released


def test_resume_refuses_a_log_the_rule_does_not_replay_before_anything_opens(tmp_path, calibration, capsys):
    live = _live()
    (tmp_path / "run").mkdir()
    a = record.create(str(tmp_path / "run"), {
        "path": live.path.tolist(), "seed": 1, "config": live.config._asdict(), "low": [0.0, 0.0], "high": [0.13, 0.25]})
    a.append({"kind": "trial", "i": 0, "cmd": [0.01, 0.02], "uv": [400.0, 200.0], "t": 0.0, "settled": True, "session": 1})
    a.close()
    argv = ["babble", "--device", "maestro:/dev/null", "--calibration", calibration, "--camera", "http://127.0.0.1:9/x.mjpg",
            "--resume", str(tmp_path / "run")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "trial 0 logged command [0.01, 0.02]" in err and "another version or seed" in err, err


@pytest.mark.slow
def test_a_controller_that_stops_answering_is_a_fault_after_a_few_tries_and_an_error_at_once(calibration, monkeypatch):
    from cpgjax.hardware import calibration as calib
    from cpgjax.hardware import emulator
    from cpgjax.hardware import maestro as ms
    from cpgjax.hardware.cli import open_port  # pyserial with it
    from cpgjax.hardware.stream_port import Fault
    from cpgjax.hardware.stream_stop import Stop
    from cpgjax.live import servos as sv

    monkeypatch.setattr(sv, "HEALTH_TIMEOUT_S", 0.05)
    cal = calib.load(calibration)
    with emulator.MaestroEmulator() as dev, open_port(dev.port, 115200) as port:
        s = sv.Servos(cal, port, Stop())
        s.start()
        s.move([0.05, 0.1])
        s.check()
        dev.raise_error(ms.ERR_TIMEOUT)
        with pytest.raises(Fault):  # the device says something is wrong: no second try
            s.check()
        dev.go_silent()
        with pytest.raises(Fault, match="no answer to Get Errors in 3 tries of 0.25 s"):
            s.check()
