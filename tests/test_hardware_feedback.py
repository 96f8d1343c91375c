"""``cpgjax stream --feedback``: the servos' present positions read every tick close the loop.

The streams run on the pty DYNAMIXEL emulator with its half-duplex line model
at 57600 baud (the servos' default), at 50 Hz (with --feedback that line
carries at most 57 ticks a second), on a CPG fitted to an ellipse
(``small_model_2d``: period about 2 s, a cycle about 2 joint units across).
The emulator's servos follow their goals at 20000 counts/s, so what a read
finds lags the goal just written by at most one tick's step (about 2% of a
joint's range here), under the 5% threshold.

A hand on the limb is ``DynamixelEmulator.hold(id)``: the servo stays where
it is whatever its goal. Events are fired from ``on_tick`` at given tick
slots, so a hold starts and ends at the same point of the stream whatever the
host's timing.
"""
import json
import time
import tomllib

import numpy as np
import pytest
import serial

from cpgjax import cli
from cpgjax import model as mdl
from cpgjax.hardware import bus as buses
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import cli as hcli
from cpgjax.hardware import demo, emulator, streamer
from cpgjax.hardware.stream_telemetry import Counters
from tests.test_hardware_emulator import positions

BAUD = 57600
RATE = 50
IDS = (1, 2)
THRESHOLD = 0.05  # the default --feedback-threshold: a fraction of each joint's calibrated range


@pytest.fixture(scope="module")
def model(small_model_2d):
    return small_model_2d


@pytest.fixture(scope="module")
def files(tmp_path_factory, small_model_2d):
    d = tmp_path_factory.mktemp("feedback")
    toy = demo.toy_model(2)
    paths = {"model": d / "small.npz", "toy": d / "toy.npz", "dynamixel": d / "dxl.toml", "maestro": d / "maestro.toml"}
    mdl.save(str(paths["model"]), small_model_2d)
    mdl.save(str(paths["toy"]), toy)
    paths["dynamixel"].write_text(calib.template(small_model_2d, "dynamixel"))
    paths["maestro"].write_text(calib.template(toy, "maestro"))
    return {k: str(v) for k, v in paths.items()}


def dxl_cal(m):
    return calib.parse(tomllib.loads(calib.template(m, "dynamixel")), "test")


def open_port(dev, baud=BAUD):
    return serial.Serial(dev.port, baud, timeout=0, write_timeout=0.5)


# ---------------------------------------------------------------- the line (the emulator's own tests: test_hardware_emulator)


def test_each_answer_to_a_sync_read_has_its_own_return_delay_on_the_line(model):
    lt = streamer.line_times(dxl_cal(model), BAUD)
    assert (lt.read_bytes, lt.read_reply_bytes) == (16, 30)
    assert lt.read_s == pytest.approx((16 + 30) * 10 / BAUD + 2 * streamer.DXL_RETURN_DELAY_S)
    with emulator.DynamixelEmulator(ids=IDS, baud=BAUD) as dev, open_port(dev) as port:
        t = time.monotonic()
        assert positions(port, IDS) == [2048, 2048]
        took = time.monotonic() - t
        line = list(dev.line)
    host, first, second = line[0], line[1], line[2]
    assert [x[0] for x in line] == ["host", "servo", "servo"]
    assert first[1] - host[2] == pytest.approx(dev.return_delay, abs=1e-9)
    assert second[1] - first[2] == pytest.approx(dev.return_delay, abs=1e-9)  # ID 2 waits for ID 1's answer, then its delay
    # the exchange takes on the emulator's line what the host's rate check counts for it
    assert second[2] - host[1] == pytest.approx(lt.read_s, abs=1e-9)
    assert took >= lt.read_s - 1e-3, took


# ---------------------------------------------------------------- the rate check and the refusals


def test_the_rate_check_counts_the_read_and_its_answers(model):
    cal = dxl_cal(model)
    # the target packet and the read's exchange may take 75% of a tick (two servos)
    for baud, most in ((57600, 57), (115200, 105), (1_000_000, 441)):
        streamer.check_rate(cal, most, baud, feedback=True)
        with pytest.raises(streamer.InputError):
            streamer.check_rate(cal, most + 1, baud, feedback=True)
        lt = streamer.line_times(cal, baud)
        assert most == int(streamer.FEEDBACK_LINE_SHARE / streamer.tick_line_s(lt, True))
    streamer.check_rate(cal, 240, BAUD)  # without --feedback, the limit is the target packet's alone
    with pytest.raises(streamer.InputError) as e:
        streamer.check_rate(cal, 100, BAUD, feedback=True)
    msg = str(e.value)
    assert "\n" not in msg and msg == (
        "--rate 100 with --feedback: each tick puts a 24-byte target packet and a 16-byte present-position read on the "
        "line and waits for 2 answer(s) of 15 bytes, each after the servo's 500 µs return delay: 13.2 ms at 57600 baud, "
        "at most 75% of a tick (the rest is the host's wake-up, the USB adapter's latency and the CPG step), so at most "
        "57 such ticks per second; raise the baud (the servos' Baud Rate setting) or use --rate 57")


def _refused(argv, capsys):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("cpgjax: error: "), err
    return err[len("cpgjax: error: "):].strip()


def test_feedback_on_a_maestro_is_refused_in_one_line_before_any_port(files, monkeypatch, capsys):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    argv = ["stream", files["toy"], "--device", "maestro:/dev/ttyACM0", "--calibration", files["maestro"], "--feedback"]
    assert _refused(argv, capsys) == ("--feedback needs DYNAMIXEL servos: a Maestro reports only the pulse it sends "
                                      "(its own target), never where the servo is; drop --feedback, or use a DYNAMIXEL bus")
    assert _refused(argv + ["--dry-run"], capsys).startswith("--feedback needs DYNAMIXEL servos")
    # the streamer itself refuses it too, before anything is written
    port = streamer.DryPort()
    cal = calib.load(files["maestro"])
    with pytest.raises(streamer.InputError, match="--feedback needs DYNAMIXEL servos"):
        streamer.run(demo.toy_model(2), cal, port, streamer.StreamConfig(feedback=True, backend="numpy"))
    assert port.writes == 0


def test_feedback_flags_are_checked_before_any_port(files, monkeypatch, capsys):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    base = ["stream", files["model"], "--device", "dynamixel:/dev/ttyUSB0", "--calibration", files["dynamixel"],
            "--backend", "numpy"]
    assert _refused(base + ["--feedback"], capsys).startswith(
        "--rate 100 with --feedback: each tick puts a 24-byte target packet and a 16-byte present-position read")
    assert _refused(base + ["--feedback-threshold", "0.1"], capsys) == "--feedback-threshold needs --feedback"
    assert _refused(base + ["--feedback", "--rate", "50", "--feedback-threshold", "1.5"], capsys).startswith(
        "--feedback-threshold 1.5 must be a fraction of each joint's calibrated range between 0 and 1")
    # the dry run takes the same checks, then runs (it reads nothing: no device would answer)
    assert cli.main(base + ["--feedback", "--rate", "50", "--dry-run", "--duration", "0.1"]) == 0
    tel = json.loads(capsys.readouterr().out)
    assert tel["feedback"] is True and tel["feedback_reads"] == tel["feedback_failed"] == 0


def test_the_cpg_takes_the_measured_state_only_past_the_threshold_off_its_commands():
    """``Feedback.apply`` alone: three servos, two of them on joint 0 (one mirrored), joint range 2 wide."""
    servos = "".join(f"""
[[servo]]
joint = {j}
id = {i}
joint_range = [-1.0, 1.0]
position_range = [1024, 3072]
sign = {sign}
max_speed = 4.0
""" for j, i, sign in ((0, 1, 1), (0, 2, -1), (1, 3, 1)))
    cal = calib.parse(tomllib.loads('[controller]\nkind = "dynamixel"\n' + servos), "test")
    t = calib.table(cal)
    fb = streamer.Feedback(buses.make(cal), cal, t, streamer.StreamConfig(feedback=True, feedback_threshold=0.05), 1e6)
    n = Counters("numpy", 50.0, True)
    q = np.array([0.3, -0.2, 7.0], np.float32)  # a 3-joint CPG: joint 2 has no servo
    before, now = np.array([0.20, 0.20, -0.10]), np.array([0.30, 0.30, -0.20])
    # anywhere on the way from the last command to this one, or up to 0.1 (5% of 2) beyond it: following
    for measured in ([0.20, 0.25, -0.10], [0.39, 0.11, -0.29], [0.25, 0.30, -0.15]):
        assert fb.apply(q, before, now, np.array(measured), n) is q
    assert n.fb_held == 0 and n.fb_max_dev == pytest.approx(0.045)
    # one servo a little over 0.1 off: the CPG takes every measured joint, the two on joint 0 averaged
    got = fb.apply(q, before, now, np.array([0.41, 0.35, -0.15]), n)
    assert n.fb_held == 1 and n.fb_max_dev == pytest.approx(0.055)
    assert got.dtype == np.float32 and got == pytest.approx([0.38, -0.15, 7.0]) and q[0] == np.float32(0.3)


# ---------------------------------------------------------------- streams


def stream(model, *, feedback, duration, events=None, threshold=THRESHOLD):
    """A stream on the emulator: (Result, the motion ticks' (slot, command) in order, the emulator's state).
    ``events`` {slot: fn(dev)} fire at the first tick at or after their slot."""
    pending = sorted((events or {}).items())
    seen = []
    with emulator.DynamixelEmulator(ids=IDS, baud=BAUD) as dev, open_port(dev) as port:
        def on_tick(k, q_cmd):
            seen.append((k, np.array(q_cmd)))
            while pending and k >= pending[0][0]:
                pending.pop(0)[1](dev)

        cfg = streamer.StreamConfig(rate=RATE, duration=duration, backend="numpy", feedback=feedback,
                                    feedback_threshold=threshold)
        res = streamer.run(model, dxl_cal(model), port, cfg, on_tick=on_tick)
        time.sleep(0.05)
        st = dev.state()
    # Nothing collides unless the host gave up on a read's answers past their deadline (its line time
    # plus 20 ms): a stall of this whole process on a loaded host can delay the emulator that long. Each
    # read given up on has one late answer per servo that the host's next write can run into.
    assert st["collisions"] <= len(IDS) * res.telemetry.feedback_failed and set(st["bad_packets"]) <= {"collision"}, st
    assert st["released"], st
    return res, seen[:res.telemetry.motion_ticks], st


@pytest.mark.realtime
@pytest.mark.slow  # 6-7 s: in the full suite, so the fast lane stays near 3 minutes on a fresh machine
def test_feedback_with_nothing_held_streams_the_same_motion(model):
    dur = 1.3 * model.period
    free, free_cmds, _ = stream(model, feedback=False, duration=dur)
    fb, fb_cmds, st = stream(model, feedback=True, duration=dur)
    a, b = dict((k, q) for k, q in free_cmds), dict((k, q) for k, q in fb_cmds)
    # after the start's slew (the commands reach the CPG within 0.3 periods): slot by slot the same
    common = [k for k in a if k in b and k >= 0.3 * model.period * RATE]
    assert len(common) >= 0.8 * RATE * model.period
    diff = max(float(np.max(np.abs(a[k] - b[k]))) for k in common)
    assert diff <= 1e-6, diff  # float32 rounding at most: no tick put the CPG on the measured state
    tel = fb.telemetry
    assert fb.code == 0 and fb.rested and tel.feedback and tel.feedback_held_ticks == 0
    assert tel.feedback_reads + tel.feedback_failed == tel.motion_ticks == st["sync_reads"]
    assert tel.feedback_failed <= 0.05 * tel.motion_ticks, tel.feedback_failed  # late answers on a loaded host only
    # what the servos lag behind their commands stays under the threshold: one tick's step and the counts' rounding
    assert 0 < tel.feedback_max_deviation < THRESHOLD, tel.feedback_max_deviation
    assert len(tel.read_us) == len(tel.lateness_us) == tel.motion_ticks  # every motion tick read
    assert not free.telemetry.feedback and free.telemetry.feedback_reads == 0 and free.telemetry.feedback_max_deviation is None


def _steps(cmds):
    """Per slot: the command's largest joint step from the packet before, over the slots between them."""
    ks = np.array([k for k, _ in cmds])
    qs = np.array([q for _, q in cmds])
    return ks[1:], np.max(np.abs(np.diff(qs, axis=0)), axis=1) / np.diff(ks)


def _distance_to(points, loop):
    """Each point's distance to the closed polyline ``loop``."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    out = []
    for p in points:
        u = np.clip(np.sum((p - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        out.append(np.min(np.linalg.norm(a + u[:, None] * ab - p, axis=1)))
    return np.array(out)


# The steps after the hand lets go: the servo springs from where it was held toward its command
# (up to the threshold and two steps away); the first read catches it on the way, the CPG takes
# that state and the command is pulled back toward the servo, a step the slew bound cuts to
# max_speed / rate. Then the CPG runs on from there, off its cycle, where its own field is up to
# ~1.5 times its fastest on the cycle. The template's max_speed is twice the demo's fastest speed,
# which the fitted CPG's steady cycle keeps (its largest step is ~0.9 of the slew step here): so
# no step after the release is over twice the steady stream's largest.
RELEASE_STEP_FACTOR = 2.0


@pytest.mark.realtime
def test_a_held_servo_holds_the_cpg_and_it_resumes_without_a_jump(model):
    P, cal = model.period, dxl_cal(model)
    t = calib.table(cal)
    k_hold = round(1.4 * P * RATE)
    k_let = k_hold + RATE  # held for 1 s (half a period)
    held = {}

    def grab(dev):
        dev.hold(1)
        held["counts"] = dev.servos[1].held

    res, cmds, st = stream(model, feedback=True, duration=1.4 * P + 1.0 + 0.5 * P,
                           events={k_hold: grab, k_let: lambda dev: dev.let_go(1)})
    tel = res.telemetry
    assert res.code == 0 and res.rested and tel.feedback_failed <= 0.05 * tel.motion_ticks
    ks = np.array([k for k, _ in cmds])
    qs = np.array([q for _, q in cmds])
    steady = qs[(ks >= 0.3 * P * RATE) & (ks < 1.3 * P * RATE)]  # one period of the steady cycle
    size = float(np.max(np.ptp(steady, axis=0)))
    sk, steps = _steps(cmds)
    steady_step = float(steps[(sk >= 0.3 * P * RATE) & (sk < k_hold)].max())

    # The hold: the CPG took the measured state on some of the hold's ticks and on none before it.
    assert 0 < tel.feedback_held_ticks <= k_let - k_hold + 2, tel.feedback_held_ticks
    assert tel.feedback_max_deviation > THRESHOLD
    # The held joint's commands stay near where the hand holds it, never pulled away along the cycle
    # that sweeps the joint over ~2 units meanwhile in free motion: each time both the last command
    # and this one are a threshold away, the CPG is put back. So a command is at most the threshold
    # plus its own and the last packet's slew-limited steps away (a late tick's step spans the
    # slots it skipped).
    at = calib.from_output(t, np.full(len(IDS), held["counts"]))[0]
    hold = (ks > k_hold + 2) & (ks <= k_let)
    gaps = np.diff(ks, prepend=ks[0] - 1)
    reach = THRESHOLD * abs(t.j_span[0]) + t.max_speed[0] / RATE * (gaps + np.roll(gaps, 1))
    off = np.abs(qs[:, 0] - at)
    assert np.all(off[hold] <= reach[hold] + 1e-9), (off[hold], reach[hold])
    assert THRESHOLD * abs(t.j_span[0]) + 2 * t.max_speed[0] / RATE < 0.25 * np.ptp(steady[:, 0])

    # The release: no jump, and back on the steady cycle within 0.2 periods.
    after_steps = steps[sk > k_let]
    assert after_steps.max() <= RELEASE_STEP_FACTOR * steady_step, (after_steps.max(), steady_step)
    assert after_steps.max() <= t.max_speed.max() / RATE + 1e-9
    after = ks > k_let
    d = _distance_to(qs[after], steady) / size
    off = np.nonzero(d >= 0.01)[0]
    back = (ks[after][off[-1] + 1] - k_let) / (RATE * P) if off.size else 0.0
    assert back <= 0.2, (back, d[:20])
    assert st["held"] == {1: None, 2: None}


@pytest.mark.realtime
def test_failed_reads_are_counted_and_the_stream_goes_on(model):
    events = {10: lambda dev: dev.spoil_reads(2, "crc"), 30: lambda dev: dev.spoil_reads(2, "silent")}
    res, _, st = stream(model, feedback=True, duration=1.0, events=events)
    tel = res.telemetry
    assert res.code == 0 and res.reason == "duration reached" and res.rested
    assert st["spoiled"] == 4 and 4 <= tel.feedback_failed <= 4 + 0.05 * tel.motion_ticks, tel.feedback_failed
    assert tel.feedback_reads + tel.feedback_failed == tel.motion_ticks and tel.feedback_held_ticks == 0


@pytest.mark.realtime
def test_a_run_of_failed_reads_stops_the_stream_safely(model, files, tmp_path, capsys):
    """The servos stop answering the reads (their TX line cut, say) after 25 good ones: the stream
    ramps to rest and releases them, and says why in one line."""
    tel_path = tmp_path / "tel.json"
    with emulator.DynamixelEmulator(ids=IDS, baud=BAUD) as dev:
        dev.spoil_reads(10**9, "silent", after=25)
        rc = cli.main(["stream", files["model"], "--device", f"dynamixel:{dev.port}", "--calibration", files["dynamixel"],
                       "--rate", str(RATE), "--duration", "5", "--feedback", "--backend", "numpy",
                       "--telemetry", str(tel_path)])
        time.sleep(0.05)
        st = dev.state()
    err = capsys.readouterr().err.strip().splitlines()
    tel = json.loads(tel_path.read_text())
    assert rc == 1 and len(err) == 1, err
    assert err[0].startswith("cpgjax: stream stopped: feedback: no good present-position read for 0.")
    assert "in a row failed, the last: no answer from DYNAMIXEL ID 1 within 33.2 ms" in err[0]
    assert err[0].endswith("set the USB adapter's latency timer to 1 ms; ramped to rest and released 2 servo(s)")
    assert tel["rested"] and tel["released"] and tel["feedback_reads"] == 25
    assert tel["feedback_failed"] >= streamer.FEEDBACK_MIN_FAILS and tel["motion_s"] < 2.0
    assert st["released"] and st["collisions"] == 0 and st["bad_packets"] == []
    cal = dxl_cal(model)
    t = calib.table(cal)
    assert [st["goal"][i] for i in IDS] == list(calib.device_units(cal, calib.to_output(t, t.rest)))  # ramped to rest


@pytest.mark.realtime
def test_cli_feedback_stream_reports_its_reads(files, tmp_path, capsys):
    with emulator.DynamixelEmulator(ids=IDS, baud=BAUD) as dev:
        rc = cli.main(["stream", files["model"], "--device", f"dynamixel:{dev.port}", "--calibration", files["dynamixel"],
                       "--rate", str(RATE), "--duration", "1", "--feedback", "--feedback-threshold", "0.08",
                       "--backend", "numpy"])
        time.sleep(0.05)
        st = dev.state()
    out, err = capsys.readouterr()
    tel = json.loads(out)
    assert rc == 0 and err.strip().endswith("stream stopped: duration reached; ramped to rest and released 2 servo(s)")
    assert tel["feedback"] is True and tel["feedback_held_ticks"] == 0 and tel["feedback_max_deviation"] < 0.08
    assert tel["feedback_reads"] + tel["feedback_failed"] == tel["motion_ticks"] == st["sync_reads"]
    # Nothing collides unless the host gave up on a read's answers past their deadline (a stalled emulator on a
    # loaded host answers that late): as in ``stream``.
    assert tel["read_us"]["p50"] is not None and st["collisions"] <= len(IDS) * tel["feedback_failed"], (st["collisions"], tel)


@pytest.mark.realtime
def test_health_answers_the_line_garbles_are_counted_and_only_a_run_of_them_stops(model):
    # A noisy line garbles a health answer's CRC now and then: counted, the stream goes on (it stopped at
    # once before, and a loaded 2-core host's late emulator did this to the stream beside the rig's camera).
    events = {5: lambda dev: dev.garble_reads(2)}
    res, _, st = stream(model, feedback=False, duration=1.0, events=events)
    assert res.code == 0 and res.reason == "duration reached" and res.rested
    assert st["garbled"] == 2 and res.telemetry.garbled == 2 and res.telemetry.replies >= 4
    # Three in a row are a fault: the line is broken, not noisy.
    res, _, st = stream(model, feedback=False, duration=2.0, events={5: lambda dev: dev.garble_reads(3)})
    assert res.code == 1 and res.rested and "3 health answers in a row garbled on the line" in res.reason, res.reason


def test_a_health_answer_of_the_wrong_length_counts_as_garbled_and_only_a_run_of_them_stops(model):
    # A feedback read's late answer (ID 1's present position, 4 bytes) taken for ID 1's health answer (29
    # bytes) stopped a stream at once in CI, on a host that stalled past the read's deadline.
    from cpgjax.hardware import dynamixel as dxl

    bus = buses.make(dxl_cal(model))
    req = bus.poll(0)
    stale = dxl.status(req.reply, 0, (2000).to_bytes(4, "little"))
    verdict = bus.check(req, dxl.PacketReader().feed(stale)[0])
    assert isinstance(verdict, buses.Garbled) and "answered 4 bytes, expected 29" in verdict
    run = 0
    for _ in range(buses.GARBLED_IN_A_ROW - 1):
        fault, run = buses.health_fault(verdict, run)
        assert fault is None
    fault, run = buses.health_fault(verdict, run)
    assert fault.endswith("(3 health answers in a row garbled on the line)")


def test_a_late_answer_to_an_earlier_read_does_not_shift_this_read(model):
    # ID 2's answer to the last read arrives after it was given up on, just before this read's answers: it is
    # dropped, not taken for ID 1's (which failed every read after it on a host too slow to catch up).
    from cpgjax.hardware import dynamixel as dxl

    col = buses.make(dxl_cal(model)).collector()
    answer = lambda i, pos: dxl.status(i, 0, int(pos).to_bytes(4, "little"))  # noqa: E731
    col.feed(answer(2, 1000) + answer(1, 2000))
    assert col.take_all(IDS) is None  # ID 2's answer to this read is not in yet
    col.feed(answer(2, 2100))
    got = col.take_all(IDS)
    assert [p.id for p in got] == [1, 2] and [dxl.value_of(p.params) for p in got] == [2000, 2100]
