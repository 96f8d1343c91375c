"""The streamer: a fixed-rate loop from the CPG to the servos, on the wall clock.

Each tick k wakes at the absolute deadline t0 + k T (never "now + T", so
timing errors do not accumulate), then

1. steps the CPG by T. A tick that wakes late skips the tick slots it missed
   (an *overrun*, counted): nothing is sent for them, but the CPG still runs
   their steps before this tick's packet, so the rhythm keeps wall-clock time
   and the servos get fewer, larger (still slew-limited) steps. That catch-up
   is capped at ``CATCHUP_BUDGET_S`` of compute per tick; steps past the cap
   are dropped (the CPG falls behind the wall clock: ``cpg_lag_s``), so a host
   too slow for the CPG itself still ticks, still checks for a stop request
   every tick, and ends on time. Speed and amplitude follow their requested
   values through a first-order filter, s <- s + (s* - s)(1 - exp(-T / tau)),
   applied as omega * s and scale * a, so a change bends the rhythm instead of
   jumping it;
2. refuses a non-finite CPG state (the tick raises, and the stop path runs);
3. clamps each servo's joint value into its limits, then moves the commanded
   value toward it by at most max_speed * (time since the last packet): the
   slew limit;
4. converts through the calibration and writes one packet for all servos;
5. every ``poll_period`` sends a health query after the targets and checks
   earlier answers; no answer within ``reply_timeout`` is a serial timeout.
   On a half-duplex bus (DYNAMIXEL) the answer shares the line, so a tick
   whose deadline comes while it is still due does not write: it waits for
   the answer (or its deadline) and writes its target as soon as the line is
   free (``line_waits``); tick slots the wait outlasts get no packet
   (``line_skips``, not overruns: the CPG still runs them). The same wait
   comes before the first ramp packet and before the release, so no packet
   ever goes out while a servo is answering.

With ``feedback`` (DYNAMIXEL, ``--feedback``) each moving tick also reads the
servos' present positions after its targets, waits for the answers, and if a
joint is held over ``feedback_threshold`` of its range away from its command,
the CPG steps on from the measured state instead of its own
(``stream_feedback``); the rate check counts the read.

``duration`` is wall time: the stream stops at the first tick at or after
t0 + duration, however many ticks ran. Rates above ``MAX_RATE`` are refused
(``check_rate``, which the CLI also runs against the serial line's baud: the
target packet must fit in a tick, and on a DYNAMIXEL bus one health exchange
may hold back at most ``MAX_HELD_FRACTION`` of a poll period's ticks); a
rate the host cannot hold is *degraded*: a one-line ``warn`` once it is seen
(after ``WARN_AFTER_S`` of motion, or at the end), and the telemetry says so.

Stopping (duration reached, a signal, an exception, a device fault, a serial
timeout) ramps the commands to the rest pose under the same slew limit while
the port still works, then releases the servos (Maestro target 0, DYNAMIXEL
torque off). A stop request is seen within ``STOP_CHECK_S`` (no sleep is
longer) plus one tick's work, and the first ramp packet goes out at once (on a
DYNAMIXEL bus, once a health answer then due is in: its line time); the
ramp ends at rest, after ``max_ramp`` seconds of wall time, or on a second
request. A port that fails on write (unplugged) can only be abandoned: the
device-side timeout (Maestro serial timeout, DYNAMIXEL Bus Watchdog) is then
what stops the servos.

The pieces, each its own module: ``stream_config`` (``StreamConfig`` and
the loop's tunings), ``stream_link`` (line times, ``check_rate``,
``check_feedback``), ``stream_port`` (port errors, ``DryPort``),
``stream_start`` (the handshake), ``stream_feedback`` (``Feedback``, the
read of every tick), ``stream_stop`` (``Stop``, the sleeps, the fault ramp),
``stream_loop`` (the run's steps), ``stream_realtime`` (what the loop runs
under: no GC, SCHED_FIFO) and ``stream_telemetry`` (``Telemetry``,
``Result``); this module re-exports their public names.
"""
from __future__ import annotations

import time
from typing import Callable

from cpgjax.errors import InputError
from cpgjax.hardware import calibration as calib
from cpgjax.hardware.stream_config import (CATCHUP_BUDGET_S, DEGRADED_LAG, DEGRADED_SKIPPED, LINE_POLL_S, MAX_RATE,
                                           STOP_CHECK_S, WARN_AFTER_S, StreamConfig)
from cpgjax.hardware.stream_feedback import FEEDBACK_MIN_FAILS, FEEDBACK_SLACK_S, Feedback
from cpgjax.hardware.stream_link import (BITS_PER_BYTE, DXL_RETURN_DELAY_S, FEEDBACK_LINE_SHARE, MAX_HELD_FRACTION, LineTimes,
                                         check_feedback, check_rate, held_ticks, line_times, link_limit, poll_slots,
                                         tick_line_s)
from cpgjax.hardware.stream_loop import Stream, start_point
from cpgjax.hardware.stream_port import PORT_ERRORS, DryPort, Fault, PortDead
from cpgjax.hardware.stream_realtime import loop_conditions
from cpgjax.hardware.stream_start import handshake, transact
from cpgjax.hardware.stream_stop import Stop, sleep_until
from cpgjax.hardware.stream_telemetry import Result, Telemetry

__all__ = [
    "run", "StreamConfig", "Stop", "Result", "Telemetry", "DryPort", "PortDead", "Fault", "PORT_ERRORS", "InputError",
    "check_rate", "link_limit", "line_times", "LineTimes", "poll_slots", "held_ticks", "handshake", "transact",
    "sleep_until", "start_point", "MAX_RATE", "STOP_CHECK_S", "CATCHUP_BUDGET_S", "DEGRADED_SKIPPED", "DEGRADED_LAG",
    "WARN_AFTER_S", "LINE_POLL_S", "DXL_RETURN_DELAY_S", "BITS_PER_BYTE", "MAX_HELD_FRACTION",
    "check_feedback", "tick_line_s", "Feedback", "FEEDBACK_LINE_SHARE", "FEEDBACK_SLACK_S", "FEEDBACK_MIN_FAILS",
]


def run(model, cal: calib.Calibration, port, cfg: StreamConfig, *, stop: Stop | None = None,
        control: Callable[[], list] | None = None, stepper=None, on_tick: Callable | None = None,
        clock=time.perf_counter, warn: Callable[[str], None] | None = None) -> Result:
    """Stream ``model`` to the servos of ``cal`` through ``port`` (see module docstring).

    ``control()`` returns pending online changes, a list of ("speed"|"amplitude", value).
    ``stepper`` overrides the host CPG step (tests); ``on_tick(k, q_cmd)`` observes each tick
    (k: the tick slot, which skips the slots of late ticks). ``warn(line)`` is called once if
    the host cannot hold the rate. A rate above ``MAX_RATE`` raises InputError before anything is sent.
    """
    stream = Stream(model, cal, port, cfg, stop or Stop(), stepper, clock)
    ended = stream.start()
    if ended is not None:
        return ended
    stream.prepare()
    with loop_conditions(cfg.realtime) as realtime:
        stream.n.realtime = realtime
        stream.play(control, on_tick, warn)
    return stream.finish(warn)
