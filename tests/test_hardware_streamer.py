"""The streamer against pty emulators, in-process: limits, slew, smooth online
changes, refused NaNs, device faults, batching per controller, dry run."""
import io
import threading
import time
import tomllib

import numpy as np
import pytest
import serial

from cpgjax.hardware import calibration as calib
from cpgjax.hardware import demo, emulator, streamer
from cpgjax.hardware import maestro as ms

RATE = 200.0
T = 1.0 / RATE


def servo_tables(channels, channel_key: str, out_range: str, max_speed) -> str:
    """One [[servo]] table per channel: joint j on channels[j], joint range [-1, 1] onto ``out_range``."""
    return "".join(f"""
[[servo]]
joint = {j}
{channel_key} = {c}
joint_range = [-1.0, 1.0]
{out_range}
limits = [-0.6, 0.6]
rest = 0.0
max_speed = {max_speed}
""" for j, c in enumerate(channels))


def maestro_cal(n=2, *, model="mini", protocol="compact", crc=False, max_speed=4.0, reply_timeout=0.25):
    servos = servo_tables(range(n), "channel", "pulse_range = [1000.0, 2000.0]", max_speed)
    doc = f"""
[controller]
kind = "maestro"
model = "{model}"
protocol = "{protocol}"
crc = {str(crc).lower()}
reply_timeout = {reply_timeout}
""" + servos
    return calib.parse(tomllib.loads(doc), "test")


def dxl_cal(ids=(1, 2)):
    servos = servo_tables(ids, "id", "position_range = [1024, 3072]", 4.0)
    return calib.parse(tomllib.loads('[controller]\nkind = "dynamixel"\nwatchdog = 0.1\n' + servos), "test")


def open_port(dev):
    return serial.Serial(dev.port, 115200, timeout=0, write_timeout=0.5)


def wild_stepper(period_ticks=7):
    """A 'CPG' whose output leaps far outside every limit: what the limits and the slew bound are for."""
    state = {"k": 0}

    def step(q, omega, scale):
        state["k"] += 1
        sign = 1.0 if (state["k"] // period_ticks) % 2 else -1.0
        return np.full_like(q, 5.0 * sign)
    return step


def ellipse_stepper():
    """A CPG stand-in with a known cycle: q = scale (cos phi, sin phi), phi' = omega."""
    def step(q, omega, scale):
        phi = np.arctan2(q[1] / scale[1], q[0] / scale[0]) + omega * T
        return (scale * np.array([np.cos(phi), np.sin(phi)])).astype(np.float32)
    return step


def test_limits_and_slew_hold_on_every_tick():
    m = demo.toy_model(2)
    cal = maestro_cal()
    t = calib.table(cal)
    seen = []
    with emulator.MaestroEmulator() as dev:
        res = streamer.run(m, cal, open_port(dev), streamer.StreamConfig(rate=RATE, duration=0.4),
                           stepper=wild_stepper(), on_tick=lambda k, q: seen.append((k, q.copy())))
        time.sleep(0.05)
        hist = np.array(dev.history)[:, :2]
        assert dev.released
    assert res.code == 0 and res.rested and res.released
    ks = np.array([k for k, _ in seen])
    qs = np.array([q for _, q in seen])
    assert np.all(qs >= t.lim_lo - 1e-12) and np.all(qs <= t.lim_hi + 1e-12)
    steps = np.abs(np.diff(qs, axis=0))
    allowed = t.max_speed * T * np.diff(ks)[:, None]
    assert np.all(steps <= allowed + 1e-12)
    assert steps.max() > 0.9 * allowed.max()  # the bound was reached, so it was what held the motion
    # what reached the device: inside the limits' pulse range, or 0 (released) at the very end
    lo, hi = calib.to_output(t, t.lim_lo) * 4, calib.to_output(t, t.lim_hi) * 4
    live = hist[:-1]
    assert np.all(live >= np.floor(lo)) and np.all(live <= np.ceil(hi))
    assert tuple(hist[-1]) == (0, 0)


def test_speed_and_amplitude_changes_are_smooth():
    m = demo.toy_model(2, period=1.0, amplitude=0.4)
    cal = maestro_cal(max_speed=1e3, reply_timeout=1.0)  # slew bound out of the way: the filter alone must smooth
    cal = cal._replace(servos=tuple(s._replace(limits=(-1.0, 1.0)) for s in cal.servos))
    seen, ticks, pending = [], [], []

    def control():
        out = list(pending)
        pending.clear()
        return out

    def on_tick(k, q):
        seen.append(q.copy())
        ticks.append(k)
        if len(seen) == 100:
            pending.extend([("speed", 2.0), ("amplitude", 1.5)])

    cfg = streamer.StreamConfig(rate=RATE, duration=2.0, tau=0.1)
    with emulator.MaestroEmulator() as dev:
        res = streamer.run(m, cal, open_port(dev), cfg, stepper=ellipse_stepper(), control=control, on_tick=on_tick)
    assert res.code == 0
    # The motion ticks (the duration is wall time: a late tick skips slots, so there may be
    # fewer than 2 s x RATE of them); the ramp's ticks follow.
    q = np.array(seen[:res.telemetry.motion_ticks])
    # Motion per tick of wall time: a late tick skips the ticks it missed, and the CPG
    # catches up over them (drift-free), so divide by the tick numbers that passed.
    d = np.linalg.norm(np.diff(q, axis=0), axis=1) / np.diff(np.array(ticks[:len(q)]))
    before = d[20:99].max()  # per-tick motion at speed 1, amplitude 1
    # ~ doubles speed times 1.5 amplitude: at most 3x the per-tick motion, and never a jump
    assert d[99:].max() < 3.3 * before
    # ... while an instant switch would have moved the state by 0.2 (=0.4*0.5) in one tick
    assert 0.2 > 10 * before
    tail = q[-100:]
    radius = np.linalg.norm(tail, axis=1)
    assert radius.mean() == pytest.approx(0.6, rel=0.03)  # 0.4 * 1.5
    ang = np.unwrap(np.arctan2(tail[:, 1], tail[:, 0]))
    span = ticks[len(q) - 1] - ticks[len(q) - 100]  # tick periods the tail covers (late ticks skip some)
    assert (ang[-1] - ang[0]) / (span * T) == pytest.approx(2 * np.pi * 2.0, rel=0.03)


def test_nan_is_never_sent_and_stream_rests():
    m = demo.toy_model(2)
    cal = maestro_cal()
    calls = {"n": 0}
    inner = ellipse_stepper()

    def step(q, omega, scale):
        calls["n"] += 1
        return np.full_like(q, np.nan) if calls["n"] >= 40 else inner(q, omega, scale)

    with emulator.MaestroEmulator() as dev:
        res = streamer.run(m, cal, open_port(dev), streamer.StreamConfig(rate=RATE, duration=5.0), stepper=step)
        time.sleep(0.05)
        hist = np.array(dev.history)[:, :2]
        assert dev.released and dev.errors == 0
    assert res.code == 1 and "not finite" in res.reason and res.rested and res.released
    assert np.all(np.isfinite(res.final))
    assert np.all((hist[:-1] >= 4000) & (hist[:-1] <= 8000)) and tuple(hist[-1]) == (0, 0)


def test_exception_in_tick_ramps_and_releases():
    m = demo.toy_model(2)
    calls = {"n": 0}

    def step(q, omega, scale):
        calls["n"] += 1
        if calls["n"] == 30:
            raise RuntimeError("boom")
        return q

    with emulator.MaestroEmulator() as dev:
        res = streamer.run(m, maestro_cal(), open_port(dev), streamer.StreamConfig(rate=RATE), stepper=step)
        time.sleep(0.05)
        assert dev.released
    assert res.code == 1 and res.reason == "RuntimeError: boom" and res.rested and res.released


def test_device_error_report_stops_the_stream():
    m = demo.toy_model(2)
    with emulator.MaestroEmulator() as dev:
        # Raised once the stream runs (start-up clears errors already latched, as it should).
        def on_tick(k, q):
            if k == 60:
                dev.raise_error(ms.ERR_CRC)

        res = streamer.run(m, maestro_cal(), open_port(dev), streamer.StreamConfig(rate=RATE, duration=5.0),
                           stepper=ellipse_stepper(), on_tick=on_tick)
        time.sleep(0.05)
        assert dev.released
    assert res.code == 1 and "Maestro reports serial CRC error" in res.reason and res.released
    assert res.telemetry.ticks < 5.0 * RATE


@pytest.mark.parametrize("model, protocol, crc", [("micro", "pololu", True), ("mini", "pololu", False), ("micro", "compact", False)])
def test_each_maestro_framing_reaches_the_device_intact(model, protocol, crc):
    m = demo.toy_model(3)
    cal = maestro_cal(3, model=model, protocol=protocol, crc=crc)
    with emulator.MaestroEmulator(model=model, crc=crc) as dev:
        res = streamer.run(m, cal, open_port(dev), streamer.StreamConfig(rate=RATE, duration=0.3), stepper=ellipse_stepper3())
        time.sleep(0.05)
        assert dev.errors == 0 and dev.error_log == [] and dev.released
        per_tick = 1 if model == "mini" else 3
        assert dev.target_packets == (res.telemetry.packets + 1) * per_tick  # + the release
        assert dev.counts.get(ms.SET_MULTIPLE_TARGETS, 0) == (0 if model == "micro" else dev.target_packets)
        assert dev.counts[ms.GET_ERRORS] >= 2  # the start handshake and the health polls


def ellipse_stepper3():
    def step(q, omega, scale):
        return q
    return step


def test_dynamixel_session_arms_watchdog_and_releases():
    m = demo.toy_model(2)
    with emulator.DynamixelEmulator(ids=(1, 2), positions=[1800, 2300]) as dev:
        seen = []
        res = streamer.run(m, dxl_cal(), open_port(dev), streamer.StreamConfig(rate=RATE, duration=0.5),
                           stepper=ellipse_stepper(), on_tick=lambda k, q: seen.append(q.copy()))
        time.sleep(0.05)
        st = dev.state()
        writes = list(dev.writes)
    assert res.code == 0 and res.rested and res.released
    assert st["released"] and st["bad_packets"] == [] and st["watchdog"] == {1: 0, 2: 0}
    assert not any(st["watchdog_fired"].values())
    assert (1, 98, bytes([5])) in writes and (2, 98, bytes([5])) in writes  # 100 ms armed at start
    assert (1, 64, b"\x01") in writes and writes[-2:] == [(1, 98, b"\x00"), (2, 98, b"\x00")]
    assert st["sync_writes"] == res.telemetry.packets
    # the stream started where the servos were (1800, 2300 counts), not at rest
    t = calib.table(dxl_cal())
    np.testing.assert_allclose(seen[0], calib.from_output(t, [1800, 2300]), atol=t.max_speed[0] * T + 1e-9)


def test_dynamixel_hardware_alert_stops_the_stream():
    m = demo.toy_model(2)
    with emulator.DynamixelEmulator(ids=(1, 2)) as dev:
        threading.Timer(0.3, lambda: dev.servos[2].put(70, 1, 0b100000)).start()  # overload error
        res = streamer.run(m, dxl_cal(), open_port(dev), streamer.StreamConfig(rate=RATE, duration=5.0),
                           stepper=ellipse_stepper())
        time.sleep(0.05)
        assert dev.released
    assert res.code == 1 and "ID 2 hardware error: overload error" in res.reason


def test_dry_run_runs_the_same_pipeline_into_a_log():
    m = demo.toy_model(2)
    log = io.StringIO()
    port = streamer.DryPort(log)
    res = streamer.run(m, maestro_cal(), port, streamer.StreamConfig(rate=RATE, duration=0.2), stepper=ellipse_stepper(),
                       on_tick=lambda k, q: None)
    assert res.code == 0 and res.released
    lines = log.getvalue().splitlines()
    data = b"".join(bytes.fromhex(line.split()[1]) for line in lines)
    cmds = ms.Parser().feed(data)
    assert all(isinstance(c, ms.Command) for c in cmds)
    targets = [c for c in cmds if c.command == ms.SET_MULTIPLE_TARGETS]
    assert len(targets) == res.telemetry.packets + 1
    assert targets[-1].data[2:] == (0, 0, 0, 0)  # the release
