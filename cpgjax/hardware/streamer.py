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

Telemetry per tick: lateness (wake time - deadline), CPG compute, write time;
per run: achieved rate, overrun fraction, CPG lag, motion and ramp wall time,
stop latency (request to first ramp packet), health queries and answers, line
waits and skips (and each wait's length). ``summary()`` is strict JSON:
undefined values (percentiles of no samples) are None.
"""
from __future__ import annotations

import gc
import math
import os
import time
from array import array
from typing import Callable, NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax.errors import InputError
from cpgjax.hardware import bus as buses
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import step as hstep

PORT_ERRORS = (OSError,)
try:  # pyserial raises its own types (SerialException subclasses IOError = OSError, SerialTimeoutException too)
    import serial

    PORT_ERRORS = (OSError, serial.SerialException)
except ImportError:  # pragma: no cover
    pass


# Highest --rate accepted. Servos cannot use more: hobby servos take one pulse
# every 3-20 ms (the Maestro's pulse period), DYNAMIXEL X servos run their
# position loop at about 1 kHz; and 0.5 ms is about the shortest tick a Python
# loop on a stock (non-PREEMPT_RT) kernel keeps, its per-tick work being tens
# of µs and its wake-up jitter up to ~100 µs. Above it, ticks would be skipped
# anyway, so it is refused rather than degraded.
MAX_RATE = 2000.0
# Longest sleep between two looks at the stop request (and the CPG catch-up's
# compute cap per tick): a signal takes effect within about this plus one tick.
STOP_CHECK_S = 0.005
CATCHUP_BUDGET_S = 0.005
# Degraded: over this fraction of the tick slots skipped, or the CPG this
# fraction of the motion time behind the wall clock. The warning waits for
# WARN_AFTER_S of motion (a start-up stall is not a rate the host cannot hold).
DEGRADED_SKIPPED = 0.10
DEGRADED_LAG = 0.01
WARN_AFTER_S = 1.0
# DYNAMIXEL X default Return Delay Time (address 9 = 250 -> 500 µs): the servo
# waits this long before answering, with the half-duplex line held.
DXL_RETURN_DELAY_S = 500e-6
# While a tick waits for a health reply on the half-duplex line, the port is read this often.
LINE_POLL_S = 0.0002
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


class StreamConfig(NamedTuple):
    rate: float = 100.0  # Hz
    duration: float | None = None  # s of wall time in motion, None = until stopped
    speed: float = 1.0  # initial speed factor (omega multiplier)
    amplitude: float = 1.0  # initial amplitude factor (scale multiplier)
    tau: float = 0.5  # s, time constant of the speed/amplitude filter
    method: str = "euler"  # CPG integration: "euler" (seed eq. 8) or "rk4"
    backend: str = "auto"  # host step: "auto", "numpy" or "jax"
    poll_period: float = 0.1  # s between health queries (0 = never)
    spin: float = 0.0003  # s busy-waited before each deadline (sleep granularity)
    rest_tolerance: float = 1e-3  # fraction of each joint range counted as "at rest"
    max_ramp: float = 10.0  # s of wall time: the rest ramp gives up after this
    warmup_ticks: int = 0  # ticks whose telemetry is not recorded (caches, first writes)
    realtime: int = 0  # SCHED_FIFO priority for the loop (1..99; 0 = normal scheduling)


class Stop:
    """Shared stop request: set by signal handlers or another thread."""

    def __init__(self):
        self.reason: str | None = None
        self.urgent = False  # a second request: skip the rest ramp
        self.at: float | None = None  # time.monotonic() of the first request

    def request(self, reason: str):
        if self.reason is not None:
            self.urgent = True
        else:
            self.at = time.monotonic()
            self.reason = reason


def _pct(a, p):
    return float(np.percentile(a, p)) if len(a) else None


class Telemetry(NamedTuple):
    ticks: int  # packets sent, motion and ramp
    overruns: int  # tick slots skipped while moving (late wake-ups)
    packets: int  # target packets written
    bytes: int
    lateness_us: np.ndarray  # per recorded tick: wake time - deadline
    compute_us: np.ndarray  # the CPG step call
    write_us: np.ndarray  # port writes of the tick
    work_us: np.ndarray  # wake to last write: everything the tick does
    backend: str
    realtime: bool = False  # the loop ran under SCHED_FIFO
    rate: float | None = None  # requested ticks per second
    motion_ticks: int = 0  # ticks sent before the stop (the others are the ramp)
    motion_s: float = 0.0  # wall time from the first tick's deadline to the stop
    ramp_s: float = 0.0  # wall time of the rest ramp
    cpg_lag_s: float = 0.0  # CPG time dropped by the catch-up cap (behind the wall clock)
    stop_latency_s: float | None = None  # stop request (signal handler) to the first ramp packet
    polls: int = 0  # health queries sent
    replies: int = 0  # health answers received and checked
    line_waits: int = 0  # ticks whose target waited for a health reply on the half-duplex line (sent once it was in)
    line_skips: int = 0  # tick slots with no target because a health reply held the line through them
    line_wait_us: np.ndarray | None = None  # per waiting tick: its deadline (or wake-up) to the reply being in

    @property
    def slots(self) -> int:
        """Tick slots of the motion: sent, skipped by a late host (overruns) or held by the line (line_skips)."""
        return self.motion_ticks + self.overruns + self.line_skips

    @property
    def overrun_fraction(self) -> float | None:
        return self.overruns / self.slots if self.slots else None

    @property
    def achieved_rate(self) -> float | None:
        """Motion ticks per second of motion; None for less than one tick period of motion."""
        if self.motion_s <= 0 or (self.rate and self.motion_s < 1.0 / self.rate):
            return None
        return self.motion_ticks / self.motion_s

    @property
    def degraded(self) -> bool:
        f = self.overrun_fraction
        return bool((f is not None and f > DEGRADED_SKIPPED) or (self.motion_s > 0 and self.cpg_lag_s > DEGRADED_LAG * self.motion_s))

    def warning(self) -> str:
        """One line on what a degraded run did (see ``degraded``)."""
        f, a = self.overrun_fraction or 0.0, self.achieved_rate
        msg = (f"the host cannot hold {self.rate:g} Hz: {f:.0%} of the tick slots were skipped"
               + (f" (about {a:.0f} Hz reached the servos)" if a is not None else ""))
        if self.cpg_lag_s > 0:
            msg += f"; the CPG fell {self.cpg_lag_s:.3g} s behind the wall clock"
        return msg + "; lower --rate (or try --backend numpy, --realtime)"

    def summary(self) -> dict:
        """Strict-JSON-safe summary: no NaN or infinity (None where undefined)."""
        def pcts(a):
            return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": _pct(a, 100)}

        f, a = self.overrun_fraction, self.achieved_rate
        return {
            "ticks": self.ticks, "overruns": self.overruns, "packets": self.packets, "bytes": self.bytes,
            "backend": self.backend, "realtime": self.realtime,
            "rate_hz": self.rate, "motion_ticks": self.motion_ticks, "motion_s": round(self.motion_s, 6),
            "achieved_hz": None if a is None else round(a, 3), "overrun_fraction": None if f is None else round(f, 6),
            "cpg_lag_s": round(self.cpg_lag_s, 6), "degraded": self.degraded, "ramp_s": round(self.ramp_s, 6),
            "stop_latency_ms": None if self.stop_latency_s is None else round(self.stop_latency_s * 1e3, 3),
            "lateness_us": pcts(self.lateness_us), "compute_us": pcts(self.compute_us),
            "write_us": pcts(self.write_us), "work_us": pcts(self.work_us),
            "polls": self.polls, "replies": self.replies, "line_waits": self.line_waits, "line_skips": self.line_skips,
            "line_wait_us": pcts(self.line_wait_us if self.line_wait_us is not None else np.zeros(0)),
        }


class Result(NamedTuple):
    reason: str  # why it stopped, one line
    code: int  # process exit status: 0 done, 1 fault, 130 SIGINT, 143 SIGTERM
    rested: bool  # the commands reached the rest pose
    released: bool  # the release packets were written
    telemetry: Telemetry
    final: np.ndarray  # last commanded joint values [N]


class DryPort:
    """A port with no device: writes are counted and, with ``log``, written as
    one line per packet ("<seconds> <hex>"); nothing ever answers."""

    dry = True

    def __init__(self, log=None):
        self.log = log
        self.bytes = 0
        self.writes = 0
        self._t0 = time.perf_counter()
        self.in_waiting = 0

    def write(self, data: bytes):
        self.bytes += len(data)
        self.writes += 1
        if self.log is not None:
            self.log.write(f"{time.perf_counter() - self._t0:.6f} {data.hex()}\n")
        return len(data)

    def read(self, n=1):
        return b""

    def flush(self):
        if self.log is not None:
            self.log.flush()

    def reset_input_buffer(self):
        pass

    def close(self):
        self.flush()


class PortDead(Exception):
    pass


class Fault(Exception):
    """Stop now: the message says why (timeout, device error, bad CPG state)."""


def _pump(port, collector) -> bool:
    """Feed whatever the port has to ``collector`` (non-blocking); whether anything came. A read error is PortDead."""
    try:
        chunk = _read_available(port)
    except PORT_ERRORS as e:
        raise PortDead(f"read failed ({e})") from None
    if chunk:
        collector.feed(chunk)
    return bool(chunk)


def _read_available(port) -> bytes:
    n = port.in_waiting
    return port.read(n) if n else b""


class _Stopped(Exception):
    """A stop was requested before the stream started moving."""


def transact(port, req: buses.Request, collector, timeout: float, stop: Stop | None = None):
    """Write ``req`` and wait up to ``timeout`` for its answer (None if none is expected or in a dry run)."""
    try:
        port.write(req.data)
    except PORT_ERRORS as e:
        raise PortDead(f"write failed ({e})") from None
    if req.reply is None or getattr(port, "dry", False):
        return None
    end = time.perf_counter() + timeout
    while True:
        r = collector.take(req.reply)
        if r is not None:
            return r
        if stop is not None and stop.reason is not None:
            raise _Stopped()
        if time.perf_counter() > end:
            raise Fault(f"no answer to {req.what} within {timeout:g} s")
        if not _pump(port, collector):
            time.sleep(0.0005)


def handshake(port, bus: buses.Bus, timeout: float, stop: Stop | None = None):
    """Run the bus's start sequence; returns the present outputs or None.
    A stop request cuts it short (``_Stopped``) between and during requests."""
    collector = bus.collector()
    gen = bus.start()
    reply = None
    try:
        while True:
            req = gen.send(reply)
            if stop is not None and stop.reason is not None:
                raise _Stopped()
            reply = transact(port, req, collector, timeout, stop)
    except StopIteration as e:
        return e.value
    except buses.DeviceFault as e:
        raise Fault(str(e)) from None


def sleep_until(deadline: float, spin: float, clock=time.perf_counter, interrupt: Callable[[], bool] | None = None,
                slice_s: float = STOP_CHECK_S) -> bool:
    """Sleep, then busy-wait the last ``spin`` seconds, until ``deadline``.

    With ``interrupt``, no sleep is longer than ``slice_s`` and ``interrupt()``
    is asked before each: it returns True at once when it says so (else False
    at the deadline).
    """
    while True:
        if interrupt is not None and interrupt():
            return True
        remaining = deadline - clock()
        if remaining <= spin:
            break
        time.sleep(min(remaining - spin, slice_s) if interrupt is not None else remaining - spin)
    while clock() < deadline:
        pass
    return False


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


def start_point(model) -> np.ndarray:
    """Where the CPG starts: the demo cycle at phase 0 (on the limit cycle)."""
    return np.asarray(cyc.sample(model.cycle, 1)[0], np.float32)


def run(model, cal: calib.Calibration, port, cfg: StreamConfig, *, stop: Stop | None = None,
        control: Callable[[], list] | None = None, stepper=None, on_tick: Callable | None = None,
        clock=time.perf_counter, warn: Callable[[str], None] | None = None) -> Result:
    """Stream ``model`` to the servos of ``cal`` through ``port`` (see module docstring).

    ``control()`` returns pending online changes, a list of ("speed"|"amplitude", value).
    ``stepper`` overrides the host CPG step (tests); ``on_tick(k, q_cmd)`` observes each tick
    (k: the tick slot, which skips the slots of late ticks). ``warn(line)`` is called once if
    the host cannot hold the rate. A rate above ``MAX_RATE`` raises InputError before anything is sent.
    """
    stop = stop or Stop()
    check_rate(cal, cfg.rate)
    t = calib.table(cal)
    calib.check_model(cal, model.dim)
    bus = buses.make(cal)
    T = 1.0 / cfg.rate
    if stepper is None:
        stepper, backend = hstep.make(model.params, T, cfg.method, cfg.backend)
    else:
        backend = "custom"
    omega0 = np.float32(model.params.omega)
    scale0 = np.asarray(model.params.scale, np.float32)
    alpha = 1.0 - math.exp(-T / cfg.tau) if cfg.tau > 0 else 1.0
    dry = getattr(port, "dry", False)

    lat, comp, wr, work, waits = array("d"), array("d"), array("d"), array("d"), array("d")
    ticks = overruns = packets = nbytes = 0
    polls = replies = line_waits = line_skips = 0
    motion_ticks = 0
    lag_steps = 0
    motion_s = ramp_s = 0.0
    ramp_at = None  # time.monotonic() of the first ramp packet
    q_cmd = t.rest.copy()
    reason, code, rested, released = None, 1, False, False
    port_ok = True

    def telemetry(samples=True):
        # samples=False: no views of the sample arrays (a view would stop the loop appending to them)
        lag = lag_steps * T
        arrays = (np.frombuffer(a) for a in (lat, comp, wr, work)) if samples else (np.zeros(0),) * 4
        return Telemetry(ticks, overruns, packets, nbytes, *arrays, backend,
                         prev_sched is not None, float(cfg.rate), motion_ticks, motion_s, ramp_s, lag,
                         None if (ramp_at is None or stop.at is None or reason != stop.reason) else max(0.0, ramp_at - stop.at),
                         polls, replies, line_waits, line_skips, np.frombuffer(waits) if samples else np.zeros(0))

    prev_sched = None
    gc.collect()
    try:
        present = handshake(port, bus, cal.reply_timeout, stop)
        if present is not None:
            # Start from where the servos are, so the first ticks do not jump.
            q_cmd = calib.clamp(t, calib.from_output(t, present))
    except PortDead as e:
        reason = f"port failed during start: {e}"
        return Result(reason, 1, False, False, telemetry(), q_cmd)
    except Fault as e:
        reason = f"start failed: {e}"
        return Result(reason, 1, False, _release(port, bus), telemetry(), q_cmd)
    except _Stopped:
        reason = stop.reason
        return Result(reason, _signal_code(reason), False, _release(port, bus), telemetry(), q_cmd)

    q = start_point(model)
    speed = float(cfg.speed)
    amp = float(cfg.amplitude)
    speed_target, amp_target = speed, amp
    collector = bus.collector()
    outstanding = None  # (request, deadline) of the health query in flight
    poll_every = poll_slots(cfg.rate, cfg.poll_period) if not dry else 0
    next_poll = 0  # tick slot of the next health query
    half_duplex = bus.half_duplex
    n_run = None if cfg.duration is None else int(round(cfg.duration * cfg.rate))  # tick slots of wall time
    tol = cfg.rest_tolerance * np.abs(t.j_span)
    ramping = False
    warned = False
    t_stop = None

    def requested():
        return stop.reason is not None

    def urgent():
        return stop.urgent

    def take_reply():
        """The answer to the outstanding health query if it is in (non-blocking), else None."""
        _pump(port, collector)
        return collector.take(outstanding[0].reply)

    def wait_reply():
        """Wait for the outstanding health answer: None once its deadline passed. The half-duplex
        line is the servo's until then, so nothing else is written meanwhile."""
        while True:
            r = take_reply()
            if r is not None or clock() > outstanding[1]:
                return r
            time.sleep(LINE_POLL_S)

    def free_line() -> bool:
        """Before a write outside the tick (the fault ramp, the release): let a due health reply
        finish first. False if the port failed."""
        nonlocal outstanding
        if outstanding is None or not half_duplex:
            return True
        try:
            wait_reply()
        except PortDead:
            return False
        outstanding = None
        return True

    def end_reason():
        if stop.reason is not None:
            return stop.reason, code
        if n_run is not None and k >= n_run:
            return "duration reached", 0
        return None, code

    gc_was = gc.isenabled()
    gc.disable()  # a collection pause in the loop is lateness; the loop allocates little
    np_err = np.seterr(all="ignore")  # an overflowing CPG is caught (not finite -> Fault), not warned about
    prev_sched = _enter_realtime(cfg.realtime)

    def advance(n, for_tick=0, budget=None):
        """Step the CPG up to n times (filters first), at most ``budget`` s of compute after the
        first step; returns (the last step's µs, steps done)."""
        nonlocal q, speed, amp
        us = 0.0
        start = clock()
        done = 0
        for _ in range(n):
            if budget is not None and done and clock() - start > budget:
                break
            speed += (speed_target - speed) * alpha
            amp += (amp_target - amp) * alpha
            om, sc = np.float32(omega0 * speed), scale0 * np.float32(amp)
            c0 = clock()
            q = stepper(q, om, sc)
            us = (clock() - c0) * 1e6
            done += 1
        if not np.all(np.isfinite(q)):
            raise Fault(f"CPG state is not finite at tick {for_tick} (q = {np.array2string(np.asarray(q), precision=3)}); "
                        "it was not sent")
        return us, done

    k = 0
    t0 = None
    try:
        advance(1, 0)
        t0 = clock() + T
        while True:
            deadline = t0 + k * T
            cut = sleep_until(deadline, cfg.spin, clock, urgent if ramping else requested)
            now = clock()
            if cut and ramping:
                break  # a second stop request: the ramp is skipped
            late = now - deadline
            missed = int(late // T) if late >= T else 0
            if missed:
                k += missed
                if not ramping:
                    overruns += missed

            if not ramping:
                reason, code = end_reason()  # what may end the run
            # --- the health answer: checked while moving; on a half-duplex bus also waited for
            # (the line is the servo's until it is in: a target written now would collide with it)
            if outstanding is not None and (half_duplex or (not ramping and reason is None)):
                r = take_reply()
                if r is None and half_duplex:
                    r = wait_reply()
                    line_waits += 1
                    after = clock()
                    waits.append((after - max(now, deadline)) * 1e6)
                    # slots whose deadline also passed while the line was held: skipped (the CPG still runs them)
                    held = int((after - deadline) // T) - missed if after - deadline >= T else 0
                    if held > 0:
                        k += held
                        missed += held
                        if not ramping:
                            line_skips += held
                    now = after
                    if not ramping and reason is None:
                        reason, code = end_reason()  # a stop may have come, or the end, during the wait
                if r is not None:
                    req = outstanding[0]
                    outstanding = None
                    replies += 1
                    fault = bus.check(req, r)
                    if fault and not ramping and reason is None:
                        raise Fault(fault)
                elif now > outstanding[1]:
                    what = outstanding[0].what
                    outstanding = None
                    if not ramping and reason is None:
                        raise Fault(f"serial timeout: no answer to {what} within {cal.reply_timeout:g} s")
            # Command time since the last packet's slot: the slew bound's time step.
            # (Negative lateness: a stop request woke this tick before its slot.)
            dt_cmd = T * (1 + missed) if late >= 0 else T + late

            if not ramping:
                if reason is not None:
                    ramping = True
                    t_stop = now
                    motion_s = now - t0
                if control is not None and not ramping:
                    for name, value in control():
                        if name == "speed":
                            speed_target = float(value)
                        elif name == "amplitude":
                            amp_target = float(value)

            if not ramping:
                if missed:
                    # The skipped slots still pass for the CPG (wall-clock time), up to the compute cap.
                    _, done = advance(missed, ticks, CATCHUP_BUDGET_S)
                    lag_steps += missed - done
                desired = q[t.joint].astype(np.float64)
            else:
                desired = t.rest

            desired = calib.clamp(t, desired)
            dmax = t.max_speed * dt_cmd
            q_cmd = q_cmd + np.clip(desired - q_cmd, -dmax, dmax)
            units = calib.device_units(cal, calib.to_output(t, q_cmd))
            pkt = bus.targets(units)
            w0 = clock()
            try:
                port.write(pkt)
                if poll_every and not ramping and outstanding is None and k >= next_poll:
                    req = bus.poll(polls)
                    port.write(req.data)
                    polls += 1
                    next_poll = k + poll_every
                    outstanding = (req, clock() + cal.reply_timeout)
            except PORT_ERRORS as e:
                raise PortDead(f"write failed ({e})") from None
            w1 = clock()
            if ramping and ramp_at is None:
                ramp_at = time.monotonic()
            packets += 1
            nbytes += len(pkt)
            if not ramping:
                # The next tick's state is computed now, off the deadline's critical path.
                c_us, _ = advance(1, ticks + 1)
                if ticks >= cfg.warmup_ticks:
                    lat.append(late * 1e6)
                    comp.append(c_us)
                    wr.append((w1 - w0) * 1e6)
                    work.append((w1 - now) * 1e6)
            if on_tick is not None:
                on_tick(k, q_cmd)
            ticks += 1
            if cut:
                t0 += late  # woken before its slot by a stop request: the ramp's slots count from now
            k += 1
            if ramping:
                if np.all(np.abs(q_cmd - t.rest) <= tol):
                    rested = True
                    break
                if stop.urgent or now - t_stop > cfg.max_ramp:
                    break
            else:
                motion_ticks += 1
                if warn is not None and not warned and now - t0 >= WARN_AFTER_S:
                    motion_s = now - t0
                    so_far = telemetry(samples=False)
                    if so_far.degraded:
                        warned = True
                        warn(so_far.warning())
        ramp_s = clock() - t_stop
    except PortDead as e:
        port_ok = False
        reason, code = f"port failed: {e}; servos left to the device-side timeout", 1
        if t_stop is None and t0 is not None:
            motion_s = clock() - t0
    except (Fault, Exception, KeyboardInterrupt) as e:
        if isinstance(e, KeyboardInterrupt):
            reason, code = "interrupted", 130
        elif isinstance(e, Fault):
            reason, code = str(e), 1
        else:
            reason, code = f"{type(e).__name__}: {e}", 1
        r0 = clock()
        if t_stop is None and t0 is not None:
            motion_s = r0 - t0
        rested = _ramp(port, bus, cal, t, q_cmd, cfg, stop, clock) if free_line() else None
        ramp_s = clock() - r0
        if rested is None:
            port_ok = False
            reason += "; port failed while ramping to rest"
            rested = False
    finally:
        if gc_was:
            gc.enable()
        np.seterr(**np_err)
        _leave_realtime(prev_sched)
    if stop.reason is not None and reason == stop.reason:
        code = _signal_code(reason)
    if port_ok and free_line():
        released = _release(port, bus)
    tel = telemetry()
    if warn is not None and not warned and tel.degraded:
        warn(tel.warning())
    return Result(reason, code, rested, released, tel, q_cmd)


def _enter_realtime(priority: int):
    """SCHED_FIFO for this thread, so a busy machine cannot delay the wake-ups
    (needs CAP_SYS_NICE). Returns the policy to restore, or None if not entered."""
    if not priority or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        prev = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return prev
    except (OSError, PermissionError):
        return None


def _leave_realtime(prev) -> None:
    if prev is not None:
        try:
            os.sched_setscheduler(0, prev[0], prev[1])
        except OSError:
            pass


def _signal_code(reason: str) -> int:
    """Exit status of a requested stop: the shell's 128 + signal number, 0 for a plain request."""
    return {"SIGINT": 130, "SIGTERM": 143}.get(reason, 0)


def _ramp(port, bus, cal, t, q_cmd, cfg, stop, clock):
    """Slew-limited ramp to rest after a fault, on the wall clock (late ticks take the
    steps of the slots they missed) and for at most ``cfg.max_ramp`` s; True at rest,
    False if cut short, None if the port failed."""
    if stop.urgent:
        return False
    T = 1.0 / cfg.rate
    tol = cfg.rest_tolerance * np.abs(t.j_span)
    start = clock()
    t0 = start + T
    k = 0
    while True:
        deadline = t0 + k * T
        if sleep_until(deadline, cfg.spin, clock, lambda: stop.urgent):
            return False
        now = clock()
        late = now - deadline
        missed = int(late // T) if late >= T else 0
        k += missed
        dmax = t.max_speed * T * (1 + missed)
        q_cmd = q_cmd + np.clip(t.rest - q_cmd, -dmax, dmax)
        try:
            port.write(bus.targets(calib.device_units(cal, calib.to_output(t, q_cmd))))
        except PORT_ERRORS:
            return None
        if np.all(np.abs(q_cmd - t.rest) <= tol):
            return True
        if stop.urgent or now - start > cfg.max_ramp:
            return False
        k += 1


def _release(port, bus) -> bool:
    try:
        for pkt in bus.release():
            port.write(pkt)
        port.flush()
        return True
    except PORT_ERRORS:
        return False
