"""What the stream puts on the serial line, and the rates the line and the loop can hold.

A tick's target packet must fit in the tick period (10 bits per byte, 8N1).
The health query goes out once per poll period: on a Maestro (full duplex) it
uses the slack of that period's ticks; on a DYNAMIXEL bus (half duplex) its
answer shares the host's line, so the ticks that come while it is due wait
for it (``held_ticks``), at most ``MAX_HELD_FRACTION`` of a poll period's.
With ``--feedback`` every tick also reads the servos' present positions and
waits for the answers: the target packet, the read and its answers (each
after the servo's return delay) must fit in ``FEEDBACK_LINE_SHARE`` of a
tick. ``check_rate`` refuses, in one line, a rate above ``MAX_RATE`` or
above what the line carries; ``check_feedback`` refuses ``--feedback`` on a
Maestro.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from cpgjax.errors import InputError
from cpgjax.hardware import bus as buses
from cpgjax.hardware import calibration as calib
from cpgjax.hardware.stream_config import MAX_RATE

# DYNAMIXEL X default Return Delay Time (address 9 = 250 -> 500 µs): the servo
# waits this long before answering, with the half-duplex line held.
DXL_RETURN_DELAY_S = 500e-6
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


class LineTimes(NamedTuple):
    """What the stream puts on a serial line at one baud (10 bits per byte, 8N1)."""
    target_bytes: int  # one tick's target packet (every tick carries one)
    target_s: float
    query_bytes: int  # the health query (every poll period)
    reply_bytes: int  # its answer
    exchange_s: float  # line time of one health exchange: the query and, half duplex, the return delay and the reply
    half_duplex: bool  # the answer shares the host's line (DYNAMIXEL): no target may go out while it is due
    read_bytes: int = 0  # --feedback: the present-position read every tick carries (0: the bus has none)
    read_reply_bytes: int = 0  # its answers: one status packet per servo
    read_s: float = 0.0  # line time of one read: the instruction, then per servo its return delay and answer


def line_times(cal: calib.Calibration, baud: float) -> LineTimes:
    bus = buses.make(cal)
    t = calib.table(cal)
    byte_s = BITS_PER_BYTE / float(baud)
    target = len(bus.targets(calib.device_units(cal, calib.to_output(t, t.rest))))
    req = bus.poll(0)
    reply = buses.poll_reply_bytes(cal, req)
    if bus.half_duplex:
        exchange = (len(req.data) + reply) * byte_s + (DXL_RETURN_DELAY_S if reply else 0.0)
    else:
        exchange = len(req.data) * byte_s  # the answer comes back on the device's own TX line
    read = len(bus.sense().data) if bus.sense is not None else 0
    answers = buses.sense_reply_bytes(cal) if read else 0
    read_s = (read + answers) * byte_s + (len(cal.servos) * DXL_RETURN_DELAY_S if read else 0.0)
    return LineTimes(target, target * byte_s, len(req.data), reply, exchange, bus.half_duplex, read, answers, read_s)


def tick_line_s(lt: LineTimes, feedback: bool = False) -> float:
    """Line time every tick takes: its target packet and, with feedback, the present-position read."""
    return lt.target_s + (lt.read_s if feedback else 0.0)


def poll_slots(rate: float, poll_period: float) -> int:
    """Tick slots between two health queries (0: no queries)."""
    return max(1, int(round(poll_period * rate))) if poll_period > 0 else 0


def held_ticks(lt: LineTimes, rate: float, feedback: bool = False) -> int:
    """Tick slots after a polling tick whose target waits for the health reply (half duplex; 0 otherwise).

    The polling tick writes its target (with feedback: and the present-position
    read, whose answers it waits for) then the query; the servo answers after its
    return delay; the line is free again ``tick_line_s + exchange_s`` after that
    tick's deadline, and each tick deadline before then finds the reply still due.
    """
    if not lt.half_duplex:
        return 0
    return max(0, math.ceil((tick_line_s(lt, feedback) + lt.exchange_s) * rate - 1e-9) - 1)


def link_limit(cal: calib.Calibration, baud: float, poll_period: float = 0.1, feedback: bool = False) -> tuple[float, int]:
    """(most ticks per second, bytes of one target packet) a serial line at ``baud`` carries.

    The per-tick bound counts only what every tick carries: its target packet
    (10 bits per byte, 8N1) must fit in the tick period. The health query is sent
    once per ``poll_period``, not every tick: on a Maestro (full duplex) its bytes
    must fit in the slack of the poll period's ticks (the answer comes back on the
    Maestro's own line); on a DYNAMIXEL bus (half duplex) the streamer holds back
    the targets of the ticks that come while the answer is due (``held_ticks``),
    which ``check_rate`` bounds separately (``MAX_HELD_FRACTION``). With
    ``feedback`` (DYNAMIXEL) every tick also carries the present-position read and
    its answers, and the two together may take ``FEEDBACK_LINE_SHARE`` of a tick.
    """
    lt = line_times(cal, baud)
    if feedback:
        return FEEDBACK_LINE_SHARE / tick_line_s(lt, True), lt.target_bytes
    limit = 1.0 / lt.target_s
    if not lt.half_duplex and poll_period > 0:
        limit = max(0.0, 1.0 - lt.exchange_s / poll_period) / lt.target_s
    return limit, lt.target_bytes


# At most this fraction of the ticks of a poll period may wait for a DYNAMIXEL
# health reply. A tick that waits sends its target late (or not at all, if the
# reply holds the line past the next deadline), so the servos keep the old goal
# that long. At a quarter: at least 3/4 of the targets go out on their
# deadline; the line is held at most about a quarter of the poll period plus a
# tick (~25 ms + T at the default 0.1 s), well inside the template's 100 ms Bus
# Watchdog and the 100 ms a stop may take (a stop waits for the line too); and
# the health check keeps its period. Beyond that the stream would spend most of
# its ticks waiting on health reads: the baud, not the rate, is what to change.
MAX_HELD_FRACTION = 0.25
# With --feedback each tick waits for its read's answers before it steps the
# CPG, so its line time is time the tick spends: at most this share of a tick.
# The rest is for what the line time leaves out: the host's wake-up jitter
# (up to ~0.1 ms), a USB adapter's latency (1 ms with its latency timer at 1)
# and the CPG step (tens of µs); a read that takes longer counts as failed.
FEEDBACK_LINE_SHARE = 0.75


def check_feedback(kind: str, threshold: float = 0.05) -> None:
    """Refuse, in one line (InputError), ``--feedback`` on a ``kind`` of controller that cannot read where its
    servos are, or a bad threshold."""
    if kind != "dynamixel":
        raise InputError("--feedback needs DYNAMIXEL servos: a Maestro reports only the pulse it sends (its own target), "
                         "never where the servo is; drop --feedback, or use a DYNAMIXEL bus")
    if not (0 < threshold < 1):
        raise InputError(f"--feedback-threshold {threshold!r} must be a fraction of each joint's calibrated range "
                         "between 0 and 1 (e.g. 0.05 for 5%)")


def _rate_ok(lt: LineTimes, rate: float, poll_period: float, feedback: bool = False) -> bool:
    if rate * tick_line_s(lt, feedback) > (FEEDBACK_LINE_SHARE if feedback else 1.0) + 1e-9:
        return False
    every = poll_slots(rate, poll_period)
    if not every:
        return True
    if lt.half_duplex:
        return held_ticks(lt, rate, feedback) <= MAX_HELD_FRACTION * every
    return every * (1.0 / rate - lt.target_s) >= lt.exchange_s


def check_rate(cal: calib.Calibration, rate: float, baud: float | None = None, poll_period: float = 0.1,
               feedback: bool = False) -> None:
    """Refuse, in one line (InputError), a rate the streamer or the serial line cannot hold.

    With ``baud``: a rate whose target packet alone does not fit in a tick
    (``link_limit``; with ``feedback``, the target and the present-position read
    in ``FEEDBACK_LINE_SHARE`` of it), and on a DYNAMIXEL bus a rate at which one
    health exchange would hold back more than ``MAX_HELD_FRACTION`` of a poll
    period's ticks. ``feedback`` on a Maestro is refused first (``check_feedback``).
    """
    if feedback:
        check_feedback(cal.kind)
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"--rate {rate!r} must be a positive finite number of ticks per second")
    if rate > MAX_RATE:
        raise InputError(f"--rate {rate:g} is above the {MAX_RATE:g} Hz limit: servos take a new position every "
                         f"1-20 ms at best and a host loop cannot keep a shorter tick than 0.5 ms; use --rate {MAX_RATE:g} or less")
    if not baud:
        return
    lt = line_times(cal, baud)
    if _rate_ok(lt, rate, poll_period, feedback):
        return
    how = ("raise the baud (the servos' Baud Rate setting)" if cal.kind == "dynamixel" else
           "raise the baud (a Maestro on its USB command port ignores the baud, so a higher @BAUD costs nothing there)")
    best = next((r for r in range(min(int(rate), int(MAX_RATE)), 0, -1) if _rate_ok(lt, float(r), poll_period, feedback)), None)
    lower = f" or use --rate {best:d}" if best else ""
    limit, nbytes = link_limit(cal, baud, poll_period, feedback)
    if feedback and rate > limit:
        n = len(cal.servos)
        raise InputError(f"--rate {rate:g} with --feedback: each tick puts a {nbytes}-byte target packet and a {lt.read_bytes}-byte "
                         f"present-position read on the line and waits for {n} answer(s) of {lt.read_reply_bytes // n} bytes, each "
                         f"after the servo's {DXL_RETURN_DELAY_S * 1e6:.0f} µs return delay: {tick_line_s(lt, True) * 1e3:.1f} ms "
                         f"at {baud:g} baud, at most {FEEDBACK_LINE_SHARE:.0%} of a tick (the rest is the host's wake-up, the USB "
                         f"adapter's latency and the CPG step), so at most {math.floor(limit):d} such ticks per second; {how}{lower}")
    if rate > limit:
        extra = "" if lt.half_duplex or not poll_period > 0 else f", with a {lt.query_bytes}-byte health query every {poll_period:g} s"
        raise InputError(f"--rate {rate:g}: each tick puts a {nbytes}-byte target packet on the line; {baud:g} baud carries at most "
                         f"{math.floor(limit):d} such ticks per second{extra}; {how}{lower}")
    every, held = poll_slots(rate, poll_period), held_ticks(lt, rate, feedback)
    read = f", the {lt.read_bytes}-byte present-position read and its answers" if feedback else ""
    raise InputError(f"--rate {rate:g}: a tick with a DYNAMIXEL health read holds the half-duplex line "
                     f"{(tick_line_s(lt, feedback) + lt.exchange_s) * 1e3:.1f} ms at {baud:g} baud ({nbytes}-byte targets{read}, "
                     f"{lt.query_bytes}-byte query, "
                     f"the servo's {DXL_RETURN_DELAY_S * 1e6:.0f} µs return delay, {lt.reply_bytes}-byte reply), so {held} of every {every} "
                     f"ticks would wait for it (over {MAX_HELD_FRACTION:.0%}); {how}{lower}")
