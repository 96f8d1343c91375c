"""Hardening of `cpgjax stream` / `cpgjax calibrate`: wall-time duration, rate
limits, stop latency, strict JSON telemetry, and one-line refusals that leave
no files behind and open no port.

Timing tolerances. The stream ends at the first tick at or after
t0 + duration, so on time it ends exactly then and a late tick ends it late by
its lateness. A tick's lateness stays within a few ms even on a busy host, and
a signal reaches the first ramp packet within about ``STOP_CHECK_S`` plus one
tick; the bounds below allow 50 ms of lateness, an order of magnitude more,
so a loaded CI host still passes. Motion and ramp are measured where the
servos would see them: the emulator timestamps every target packet as it
reads it.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cpgjax import cli
from cpgjax import model as mdl
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import cli as hcli
from cpgjax.hardware import demo, emulator, streamer

LATE_S = 0.050  # lateness allowed at the end of a run on a loaded host (see module docstring)
# What streamer.run does before the first tick (gc.collect of a process holding JAX, the first
# CPG step, the handshake) is quick when idle but can exceed a second in a test worker that holds
# the whole suite's compiled programs. Not what these tests bound: the stop tests below time from
# the stop request, the duration tests from the first tick.
STARTUP_S = 5.0
STOP_S = 0.100  # a signal must take effect within this


def strict_loads(text):
    def no_constant(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=no_constant)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("hardening")
    m = demo.toy_model(2)
    mdl.save(str(d / "toy.npz"), m)
    out = {"dir": d, "toy": str(d / "toy.npz")}
    for kind in ("maestro", "dynamixel"):
        p = d / f"{kind}.toml"
        p.write_text(calib.template(m, kind))
        out[kind] = str(p)
    return out


def start_stream(files, dev, rate, *extra):
    cmd = [sys.executable, "-m", "cpgjax.cli", "stream", files["toy"], "--device", f"maestro:{dev.port}@1000000",
           "--calibration", files["maestro"], "--rate", str(rate), "--backend", "numpy", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def max_ramp_s(cal_path):
    """Longest rest ramp the calibration allows: from the far end of the limits at max_speed."""
    t = calib.table(calib.load(cal_path))
    far = np.maximum(np.abs(t.lim_hi - t.rest), np.abs(t.lim_lo - t.rest))
    return float(np.max(far / t.max_speed))


# ---------------------------------------------------------------- (a) duration is wall time


@pytest.mark.parametrize("rate", [20000, 100000, 2001])
def test_rate_above_the_limit_is_refused_before_any_port(files, rate, monkeypatch, capsys):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    t = time.monotonic()
    rc = cli.main(["stream", files["toy"], "--device", "maestro:/dev/ttyACM0@1000000", "--calibration", files["maestro"],
                   "--rate", str(rate), "--duration", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith(f"cpgjax: error: --rate {rate} is above the 2000 Hz limit")
    assert time.monotonic() - t < 1.0  # refused, not run


@pytest.mark.parametrize("device, rate, limit", [
    ("maestro:/dev/ttyACM0", 1700, 1644),  # 7-byte Set Multiple Targets a tick + 1-byte Get Errors per 0.1 s at 115200 baud
    ("dynamixel:/dev/ttyUSB0@57600", 250, 240),  # the 24-byte Sync Write alone: ticks wait for health replies (test_hardware_halfduplex)
])
def test_rate_above_what_the_baud_carries_is_refused(files, device, rate, limit, monkeypatch, capsys):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    kind = device.split(":")[0]
    rc = cli.main(["stream", files["toy"], "--device", device, "--calibration", files[kind], "--rate", str(rate), "--dry-run"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert f"baud carries at most {limit} such ticks per second" in err
    cal = calib.load(files[kind])
    streamer.check_rate(cal, limit, int(device.rpartition("@")[2]) if "@" in device else 115200)  # the limit itself passes


@pytest.mark.realtime
@pytest.mark.parametrize("rate", [200, 2000])
def test_duration_is_wall_time(files, rate):
    """1 s at 200 Hz (held) and at the 2000 Hz limit (which this shared host may not hold:
    then it must say so, and still stop on time)."""
    T = 1.0 / rate
    with emulator.MaestroEmulator() as dev:
        proc = start_stream(files, dev, rate, "--duration", "1")
        out, err = proc.communicate(timeout=60)
        time.sleep(0.05)
        times = list(dev.times)
        released = dev.released
    lines = err.strip().splitlines()
    assert proc.returncode == 0, err
    assert lines[-1] == "cpgjax: stream stopped: duration reached; ramped to rest and released 2 servo(s)"
    tel = strict_loads(out)
    mt = tel["motion_ticks"]
    motion = times[mt] - times[0]  # first packet to the first ramp packet, as the device saw them
    ramp = times[-1] - times[mt]  # to the release packet
    # The emulator stamps a packet when its reader thread gets the CPU: on a loaded 2-core host the first stamp
    # can come a few ms late (4.4 ms seen), shortening the span it sees. Counting ticks instead of wall time would
    # show as far more (a host holding 1650 of 2000 Hz: 0.17 s short).
    assert 1.0 - T - 0.01 <= motion <= 1.0 + LATE_S, (motion, tel)
    assert 1.0 - 1e-6 <= tel["motion_s"] <= 1.0 + LATE_S
    assert ramp <= max_ramp_s(files["maestro"]) + LATE_S, (ramp, tel)
    assert released and len(times) == tel["packets"] + 1
    # every tick slot of the second is either sent or counted as skipped
    assert tel["motion_ticks"] + tel["overruns"] >= round(1.0 * rate)
    assert tel["motion_ticks"] + tel["overruns"] <= round((1.0 + LATE_S) * rate)
    warned = [ln for ln in lines if ln.startswith("cpgjax: warning: the host cannot hold")]
    assert tel["degraded"] == bool(warned) and len(warned) <= 1
    if not tel["degraded"]:
        assert tel["achieved_hz"] >= 0.9 * rate
    if rate == 200:
        assert not tel["degraded"], tel  # 200 Hz is held even on a loaded host: a tick's work is a small part of its 5 ms


@pytest.mark.realtime
def test_a_held_rate_past_the_warning_check_is_not_degraded(files):
    """Past WARN_AFTER_S the loop checks its health every tick, while it keeps recording samples."""
    m = demo.toy_model(2)
    warnings = []
    res = streamer.run(m, calib.load(files["maestro"]), streamer.DryPort(),
                       streamer.StreamConfig(rate=200, duration=streamer.WARN_AFTER_S + 0.5, backend="numpy"), warn=warnings.append)
    tel = res.telemetry
    assert res.reason == "duration reached" and res.code == 0, res.reason
    assert not tel.degraded and warnings == [] and len(tel.lateness_us) == tel.motion_ticks
    assert tel.achieved_rate == pytest.approx(200, rel=0.1)


def slow_stepper(seconds):
    def step(q, omega, scale):
        time.sleep(seconds)
        return q
    return step


@pytest.mark.realtime
def test_unholdable_rate_degrades_loudly_and_keeps_wall_time(files):
    """A CPG step of 3 ms at 1000 Hz: the host cannot even compute the rhythm in real time."""
    m = demo.toy_model(2)
    cal = calib.load(files["maestro"])
    warnings = []
    t = time.monotonic()
    res = streamer.run(m, cal, streamer.DryPort(), streamer.StreamConfig(rate=1000, duration=1.0),
                       stepper=slow_stepper(0.003), warn=warnings.append)
    wall = time.monotonic() - t
    tel = res.telemetry
    assert res.code == 0 and res.reason == "duration reached" and res.released
    assert 1.0 - 1e-6 <= tel.motion_s <= 1.0 + LATE_S
    assert tel.ramp_s <= max_ramp_s(files["maestro"]) + LATE_S
    assert wall <= STARTUP_S + 1.0 + max_ramp_s(files["maestro"]) + 2 * LATE_S
    assert tel.degraded and tel.overrun_fraction > 0.5 and tel.cpg_lag_s > 0.1
    assert tel.achieved_rate < 300
    assert len(warnings) == 1 and warnings[0].startswith("the host cannot hold 1000 Hz: ") and "\n" not in warnings[0]
    s = tel.summary()
    assert s["degraded"] is True and s["achieved_hz"] < 300 and s["rate_hz"] == 1000.0
    strict_loads(json.dumps(s, allow_nan=False))


# ---------------------------------------------------------------- (b) stop latency


@pytest.mark.realtime
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_takes_effect_within_100_ms_at_2000_hz(files, sig, code):
    """Measured from just before the signal is sent to the first ramp packet the device
    reads (signal delivery + the loop noticing + the write + the pty); the process exit
    comes later, after the ramp and the release, and is bounded separately."""
    with emulator.MaestroEmulator() as dev:
        proc = start_stream(files, dev, 2000)
        end = time.monotonic() + 60
        while dev.target_packets < 400:  # moving for ~0.2 s
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < end, "the stream never started"
            time.sleep(0.01)
        t_sig = time.monotonic()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
        t_exit = time.monotonic()
        time.sleep(0.05)
        times = list(dev.times)
        released = dev.released
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1] == f"cpgjax: stream stopped by {sig.name}; ramped to rest and released 2 servo(s)"
    tel = strict_loads(out)
    first_ramp = times[tel["motion_ticks"]]
    assert 0 <= first_ramp - t_sig <= STOP_S, (first_ramp - t_sig, tel)
    assert tel["stop_latency_ms"] is not None and 0 <= tel["stop_latency_ms"] <= STOP_S * 1e3
    assert times[-1] - first_ramp <= max_ramp_s(files["maestro"]) + LATE_S  # the ramp is bounded too
    assert t_exit - t_sig < 5.0 and released


@pytest.mark.realtime
@pytest.mark.parametrize("rate, step_s", [(2.0, 0.0), (1000.0, 0.003)], ids=["2Hz", "1000Hz-slow-cpg"])
def test_stop_request_takes_effect_within_100_ms_at_any_rate(files, rate, step_s):
    """A 0.5 s tick (no sleep may hide a stop request) and a degraded loop (catch-up capped)."""
    m = demo.toy_model(2)
    cal = calib.load(files["maestro"])
    stop = streamer.Stop()

    def on_tick(k, q):  # once moving, ask for a stop 0.1 s later: mid-tick at 2 Hz, mid-catch-up at 1000 Hz
        if not hasattr(on_tick, "timer"):
            on_tick.timer = threading.Timer(0.1, stop.request, args=("test stop",))
            on_tick.timer.start()

    res = streamer.run(m, cal, streamer.DryPort(), streamer.StreamConfig(rate=rate, duration=30.0), stop=stop,
                       stepper=slow_stepper(step_s), on_tick=on_tick, warn=lambda line: None)
    done = time.monotonic()
    assert res.reason == "test stop" and res.code == 0 and res.released
    assert res.telemetry.stop_latency_s is not None and res.telemetry.stop_latency_s <= STOP_S
    assert res.telemetry.ramp_s <= max_ramp_s(files["maestro"]) + 1.0 / rate + LATE_S
    assert done - stop.at < STOP_S + max_ramp_s(files["maestro"]) + 1.0 / rate + LATE_S


def test_a_stop_during_the_start_handshake_starts_nothing(files):
    """A stop requested before motion (here: while the device does not answer) ends the
    handshake at once instead of waiting out the reply timeout, and releases."""
    cal = calib.load(files["maestro"])._replace(reply_timeout=20.0)
    stop = streamer.Stop()
    with emulator.MaestroEmulator() as dev:
        dev.go_silent()

        def stop_once_asked():  # the request comes while the streamer waits for the handshake's reply
            end = time.monotonic() + 30
            while dev.commands < 1 and time.monotonic() < end:
                time.sleep(0.005)
            time.sleep(0.1)
            stop.request("SIGTERM")

        threading.Thread(target=stop_once_asked, daemon=True).start()
        port = hcli.open_port(dev.port, 115200)
        res = streamer.run(demo.toy_model(2), cal, port, streamer.StreamConfig(rate=200), stop=stop, stepper=slow_stepper(0))
        done = time.monotonic()
        port.close()
        time.sleep(0.05)
        assert dev.target_packets == 1 and dev.released  # only the release
    assert res.reason == "SIGTERM" and res.code == 143 and res.released and res.telemetry.ticks == 0
    assert done - stop.at < STOP_S + LATE_S  # from the request: not the 20 s reply timeout
    strict_loads(json.dumps(res.telemetry.summary(), allow_nan=False))


# ---------------------------------------------------------------- (c) strict JSON


def test_zero_tick_dry_run_telemetry_is_strict_json(files, tmp_path, capsys):
    tel = tmp_path / "tel.json"
    rc = cli.main(["stream", files["toy"], "--device", "maestro:/dev/null", "--calibration", files["maestro"], "--dry-run",
                   "--duration", "0.001", "--rate", "100", "--backend", "numpy", "--telemetry", str(tel)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    printed = strict_loads(cap.out)
    written = strict_loads(tel.read_text())
    assert printed == written
    assert written["motion_ticks"] == 0 and written["lateness_us"] == {"p50": None, "p99": None, "max": None}
    assert written["achieved_hz"] is None and written["overrun_fraction"] is None and written["degraded"] is False
    assert sorted(os.listdir(tmp_path)) == ["tel.json"]  # the atomic write left no temporary file


def test_failed_start_telemetry_is_strict_json(files):
    cal = calib.load(files["maestro"])
    with emulator.MaestroEmulator() as dev:
        dev.go_silent()
        port = hcli.open_port(dev.port, 115200)
        res = streamer.run(demo.toy_model(2), cal, port, streamer.StreamConfig(rate=200), stepper=slow_stepper(0))
        port.close()
    assert res.code == 1 and res.reason.startswith("start failed: no answer to Get Errors")
    s = strict_loads(json.dumps(res.telemetry.summary(), allow_nan=False))
    assert s["ticks"] == 0 and s["work_us"]["p99"] is None and s["stop_latency_ms"] is None


# ---------------------------------------------------------------- (d) one line, exit 2, nothing left behind


LATIN1 = '[controller]\nkind = "maestro"\n# r\xe9glage\n'.encode("latin-1")
BAD_CALS = {
    "latin-1": (LATIN1, "is not UTF-8 text (byte 0xe9 on line 3); save it as UTF-8"),
    "malformed": (b"[controller\nkind = ", "is not valid TOML (Expected ']' at the end of a table declaration (at line 1, column 12))"),
    "wrong type": (None, "servo 1: max_speed must be a finite number"),
    "missing key": (None, "servo 2: missing joint_range"),
    "huge joint": (None, "servo 1: joint 99999999999999999999 is not a CPG output index (0, 1, ...)"),
}


def _bad_cal(files, d, name):
    data, msg = BAD_CALS[name]
    if data is None:
        text = open(files["maestro"]).read()
        if name == "wrong type":
            text = text.replace("max_speed = ", 'max_speed = "fast" #', 1)
        elif name == "missing key":
            i = text.index("joint_range", text.index("joint = 1"))
            text = text[:i] + "# " + text[i:]
        else:
            text = text.replace("joint = 0", "joint = 99999999999999999999", 1)
        data = text.encode()
    p = d / "bad.toml"
    p.write_bytes(data)
    return str(p), msg


def run_cli(argv, capsys, monkeypatch):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    rc = cli.main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.err


def snapshot(d):
    return sorted((p, os.path.getsize(os.path.join(r, p)), os.path.getmtime(os.path.join(r, p)))
                  for r, _, fs in os.walk(d) for p in fs)


@pytest.mark.parametrize("name", sorted(BAD_CALS))
def test_bad_calibration_file_is_one_line(files, tmp_path, name, capsys, monkeypatch):
    path, msg = _bad_cal(files, tmp_path, name)
    before = snapshot(tmp_path)
    rc, err = run_cli(["stream", files["toy"], "--device", "maestro:/dev/ttyACM0", "--calibration", path,
                       "--telemetry", str(tmp_path / "t.json"), "--log", str(tmp_path / "log.txt")], capsys, monkeypatch)
    assert rc == 2 and err.count("\n") == 1 and err.startswith("cpgjax: error: ")
    assert msg in err, err
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("what", ["missing", "folder"])
def test_calibration_path_missing_or_a_folder(files, tmp_path, what, capsys, monkeypatch):
    path = tmp_path / ("nope.toml" if what == "missing" else "cal.d")
    if what == "folder":
        path.mkdir()
    rc, err = run_cli(["stream", files["toy"], "--device", "maestro:/dev/ttyACM0", "--calibration", str(path)], capsys, monkeypatch)
    assert rc == 2 and err.count("\n") == 1
    assert ("does not exist; write one with" if what == "missing" else "is a folder; give the file") in err


@pytest.mark.parametrize("flag, target, needle", [
    ("--telemetry", "missing/t.json", "folder"),
    ("--telemetry", "adir", "it is a folder"),
    ("--telemetry", "afile/t.json", "does not exist"),  # a path under a regular file: nothing can be written there
    ("--log", "missing/log.txt", "does not exist"),
    ("--log", "adir", "it is a folder"),
    ("--log", "{cal}", "is the input"),
    ("--telemetry", "{model}", "is the input"),
])
def test_bad_output_paths_are_refused_before_any_port(files, tmp_path, flag, target, needle, capsys, monkeypatch):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    cal = tmp_path / "cal.toml"
    cal.write_text(open(files["maestro"]).read())
    model = tmp_path / "m.npz"
    model.write_bytes(open(files["toy"], "rb").read())
    target = target.format(cal=cal, model=model)
    before = snapshot(tmp_path)
    rc, err = run_cli(["stream", str(model), "--device", "maestro:/dev/ttyACM0", "--calibration", str(cal),
                       flag, str(tmp_path / target)], capsys, monkeypatch)
    assert rc == 2 and err.count("\n") == 1 and err.startswith("cpgjax: error: ") and flag in err
    assert needle in err, err
    assert snapshot(tmp_path) == before


def test_calibrate_out_a_folder_or_the_model(files, tmp_path, capsys, monkeypatch):
    (tmp_path / "adir").mkdir()
    model = tmp_path / "m.npz"
    model.write_bytes(open(files["toy"], "rb").read())
    before = snapshot(tmp_path)
    rc, err = run_cli(["calibrate", "--template", str(model), "--out", str(tmp_path / "adir"), "--force"], capsys, monkeypatch)
    assert rc == 2 and err.count("\n") == 1 and "it is a folder; give a file name" in err
    rc, err = run_cli(["calibrate", "--template", str(model), "--out", str(model), "--force"], capsys, monkeypatch)
    assert rc == 2 and err.count("\n") == 1 and "is the input" in err
    assert snapshot(tmp_path) == before
    mdl.load(str(model))  # still the model


@pytest.mark.parametrize("kind, channel", [("maestro", 999), ("maestro", 24), ("maestro", -1), ("dynamixel", 253)])
def test_jog_channel_out_of_range_sends_nothing(kind, channel, capsys):
    dev = emulator.MaestroEmulator() if kind == "maestro" else emulator.DynamixelEmulator()
    with dev:
        rc = cli.main(["calibrate", "--device", f"{kind}:{dev.port}", "--channel", str(channel)])
        time.sleep(0.05)
        assert dev.bytes_in == 0
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and f"--channel {channel}: a " in err
