"""The hardware-in-the-loop rig: serial bytes through a pty move the simulated puppet, its camera
is a real MJPEG stream OpenCV opens, and the faults (camera dropped, port vanished, marker
covered) are what a client sees. Rendering runs as in the imitation tests (MUJOCO_GL=egl, the
GL libraries .ci/run installs): no skip when it is missing, the tests fail."""
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
import serial

os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax import cli  # noqa: E402
from cpgjax.errors import InputError  # noqa: E402
from cpgjax.hardware import calibration as calib  # noqa: E402
from cpgjax.hardware import maestro as ms  # noqa: E402
from cpgjax.marionette import puppet  # noqa: E402
from cpgjax.rig import config as rc  # noqa: E402
from cpgjax.rig import servos as rs  # noqa: E402
from cpgjax.rig.rig import Rig  # noqa: E402
from cpgjax.vision import marker  # noqa: E402
from tests.conftest import alone  # noqa: E402

RED = np.array(puppet.MARKER_RGB) * 255


def _cfg(**kw):
    return rc.default_config(**{"time_factor": 2.0, "fps": 15.0, **kw})


def _detect(frame_bgr):
    return marker.detect(frame_bgr[..., ::-1], RED)


def _live_frame(cap, seconds=0.6):
    """Read frames for ``seconds`` (draining what was buffered); the last one."""
    t_end, frame = time.monotonic() + seconds, None
    while time.monotonic() < t_end:
        ok, f = cap.read()
        assert ok, "the rig's stream stopped giving frames"
        frame = f
    return frame


def _settle(r, timeout=6.0):
    """Wait until the marker's exact pixel stops moving (the strings swing for a while)."""
    last, still_since, t_end = r.marker_uv(), time.monotonic(), time.monotonic() + timeout
    while time.monotonic() < t_end:
        time.sleep(0.05)
        uv = r.marker_uv()
        if np.abs(uv - last).max() > 0.3:
            still_since = time.monotonic()
        last = uv
        if time.monotonic() - still_since > 0.4:
            return uv
    raise AssertionError("the puppet did not settle")


def _pulses_qus(lengths):
    smap = rs.ServoMap(1000.0, 2000.0, 0.25, 0.02, 8)
    return [int(round(4 * p)) for p in rs.pulse_of(smap, lengths)]


def test_limb_servos_are_the_puppets():
    assert rc.LIMB_SERVOS == {"left": puppet.LEFT_ARM, "both": puppet.LEFT_ARM + puppet.RIGHT_ARM}


def test_servo_map_inverts_the_written_calibration(tmp_path):
    smap = rs.ServoMap(1000.0, 2000.0, 0.25, 0.02, 8)
    text = rs.calibration_text(smap, (0, 1), rs.menv.default_config(), lambda s: ((0.0, 0.13), (0.0, 0.25))[s])
    path = tmp_path / "servos.toml"
    path.write_text(text)
    cal = calib.load(str(path))
    assert [s.channel for s in cal.servos] == [0, 1] and cal.kind == "maestro"
    t = calib.table(cal)
    q = np.array([0.07, 0.21])
    qus = calib.device_units(cal, calib.to_output(t, calib.clamp(t, q)))
    positions = np.zeros(24)
    positions[:2] = qus
    got = rs.spool_lengths(smap, positions)
    np.testing.assert_allclose(got[:2], q, atol=1e-4)  # a quarter-µs is 25 nm of string
    np.testing.assert_allclose(got[2:], 0.02)  # channels with no pulses hold the idle length


def test_serial_bytes_move_the_puppet_and_the_stream_shows_it():
    with Rig(_cfg()) as r:
        cap = cv2.VideoCapture(r.url)
        assert cap.isOpened() and cap.getBackendName() == "FFMPEG"
        before = _settle(r)
        seen = _detect(_live_frame(cap, 0.3))
        assert seen is not None and np.abs(np.array(seen) - before).max() < 3.0
        with serial.Serial(r.pty_path, timeout=0.2) as port:
            port.write(ms.set_multiple_targets(0, _pulses_qus([0.11, 0.22])))
            port.flush()
            after = _settle(r)
        seen = _detect(_live_frame(cap))
        cap.release()
        assert np.linalg.norm(after - before) > 40  # the arm went up
        assert seen is not None and np.abs(np.array(seen) - after).max() < 3.0, (seen, after)
        assert r.stats()["slips"] == 0


def test_drop_camera_ends_the_stream_and_refuses_new_clients():
    with Rig(_cfg()) as r:
        cap = cv2.VideoCapture(r.url)
        assert cap.read()[0]
        r.drop_camera()
        t_end = time.monotonic() + 3.0
        while cap.read()[0]:  # frames already in the socket may still come
            assert time.monotonic() < t_end, "the stream kept giving frames after drop_camera"
        cap.release()
        assert not cv2.VideoCapture(r.url).isOpened()


def test_vanish_port_makes_the_host_write_fail():
    with Rig(_cfg()) as r:
        port = serial.Serial(r.pty_path, timeout=0.1, write_timeout=0.5)
        port.write(ms.set_target(0, _pulses_qus([0.08])[0]))
        r.vanish_port()
        with pytest.raises((serial.SerialException, OSError)):
            for _ in range(5):
                port.write(ms.set_target(0, 6000))
                port.flush()
                time.sleep(0.02)
        port.close()
        assert r.stats()["port_vanished"]


def test_cover_marker_hides_it_from_tracking_then_it_returns():
    with Rig(_cfg()) as r:
        cap = cv2.VideoCapture(r.url)
        assert _detect(_live_frame(cap, 0.3)) is not None
        r.cover_marker(1.0)
        t_end, hidden = time.monotonic() + 1.0, False
        while time.monotonic() < t_end and not hidden:
            hidden = _detect(cap.read()[1]) is None
        assert hidden, "the marker was still tracked while covered"
        assert r.frame_info().marker_shown is False
        time.sleep(1.0)
        assert _detect(_live_frame(cap, 0.5)) is not None
        cap.release()
        with pytest.raises(InputError):
            r.cover_marker(0)


@pytest.mark.parametrize("argv", [["--fps", "0"], ["--size", "10x"], ["--time-factor", "-1"], ["--port", "70000"],
                                  ["--seconds", "x"], ["--calibration-out", "servos.txt"]])
def test_bad_input_is_one_line_and_exit_2(argv, capsys):
    assert cli.main(["rig", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpgjax: error: ") and err.count("\n") == 1


def test_a_stalled_physics_slips_and_says_so():
    lines = []
    with Rig(_cfg(), warn=lines.append) as r:
        with r.physics.lock:  # the physics cannot step for 0.6 s of wall time (1.2 s simulated at 2x)
            time.sleep(0.6)
        time.sleep(0.1)
        st = r.stats()
    assert st["slips"] >= 1 and st["slipped_s"] > 0.6
    assert any("the physics fell" in line and "cannot keep up" in line for line in lines), lines


def test_a_taken_port_is_one_line_and_exit_2(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert cli.main(["rig", "--port", str(s.getsockname()[1])]) == 2
    err = capsys.readouterr().err
    assert "Address already in use" in err and err.count("\n") == 1


def test_the_rig_refuses_to_overwrite_a_file_it_did_not_write(tmp_path):
    mine = tmp_path / "servos.toml"
    mine.write_text("[controller]\n")
    with pytest.raises(InputError, match="not a calibration the rig wrote"):
        Rig(_cfg(calibration_out=str(mine))).start()


@pytest.mark.slow
@pytest.mark.xdist_group("rig")  # its 1x stream runs alone (below): early, beside short tests (conftest._order)
def test_cpgjax_stream_over_the_rig_moves_the_puppet(tmp_path):
    from cpgjax import fit, save, shapes  # a fit only for the slow lane

    demo = shapes.make_demo("ellipse", loops=4, period=3.0, noise=0.005, seed=3, scale=np.array([0.03, 0.06]),
                            offset=np.array([0.065, 0.12]))  # spool lengths (m) inside the left arm's range
    path = str(tmp_path / "spools.npz")
    save(path, fit.fit(demo, 100.0, config=fit.default_config(width=16, steps=1200)).model)
    # The rig's physics runs at 1x wall time: alone (conftest), or a loaded host's other worker can starve it
    # (CI: it fell 1.19 s behind, and the release was still unread at the check below).
    with alone(), Rig(_cfg(time_factor=1.0, calibration_out=str(tmp_path / "servos.toml"))) as r:
        uv, done = [], threading.Event()

        def sample():
            while not done.is_set():
                uv.append(r.marker_uv())
                time.sleep(0.05)

        th = threading.Thread(target=sample)
        th.start()
        try:
            rc_ = cli.main(["stream", path, "--device", r.device, "--calibration", r.calibration_path, "--duration", "3", "--rate", "50"])
        finally:
            done.set()
            th.join()
        assert rc_ == 0
        end = time.monotonic() + 5.0  # the release's bytes are written; the emulated controller reads them on its thread
        while not r.maestro.released and time.monotonic() < end:
            time.sleep(0.02)
        assert r.maestro.target_packets > 100 and r.maestro.released
        span = np.ptp(np.array(uv), axis=0)
        assert span.max() > 30, span


@pytest.mark.slow
def test_the_command_prints_its_lines_and_exits_0_on_sigterm(tmp_path):
    out = tmp_path / "servos.toml"
    p = subprocess.Popen([sys.executable, "-m", "cpgjax.cli", "rig", "--calibration-out", str(out), "--fps", "10"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [p.stdout.readline() for _ in range(3)]
        assert lines[0].startswith("device: maestro:/dev/") and lines[1].startswith("camera: http://127.0.0.1:")
        assert lines[2].strip() == f"calibration: {out}" and calib.load(str(out)).kind == "maestro"
        cap = cv2.VideoCapture(lines[1].split(" ", 1)[1].strip())
        assert cap.read()[0]
        cap.release()
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "rig stopped by SIGTERM" in err and err.count("\n") == 1, err


def test_a_render_failure_mid_run_ends_the_stream(monkeypatch):
    lines = []
    with Rig(_cfg(), warn=lines.append) as r:
        cap = cv2.VideoCapture(r.url)
        assert cap.read()[0]
        monkeypatch.setattr(r.camera, "_frame", lambda _r: 1 / 0)
        t_end = time.monotonic() + 3.0
        while cap.read()[0]:
            assert time.monotonic() < t_end, "the stream froze instead of ending"
        cap.release()
        assert r.stats()["camera_error"].startswith("the camera stopped (ZeroDivisionError")
    assert any("its stream ends" in line for line in lines)
