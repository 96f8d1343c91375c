"""The stop paths end to end: `python -m cpgjax.cli stream` in a subprocess
against a pty emulator in this process. Each path must leave the emulated
servos stopped, the process exited with a known status, and one clear line
on stderr."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cpgjax import model as mdl
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import demo, emulator
from cpgjax.hardware import maestro as ms


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("stream")
    out = {}
    m = demo.toy_model(2)
    mdl.save(str(d / "toy.npz"), m)
    # Finite weights (a file model.load accepts) whose first CPG step overflows.
    mdl.save(str(d / "nan.npz"), demo.toy_model(2, blowup=True))
    for kind in ("maestro", "dynamixel"):
        p = d / f"{kind}.toml"
        p.write_text(calib.template(m, kind))
        out[kind] = str(p)
    out["toy"], out["nan"] = str(d / "toy.npz"), str(d / "nan.npz")
    return out


def start_stream(files, kind, dev, *extra, model="toy"):
    baud = "@1000000" if kind == "dynamixel" else ""
    cmd = [sys.executable, "-m", "cpgjax.cli", "stream", files[model], "--device", f"{kind}:{dev.port}{baud}",
           "--calibration", files[kind], "--rate", "200", "--backend", "numpy", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def ticks_seen(dev):
    return dev.target_packets if isinstance(dev, emulator.MaestroEmulator) else dev.sync_writes


def wait_streaming(proc, dev, n=40, timeout=90.0):
    end = time.monotonic() + timeout
    while ticks_seen(dev) < n:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"stream exited early ({proc.returncode}): {err}")
        if time.monotonic() > end:
            proc.kill()
            pytest.fail("stream never started")
        time.sleep(0.02)


def finish(proc, timeout=30.0):
    out, err = proc.communicate(timeout=timeout)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    return proc.returncode, lines[-1] if lines else "", out


def make_dev(kind, **kw):
    if kind == "maestro":
        return emulator.MaestroEmulator(**kw)
    return emulator.DynamixelEmulator(ids=(1, 2))


def test_duration_ends_rests_releases_exit_0(files):
    with make_dev("maestro") as dev:
        proc = start_stream(files, "maestro", dev, "--duration", "0.5")
        code, line, out = finish(proc, timeout=90)
        time.sleep(0.05)
        assert code == 0
        assert line == "cpgjax: stream stopped: duration reached; ramped to rest and released 2 servo(s)"
        assert dev.released and dev.error_log == []
        assert '"overruns"' in out and '"lateness_us"' in out


@pytest.mark.parametrize("kind, sig, code", [
    ("maestro", signal.SIGINT, 130),
    ("maestro", signal.SIGTERM, 143),
    pytest.param("dynamixel", signal.SIGTERM, 143, marks=pytest.mark.slow),
])
def test_signal_ramps_to_rest_and_releases(files, kind, sig, code):
    with make_dev(kind) as dev:
        proc = start_stream(files, kind, dev)
        wait_streaming(proc, dev)
        proc.send_signal(sig)
        rc, line, _ = finish(proc)
        time.sleep(0.05)
        assert rc == code
        assert line == f"cpgjax: stream stopped by {sig.name}; ramped to rest and released 2 servo(s)"
        assert dev.released


@pytest.mark.parametrize("kind", ["maestro", pytest.param("dynamixel", marks=pytest.mark.slow)])
def test_silent_device_is_a_serial_timeout(files, kind):
    with make_dev(kind) as dev:
        proc = start_stream(files, kind, dev)
        wait_streaming(proc, dev)
        dev.go_silent()  # still obeys, never answers: the health poll times out
        t_silent = time.monotonic()
        rc, line, _ = finish(proc)
        time.sleep(0.05)
        assert rc == 1
        assert line.startswith("cpgjax: stream stopped: serial timeout: no answer to ")
        assert line.endswith("within 0.25 s; ramped to rest and released 2 servo(s)")
        assert dev.released
        assert time.monotonic() - t_silent < 10


@pytest.mark.parametrize("kind", ["maestro", pytest.param("dynamixel", marks=pytest.mark.slow)])
def test_vanished_port_leaves_servos_to_the_device_timeout(files, kind):
    kw = {"serial_timeout": 0.3} if kind == "maestro" else {}  # the Maestro's Control Center setting
    with make_dev(kind, **kw) as dev:
        proc = start_stream(files, kind, dev)
        wait_streaming(proc, dev)
        dev.disconnect()
        rc, line, _ = finish(proc)
        assert rc == 1
        assert line.startswith("cpgjax: stream stopped: port failed: ")
        assert line.endswith("servos left to the device-side timeout")
        time.sleep(0.5)  # past the device-side timeout
        st = dev.state()
        if kind == "maestro":
            assert st["released"]  # home = off: no pulses
            assert st["errors"] & ms.ERR_TIMEOUT
        else:
            # The Bus Watchdog stops each servo where it is and refuses new goals;
            # torque stays on (an X-series servo has no comm-loss torque-off).
            assert all(st["watchdog_fired"].values()) and all(v == -1 for v in st["watchdog"].values())
            assert all(s.get(116, 4, True) == s.get(132, 4, True) for s in dev.servos.values())
            assert all(s.write(116, (2048).to_bytes(4, "little")) == 4 for s in dev.servos.values())


def test_nan_model_is_never_sent(files):
    with make_dev("maestro") as dev:
        proc = start_stream(files, "maestro", dev, model="nan")
        rc, line, _ = finish(proc, timeout=90)
        time.sleep(0.05)
        assert rc == 1
        assert line.startswith("cpgjax: stream stopped: CPG state is not finite at tick 0")
        assert line.endswith("ramped to rest and released 2 servo(s)")
        hist = np.array(dev.history)[:, :2]
        cal = calib.load(files["maestro"])
        t = calib.table(cal)
        lo = np.floor(calib.to_output(t, t.lim_lo) * 4)
        hi = np.ceil(calib.to_output(t, t.lim_hi) * 4)
        assert dev.released and np.all((hist == 0) | ((hist >= lo) & (hist <= hi)))


def test_bad_input_is_one_line_exit_2(files, tmp_path, capsys):
    from cpgjax import cli

    bad = tmp_path / "bad.toml"
    bad.write_text(open(files["maestro"]).read().replace("max_speed = ", "max_speed = -", 1))
    rc = cli.main(["stream", files["toy"], "--device", "maestro:/dev/null", "--calibration", str(bad), "--dry-run"])
    assert rc == 2
    assert capsys.readouterr().err.strip() == f"cpgjax: error: {bad}: servo 1: max_speed must be > 0"
    rc = cli.main(["stream", files["toy"], "--device", "dynamixel:/dev/null", "--calibration", files["maestro"], "--dry-run"])
    err = capsys.readouterr().err
    assert rc == 2 and "is a maestro calibration" in err and err.count("\n") == 1
    rc = cli.main(["stream", files["toy"], "--device", "maestro:/dev/does-not-exist", "--calibration", files["maestro"]])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("cpgjax: error: cannot open serial port '/dev/does-not-exist'") and err.count("\n") == 1


def test_dry_run_cli_logs_and_exits_0(files, tmp_path, capsys):
    import json

    from cpgjax import cli

    log, tel = tmp_path / "packets.txt", tmp_path / "tel.json"
    rc = cli.main(["stream", files["toy"], "--device", "maestro:/dev/null", "--calibration", files["maestro"], "--dry-run",
                   "--duration", "0.2", "--rate", "100", "--backend", "numpy", "--log", str(log), "--telemetry", str(tel)])
    cap = capsys.readouterr()
    assert rc == 0 and cap.err.strip().endswith("ramped to rest and released 2 servo(s)")
    summary = json.loads(tel.read_text())
    assert summary["dry_run"] and summary["released"] and summary["ticks"] >= 20
    cmds = ms.Parser().feed(b"".join(bytes.fromhex(ln.split()[1]) for ln in log.read_text().splitlines()))
    assert sum(c.command == ms.SET_MULTIPLE_TARGETS for c in cmds) == summary["packets"] + 1
