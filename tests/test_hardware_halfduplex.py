"""The DYNAMIXEL bus is half duplex: no Sync Write may go out while a health reply is due.

The emulator models the line at a baud (``DynamixelEmulator(baud=...)``): host
bytes take their line time, a servo answers after its 500 µs return delay and
its status packet reaches the host only when a real line would have carried
its last byte; host bytes on the line during an answer are a collision
(counted, the instruction lost, the answer corrupted). On a pty nothing
collides physically, so this model is what makes "no collision" testable.

At the default settings (100 Hz, 57600 baud, two servos, health read every
0.1 s) there are 10 health reads a second, each answered 14.0 ms after its
polling tick's deadline, so each holds back one tick, whose target goes out
as soon as the reply is in: no slot skipped, no collision, no lost packet.
On a loaded host the reply can reach the streamer past the next deadline,
and then the slots it outlasts are skipped: the bounds below allow that, but
not a collision or a lost packet.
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
from cpgjax.hardware import dynamixel as dxl

BAUD = 57600
LATE_S = 0.050  # a wake-up a loaded shared host may delay (as in test_hardware_hardening)
HEALTH_ADDR = buses.DXL_HEALTH[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("halfduplex")
    m = demo.toy_model(2)
    mdl.save(str(d / "toy.npz"), m)
    (d / "dxl.toml").write_text(calib.template(m, "dynamixel"))
    return {"dir": d, "toy": str(d / "toy.npz"), "dynamixel": str(d / "dxl.toml")}


def dxl_cal():
    return calib.parse(tomllib.loads(calib.template(demo.toy_model(2), "dynamixel")), "test")


def open_port(dev, baud=BAUD):
    return serial.Serial(dev.port, baud, timeout=0, write_timeout=0.5)


def read_packets(port, timeout=1.0):
    r, got, end = dxl.PacketReader(), [], time.monotonic() + timeout
    while time.monotonic() < end:
        got += r.feed(port.read(256))
        if got:
            return got
        time.sleep(0.001)
    return got


def health_reads(dev, after=0.0):
    """Emulator read times of the health queries (Read of Hardware Error Status ..)."""
    return [t for t, inst, _ in dev.instruction_log if inst == dxl.READ and t >= after]


def answer_gaps(dev):
    """For each servo answer on the line: its end to the start of the host's next bytes (s)."""
    gaps, line = [], list(dev.line)
    for i, (who, _, end, _) in enumerate(line):
        if who == "servo":
            nxt = next((x for x in line[i + 1:] if x[0] == "host"), None)
            if nxt is not None:
                gaps.append(nxt[1] - end)
    return np.array(gaps)


# ---------------------------------------------------------------- the emulator's line model


def test_emulator_counts_a_sync_write_into_an_answer_as_a_collision():
    health = dxl.read(1, buses.DXL_HEALTH)
    goal = dxl.goal_positions([1, 2], [2048, 2048])
    with emulator.DynamixelEmulator(ids=(1, 2), baud=BAUD) as dev, open_port(dev) as port:
        # Waiting for the answer first: the line is free, nothing collides.
        t = time.monotonic()
        port.write(health)
        got = read_packets(port)
        took = time.monotonic() - t
        port.write(goal)
        time.sleep(0.05)
        assert dev.collisions == 0 and dev.bad_packets == [] and dev.sync_writes == 1
        assert len(got) == 1 and isinstance(got[0], dxl.Packet) and got[0].id == 1
        # The answer comes when the line would carry it: query, 500 µs, 40-byte reply.
        assert took >= (len(health) + 40) * 10 / BAUD + 500e-6 - 1e-3, took
        # Writing while the answer is due (what a tick that did not wait would do): a collision.
        port.write(health)
        port.write(goal)
        got = read_packets(port)
        time.sleep(0.05)
        assert dev.collisions == 1 and dev.bad_packets == ["collision"] and dev.sync_writes == 1
        assert len(got) == 1 and isinstance(got[0], dxl.BadPacket) and got[0].reason == "crc"


# ---------------------------------------------------------------- the rate check


def test_line_limits_count_the_target_packet_and_bound_the_health_holds():
    cal = dxl_cal()
    lt = streamer.line_times(cal, BAUD)
    assert (lt.target_bytes, lt.query_bytes, lt.reply_bytes, lt.half_duplex) == (24, 14, 40, True)
    assert lt.exchange_s == pytest.approx((14 + 40) * 10 / BAUD + 500e-6)
    limit, nbytes = streamer.link_limit(cal, BAUD)
    assert nbytes == 24 and limit == pytest.approx(240.0)
    # the defaults: one tick in every ten waits for the health reply
    assert streamer.held_ticks(lt, 100) == 1 and streamer.poll_slots(100, 0.1) == 10
    for rate in (1, 50, 71, 72, 100, 200, 240):
        streamer.check_rate(cal, rate, BAUD)
    assert streamer.held_ticks(lt, 240) == 3 and streamer.poll_slots(240, 0.1) == 24  # 12.5% at the limit
    with pytest.raises(streamer.InputError) as e:
        streamer.check_rate(cal, 241, BAUD)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("--rate 241: each tick puts a 24-byte target packet on the line; "
                                              "57600 baud carries at most 240 such ticks per second")
    # A slow line: the health read (82 ms at 9600 baud) would hold back half the ticks at 20 Hz.
    with pytest.raises(streamer.InputError) as e:
        streamer.check_rate(cal, 20, 9600)
    msg = str(e.value)
    assert "\n" not in msg and "so 1 of every 2 ticks would wait for it (over 25%)" in msg and msg.endswith("or use --rate 12")
    streamer.check_rate(cal, 12, 9600)
    # no health reads (poll_period 0): only the target packet counts
    streamer.check_rate(cal, 40, 9600, poll_period=0)


def test_cli_default_baud_refuses_only_a_rate_the_target_packet_cannot_fit(files, monkeypatch, capsys):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    argv = ["stream", files["toy"], "--device", "dynamixel:/dev/ttyUSB0", "--calibration", files["dynamixel"], "--dry-run",
            "--duration", "0.05", "--backend", "numpy"]
    assert cli.main(argv) == 0  # the default --rate 100 at the default 57600 baud
    capsys.readouterr()
    rc = cli.main(argv + ["--rate", "300"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith("cpgjax: error: --rate 300: each tick puts a 24-byte target packet on the line; "
                          "57600 baud carries at most 240 such ticks per second; raise the baud")


# ---------------------------------------------------------------- streaming at the defaults


@pytest.mark.realtime
def test_default_rate_at_57600_baud_streams_without_collisions(files, tmp_path, capsys):
    """`cpgjax stream` with no --rate and no @BAUD: 100 Hz on a 57600 baud line, for 1 s."""
    tel_path = tmp_path / "tel.json"
    with emulator.DynamixelEmulator(ids=(1, 2), baud=BAUD) as dev:
        rc = cli.main(["stream", files["toy"], "--device", f"dynamixel:{dev.port}", "--calibration", files["dynamixel"],
                       "--duration", "1", "--backend", "numpy", "--telemetry", str(tel_path)])
        time.sleep(0.05)
        st = dev.state()
        gaps = answer_gaps(dev)
        sync_times = list(dev.sync_write_times)
        reads = health_reads(dev, after=sync_times[0])
    err = capsys.readouterr().err
    tel = json.loads(tel_path.read_text())
    assert rc == 0, err
    assert err.strip().splitlines()[-1] == "cpgjax: stream stopped: duration reached; ramped to rest and released 2 servo(s)"
    assert tel["rate_hz"] == 100.0 and 1.0 <= tel["motion_s"] <= 1.05
    # nothing lost, nothing collided: every packet reached the servos well-formed
    assert st["collisions"] == 0 and st["bad_packets"] == [], st
    assert st["sync_writes"] == tel["packets"] and st["released"] and not any(st["watchdog_fired"].values())
    # the health checks still happen, every 0.1 s, and each answer was read and checked
    assert 9 <= tel["polls"] <= 11 and tel["replies"] == tel["polls"] == len(reads), (tel, reads)
    # writes wait only around health exchanges: at most the one tick each poll holds back at 100 Hz,
    # its target sent as soon as the reply is in. The reply is due 4 ms after that tick's deadline;
    # only a host (or emulator thread) delayed past the next deadline makes a wait skip a slot.
    # The timing bounds below are loose (a test worker on a loaded host can wake late by tens of ms);
    # what must hold exactly is above: no collision, every write received.
    assert 1 <= tel["line_waits"] <= tel["polls"] and tel["line_wait_us"]["p50"] < 50_000, tel
    assert tel["motion_ticks"] + tel["overruns"] + tel["line_skips"] >= 100
    assert len(gaps) >= tel["polls"] and np.all(gaps >= 0) and np.median(gaps) < 0.02, gaps
    # As the servos saw it: every gap of over 1.5 ticks between two targets has a health read in it,
    # unless the host woke late there (an overrun), or one target arrived (or was stamped by the emulator's
    # thread) late within its own slot and the next came on schedule: then the two gaps together still span
    # at most two ticks (plus 2 ms), and no slot's write was held back.
    sent = sync_times[:tel["motion_ticks"]]
    gaps_at = [(a, b, c) for a, b, c in zip(sent, sent[1:], sent[2:] + [None])]
    long_gaps = [(a, b, c) for a, b, c in gaps_at if b - a > 1.5 * 0.01]
    unexplained = [(a, b) for a, b, c in long_gaps
                   if not any(a - 0.001 <= r <= b for r in reads) and not (c is not None and c - a <= 2 * 0.01 + 0.002)]
    assert len(unexplained) <= tel["overruns"], (unexplained, tel)


class PollWatch:
    """The port, calling ``hook(n)`` after the n-th health query (n = 1, 2, ...) it writes."""

    def __init__(self, port, hook):
        self._port, self._hook, self.polls = port, hook, 0

    def write(self, data):
        n = self._port.write(data)
        if len(data) > 9 and data[7] == dxl.READ and data[8:10] == bytes((HEALTH_ADDR, 0)):
            self.polls += 1
            self._hook(self.polls)
        return n

    def __getattr__(self, name):
        return getattr(self._port, name)


def test_a_stop_while_a_health_reply_is_due_waits_for_the_line():
    """A stop requested right after a polling tick's writes: the first ramp packet waits
    the ~14 ms the reply holds the line, not more; the ramp and the release collide with nothing."""
    stop = streamer.Stop()
    with emulator.DynamixelEmulator(ids=(1, 2), baud=BAUD) as dev, open_port(dev) as port:
        watched = PollWatch(port, lambda n: n == 3 and stop.request("test stop"))
        res = streamer.run(demo.toy_model(2), dxl_cal(), watched,
                           streamer.StreamConfig(rate=100, duration=5.0, backend="numpy"), stop=stop)
        time.sleep(0.05)
        st = dev.state()
    tel = res.telemetry
    assert res.reason == "test stop" and res.code == 0 and res.rested and res.released
    assert st["collisions"] == 0 and st["bad_packets"] == [] and st["released"]
    assert tel.replies == tel.polls == 3 and tel.line_waits >= 3
    # the line is free 14.0 ms after the polling tick's writes (targets, query, 500 µs, reply)
    assert 0.009 <= tel.stop_latency_s <= 0.100, tel.stop_latency_s  # the stop bound of test_hardware_hardening


def test_a_fault_right_after_a_health_query_ramps_without_collisions():
    """The CPG turns non-finite in the step computed just after a polling tick's writes:
    the fault ramp waits for the reply before its first packet."""
    from cpgjax.hardware import step as hstep

    m = demo.toy_model(2)
    inner, _ = hstep.make(m.params, 0.01, "euler", "numpy")
    poisoned = {"on": False}

    def step(q, omega, scale):
        return np.full_like(q, np.nan) if poisoned["on"] else inner(q, omega, scale)

    with emulator.DynamixelEmulator(ids=(1, 2), baud=BAUD) as dev, open_port(dev) as port:
        watched = PollWatch(port, lambda n: poisoned.update(on=n == 2))
        res = streamer.run(m, dxl_cal(), watched, streamer.StreamConfig(rate=100, duration=5.0), stepper=step)
        time.sleep(0.05)
        st = dev.state()
    assert res.code == 1 and "not finite" in res.reason and res.rested and res.released
    assert res.telemetry.polls == 2 and st["collisions"] == 0 and st["bad_packets"] == [] and st["released"]


def test_maestro_is_full_duplex_and_never_waits():
    cal = calib.parse(tomllib.loads(calib.template(demo.toy_model(2), "maestro")), "test")
    with emulator.MaestroEmulator() as dev, open_port(dev, 115200) as port:
        res = streamer.run(demo.toy_model(2), cal, port, streamer.StreamConfig(rate=200, duration=0.5, backend="numpy"))
        time.sleep(0.05)
        assert dev.errors == 0 and dev.released
    tel = res.telemetry
    assert res.code == 0 and tel.polls >= 4 and tel.line_waits == 0 and tel.line_skips == 0
    assert tel.replies >= tel.polls - 1  # the last answer may still be in flight at the stop

