"""What the stream puts on the serial line, and the rates the line and the loop can hold.

A tick's target packet must fit in the tick period (10 bits per byte, 8N1).
The health query goes out once per poll period: on a Maestro (full duplex) it
uses the slack of that period's ticks; on a DYNAMIXEL bus (half duplex) its
answer shares the host's line, so the ticks that come while it is due wait
for it (``held_ticks``), at most ``MAX_HELD_FRACTION`` of a poll period's.
``check_rate`` refuses, in one line, a rate above ``MAX_RATE`` or above what
the line carries.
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
    return LineTimes(target, target * byte_s, len(req.data), reply, exchange, bus.half_duplex)


def poll_slots(rate: float, poll_period: float) -> int:
    """Tick slots between two health queries (0: no queries)."""
    return max(1, int(round(poll_period * rate))) if poll_period > 0 else 0


def held_ticks(lt: LineTimes, rate: float) -> int:
    """Tick slots after a polling tick whose target waits for the health reply (half duplex; 0 otherwise).

    The polling tick writes its target then the query; the servo answers after its
    return delay; the line is free again ``target_s + exchange_s`` after that tick's
    deadline, and each tick deadline before then finds the reply still due.
    """
    if not lt.half_duplex:
        return 0
    return max(0, math.ceil((lt.target_s + lt.exchange_s) * rate - 1e-9) - 1)


def link_limit(cal: calib.Calibration, baud: float, poll_period: float = 0.1) -> tuple[float, int]:
    """(most ticks per second, bytes of one target packet) a serial line at ``baud`` carries.

    The per-tick bound counts only what every tick carries: its target packet
    (10 bits per byte, 8N1) must fit in the tick period. The health query is sent
    once per ``poll_period``, not every tick: on a Maestro (full duplex) its bytes
    must fit in the slack of the poll period's ticks (the answer comes back on the
    Maestro's own line); on a DYNAMIXEL bus (half duplex) the streamer holds back
    the targets of the ticks that come while the answer is due (``held_ticks``),
    which ``check_rate`` bounds separately (``MAX_HELD_FRACTION``).
    """
    lt = line_times(cal, baud)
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


def _rate_ok(lt: LineTimes, rate: float, poll_period: float) -> bool:
    if rate * lt.target_s > 1.0 + 1e-9:
        return False
    every = poll_slots(rate, poll_period)
    if not every:
        return True
    if lt.half_duplex:
        return held_ticks(lt, rate) <= MAX_HELD_FRACTION * every
    return every * (1.0 / rate - lt.target_s) >= lt.exchange_s


def check_rate(cal: calib.Calibration, rate: float, baud: float | None = None, poll_period: float = 0.1) -> None:
    """Refuse, in one line (InputError), a rate the streamer or the serial line cannot hold.

    With ``baud``: a rate whose target packet alone does not fit in a tick
    (``link_limit``), and on a DYNAMIXEL bus a rate at which one health exchange
    would hold back more than ``MAX_HELD_FRACTION`` of a poll period's ticks.
    """
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"--rate {rate!r} must be a positive finite number of ticks per second")
    if rate > MAX_RATE:
        raise InputError(f"--rate {rate:g} is above the {MAX_RATE:g} Hz limit: servos take a new position every "
                         f"1-20 ms at best and a host loop cannot keep a shorter tick than 0.5 ms; use --rate {MAX_RATE:g} or less")
    if not baud:
        return
    lt = line_times(cal, baud)
    if _rate_ok(lt, rate, poll_period):
        return
    how = ("raise the baud (the servos' Baud Rate setting)" if cal.kind == "dynamixel" else
           "raise the baud (a Maestro on its USB command port ignores the baud, so a higher @BAUD costs nothing there)")
    best = next((r for r in range(min(int(rate), int(MAX_RATE)), 0, -1) if _rate_ok(lt, float(r), poll_period)), None)
    lower = f" or use --rate {best:d}" if best else ""
    limit, nbytes = link_limit(cal, baud, poll_period)
    if rate > limit:
        extra = "" if lt.half_duplex or not poll_period > 0 else f", with a {lt.query_bytes}-byte health query every {poll_period:g} s"
        raise InputError(f"--rate {rate:g}: each tick puts a {nbytes}-byte target packet on the line; {baud:g} baud carries at most "
                         f"{math.floor(limit):d} such ticks per second{extra}; {how}{lower}")
    every, held = poll_slots(rate, poll_period), held_ticks(lt, rate)
    raise InputError(f"--rate {rate:g}: a tick with a DYNAMIXEL health read holds the half-duplex line "
                     f"{(lt.target_s + lt.exchange_s) * 1e3:.1f} ms at {baud:g} baud ({nbytes}-byte targets, {lt.query_bytes}-byte query, "
                     f"the servo's {DXL_RETURN_DELAY_S * 1e6:.0f} µs return delay, {lt.reply_bytes}-byte reply), so {held} of every {every} "
                     f"ticks would wait for it (over {MAX_HELD_FRACTION:.0%}); {how}{lower}")
