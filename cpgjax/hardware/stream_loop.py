"""One stream run as named steps over its state, ``Stream``.

``streamer.run`` calls them in order: ``Stream(...)`` (checks, table, bus,
host CPG step), ``start`` (the handshake), ``prepare`` (CPG start point,
filters, health polling), ``play`` under ``stream_realtime.loop_conditions`` (the ticks, then
the rest ramp; a fault ramps on its own), ``finish`` (exit status, release,
telemetry). Each ``tick`` is: ``wake`` at the deadline, ``check_health``,
``steer`` (or begin the ramp), ``desired`` joint values, ``send`` (with
``--feedback``, then the present-position read: ``stream_feedback``), then
``record`` and ``motion_done`` / ``ramp_done``.
"""
from __future__ import annotations

import gc
import math
import time

import numpy as np

from cpgjax import cycle as cyc
from cpgjax.hardware import bus as buses
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import step as hstep
from cpgjax.hardware.stream_config import CATCHUP_BUDGET_S, LINE_POLL_S, WARN_AFTER_S, StreamConfig
from cpgjax.hardware.stream_feedback import Feedback
from cpgjax.hardware.stream_link import check_feedback, check_rate, poll_slots
from cpgjax.hardware.stream_port import Fault, PortDead, is_dry, pump, release, write
from cpgjax.hardware.stream_start import Stopped, handshake
from cpgjax.hardware.stream_stop import Stop, at_rest, ramp_to_rest, signal_code, sleep_until, slew, target_packet
from cpgjax.hardware.stream_telemetry import Counters, Result, Telemetry


def start_point(model) -> np.ndarray:
    """Where the CPG starts: the demo cycle at phase 0 (on the limit cycle)."""
    return np.asarray(cyc.sample(model.cycle, 1)[0], np.float32)


class Stream:
    """One run's state: the calibration's table and bus, the CPG and its speed/amplitude
    filters, the joint commands, the health query in flight, and the ``Counters``."""

    def __init__(self, model, cal: calib.Calibration, port, cfg: StreamConfig, stop: Stop, stepper=None,
                 clock=time.perf_counter):
        check_rate(cal, cfg.rate)
        if cfg.feedback:
            check_feedback(cal.kind, cfg.feedback_threshold)
        self.t = calib.table(cal)
        calib.check_model(cal, model.dim)
        self.bus = buses.make(cal)
        self.T = 1.0 / cfg.rate
        if stepper is None:
            stepper, backend = hstep.make(model.params, self.T, cfg.method, cfg.backend)
        else:
            backend = "custom"
        self.model, self.cal, self.port, self.cfg, self.stop = model, cal, port, cfg, stop
        self.stepper, self.clock = stepper, clock
        self.omega0 = np.float32(model.params.omega)
        self.scale0 = np.asarray(model.params.scale, np.float32)
        self.alpha = 1.0 - math.exp(-self.T / cfg.tau) if cfg.tau > 0 else 1.0
        self.n = Counters(backend, cfg.rate, cfg.feedback)
        self.ramp_at = None  # time.monotonic() of the first ramp packet
        self.q_cmd = self.t.rest.copy()
        self.reason, self.code, self.rested, self.released = None, 1, False, False
        self.port_ok = True

    # ------------------------------------------------------------ start and end

    def telemetry(self, samples: bool = True) -> Telemetry:
        stop = self.stop
        latency = (None if (self.ramp_at is None or stop.at is None or self.reason != stop.reason)
                   else max(0.0, self.ramp_at - stop.at))
        return self.n.telemetry(latency, samples)

    def _ended(self, reason: str, code: int, released: bool) -> Result:
        self.reason = reason
        return Result(reason, code, False, released, self.telemetry(), self.q_cmd)

    def start(self) -> Result | None:
        """The handshake (after a garbage collection, so none is due soon); the Result
        if the stream ends before it moves, else None."""
        gc.collect()
        try:
            present = handshake(self.port, self.bus, self.cal.reply_timeout, self.stop)
            if present is not None:
                # Start from where the servos are, so the first ticks do not jump.
                self.q_cmd = calib.clamp(self.t, calib.from_output(self.t, present))
        except PortDead as e:
            return self._ended(f"port failed during start: {e}", 1, False)
        except Fault as e:
            return self._ended(f"start failed: {e}", 1, release(self.port, self.bus))
        except Stopped:
            return self._ended(self.stop.reason, signal_code(self.stop.reason), release(self.port, self.bus))
        return None

    def prepare(self) -> None:
        """The loop's state: the CPG at its start point, the filters at the requested values, no query in flight."""
        cfg = self.cfg
        self.q = start_point(self.model)
        self.speed = float(cfg.speed)
        self.amp = float(cfg.amplitude)
        self.speed_target, self.amp_target = self.speed, self.amp
        self.collector = self.bus.collector()
        self.outstanding = None  # (request, deadline) of the health query in flight
        self.poll_every = poll_slots(cfg.rate, cfg.poll_period) if not is_dry(self.port) else 0
        self.next_poll = 0  # tick slot of the next health query
        self.garbled_in_a_row = 0  # health answers garbled on the line since the last good one
        self.read_skipped = 0  # slots the last tick's feedback read held the line through (``read_held``)
        # the present-position read of every tick (none in a dry run: nothing would answer)
        self.feedback = (Feedback(self.bus, self.cal, self.t, cfg, getattr(self.port, "baudrate", None))
                         if cfg.feedback and not is_dry(self.port) else None)
        self.half_duplex = self.bus.half_duplex
        self.n_run = None if cfg.duration is None else int(round(cfg.duration * cfg.rate))  # tick slots of wall time
        self.tol = cfg.rest_tolerance * np.abs(self.t.j_span)
        self.ramping = False
        self.warned = False
        self.t_stop = None  # clock() when the rest ramp began
        self.k = 0  # tick slot
        self.t0 = None  # deadline of tick slot 0

    def finish(self, warn) -> Result:
        """The exit status, the release (once the line is free) and the telemetry."""
        if self.stop.reason is not None and self.reason == self.stop.reason:
            self.code = signal_code(self.reason)
        if self.port_ok and self.free_line():
            self.released = release(self.port, self.bus)
        tel = self.telemetry()
        if warn is not None and not self.warned and tel.degraded:
            warn(tel.warning())
        return Result(self.reason, self.code, self.rested, self.released, tel, self.q_cmd)

    # ------------------------------------------------------------ the CPG

    def advance(self, n: int, for_tick: int = 0, budget: float | None = None):
        """Step the CPG up to n times (filters first), at most ``budget`` s of compute after the
        first step; returns (the last step's µs, steps done)."""
        clock = self.clock
        us = 0.0
        start = clock()
        done = 0
        for _ in range(n):
            if budget is not None and done and clock() - start > budget:
                break
            self.speed += (self.speed_target - self.speed) * self.alpha
            self.amp += (self.amp_target - self.amp) * self.alpha
            om, sc = np.float32(self.omega0 * self.speed), self.scale0 * np.float32(self.amp)
            c0 = clock()
            self.q = self.stepper(self.q, om, sc)
            us = (clock() - c0) * 1e6
            done += 1
        if not np.all(np.isfinite(self.q)):
            raise Fault(f"CPG state is not finite at tick {for_tick} (q = {np.array2string(np.asarray(self.q), precision=3)}); "
                        "it was not sent")
        return us, done

    # ------------------------------------------------------------ the health query

    def take_reply(self):
        """The answer to the outstanding health query if it is in (non-blocking), else None."""
        pump(self.port, self.collector)
        return self.collector.take(self.outstanding[0].reply)

    def wait_reply(self):
        """Wait for the outstanding health answer: None once its deadline passed. The half-duplex
        line is the servo's until then, so nothing else is written meanwhile."""
        while True:
            r = self.take_reply()
            if r is not None or self.clock() > self.outstanding[1]:
                return r
            time.sleep(LINE_POLL_S)

    def free_line(self) -> bool:
        """Before a write outside the tick (the fault ramp, the release): let a due health reply
        finish first. False if the port failed."""
        if self.outstanding is None or not self.half_duplex:
            return True
        try:
            self.wait_reply()
        except PortDead:
            return False
        self.outstanding = None
        return True

    def send_poll(self) -> None:
        req = self.bus.poll(self.n.polls)
        if self.feedback is not None:
            self.collector.clear()  # a read's answers that came past its deadline are not this query's
        write(self.port, req.data)
        self.n.polls += 1
        self.next_poll = self.k + self.poll_every
        self.outstanding = (req, self.clock() + self.cal.reply_timeout)

    # ------------------------------------------------------------ the ticks

    def play(self, control, on_tick, warn) -> None:
        """Tick from the first deadline to the end of the rest ramp. A fault, an exception or an
        interrupt ramps to rest on its own (``fault_ramp``); a dead port can only be abandoned."""
        try:
            self.advance(1, 0)
            self.t0 = self.clock() + self.T
            while not self.tick(control, on_tick, warn):
                pass
            self.n.ramp_s = self.clock() - self.t_stop
        except PortDead as e:
            self.port_ok = False
            self.reason, self.code = f"port failed: {e}; servos left to the device-side timeout", 1
            if self.t_stop is None and self.t0 is not None:
                self.n.motion_s = self.clock() - self.t0
        except (Fault, Exception, KeyboardInterrupt) as e:
            self.fault_ramp(e)

    def fault_ramp(self, e: BaseException) -> None:
        if isinstance(e, KeyboardInterrupt):
            self.reason, self.code = "interrupted", 130
        elif isinstance(e, Fault):
            self.reason, self.code = str(e), 1
        else:
            self.reason, self.code = f"{type(e).__name__}: {e}", 1
        r0 = self.clock()
        if self.t_stop is None and self.t0 is not None:
            self.n.motion_s = r0 - self.t0
        rested = (ramp_to_rest(self.port, self.bus, self.cal, self.t, self.q_cmd, self.cfg, self.stop, self.clock)
                  if self.free_line() else None)
        self.n.ramp_s = self.clock() - r0
        if rested is None:
            self.port_ok = False
            self.reason += "; port failed while ramping to rest"
            rested = False
        self.rested = rested

    def end_reason(self):
        if self.stop.reason is not None:
            return self.stop.reason, self.code
        if self.n_run is not None and self.k >= self.n_run:
            return "duration reached", 0
        return None, self.code

    def tick(self, control, on_tick, warn) -> bool:
        """One tick; True when the stream is done."""
        deadline = self.t0 + self.k * self.T
        cut = sleep_until(deadline, self.cfg.spin, self.clock, self.urgent if self.ramping else self.requested)
        now = self.clock()
        if cut and self.ramping:
            return True  # a second stop request: the ramp is skipped
        late = now - deadline
        missed = self.wake(late)
        if not self.ramping:
            self.reason, self.code = self.end_reason()  # what may end the run
        # The health answer: checked while moving; on a half-duplex bus also waited for
        # (the line is the servo's until it is in: a target written now would collide with it).
        if self.outstanding is not None and (self.half_duplex or (not self.ramping and self.reason is None)):
            now, missed = self.check_health(now, deadline, missed)
        # Command time since the last packet's slot: the slew bound's time step.
        # (Negative lateness: a stop request woke this tick before its slot.)
        dt_cmd = self.T * (1 + missed + self.read_skipped) if late >= 0 else self.T + late
        if not self.ramping:
            self.steer(now, control)
        w0, w1, read_s = self.send(self.desired(missed), dt_cmd)
        held = 0
        if not self.ramping:
            held = self.read_held(w1 - deadline, missed) if read_s else 0
            # The next tick's state is computed now, off the deadline's critical path.
            c_us, _ = self.advance(1, self.n.ticks + 1)
            if self.n.ticks >= self.cfg.warmup_ticks:
                self.n.record(late, c_us, w0, w1, now, read_s)
        if on_tick is not None:
            on_tick(self.k, self.q_cmd)
        self.n.ticks += 1
        if cut:
            self.t0 += late  # woken before its slot by a stop request: the ramp's slots count from now
        self.k += 1 + held
        self.read_skipped = held
        return self.ramp_done(now) if self.ramping else self.motion_done(now, warn)

    def requested(self) -> bool:
        return self.stop.reason is not None

    def urgent(self) -> bool:
        return self.stop.urgent

    def wake(self, late: float) -> int:
        """Skip the tick slots a late wake-up missed (overruns while moving); how many."""
        missed = int(late // self.T) if late >= self.T else 0
        if missed:
            self.k += missed
            if not self.ramping:
                self.n.overruns += missed
        return missed

    def check_health(self, now: float, deadline: float, missed: int):
        """Take (half duplex: wait for) the health answer and check it; a bad answer or
        none in time is a Fault while moving. Returns (now, missed) after any wait."""
        r = self.take_reply()
        if r is None and self.half_duplex:
            r = self.wait_reply()
            now, missed = self.line_waited(now, deadline, missed)
        if r is not None:
            req = self.outstanding[0]
            self.outstanding = None
            self.n.replies += 1
            verdict = self.bus.check(req, r)
            self.n.garbled += isinstance(verdict, buses.Garbled)  # the line's fault: a stop only when it repeats
            fault, self.garbled_in_a_row = buses.health_fault(verdict, self.garbled_in_a_row)
            if fault and not self.ramping and self.reason is None:
                raise Fault(fault)
        elif now > self.outstanding[1]:
            what = self.outstanding[0].what
            self.outstanding = None
            if not self.ramping and self.reason is None:
                raise Fault(f"serial timeout: no answer to {what} within {self.cal.reply_timeout:g} s")
        return now, missed

    def read_held(self, since_deadline: float, missed: int) -> int:
        """Tick slots a feedback read's answers held the line through (``line_skips``: skipped
        after this tick, the CPG still runs them)."""
        held = max(0, int(since_deadline // self.T) - missed)
        self.n.line_skips += held
        self.catch_up(held)
        return held

    def line_waited(self, now: float, deadline: float, missed: int):
        """Count a wait for the half-duplex line and the slots it outlasted; returns (now, missed)."""
        self.n.line_waits += 1
        after = self.clock()
        self.n.waits.append((after - max(now, deadline)) * 1e6)
        # slots whose deadline also passed while the line was held: skipped (the CPG still runs them)
        held = int((after - deadline) // self.T) - missed if after - deadline >= self.T else 0
        if held > 0:
            self.k += held
            missed += held
            if not self.ramping:
                self.n.line_skips += held
        if not self.ramping and self.reason is None:
            self.reason, self.code = self.end_reason()  # a stop may have come, or the end, during the wait
        return after, missed

    def steer(self, now: float, control) -> None:
        """While moving: begin the rest ramp if the run ends, else take the online speed/amplitude changes."""
        if self.reason is not None:
            self.ramping = True
            self.t_stop = now
            self.n.motion_s = now - self.t0
        elif control is not None:
            for name, value in control():
                if name == "speed":
                    self.speed_target = float(value)
                elif name == "amplitude":
                    self.amp_target = float(value)

    def desired(self, missed: int):
        """The joint values this tick aims at: the CPG's (after catching up on missed slots) or rest."""
        if self.ramping:
            return self.t.rest
        self.catch_up(missed)
        return self.q[self.t.joint].astype(np.float64)

    def catch_up(self, missed: int) -> None:
        """Skipped slots still pass for the CPG (wall-clock time), up to the compute cap."""
        if missed:
            _, done = self.advance(missed, self.n.ticks, CATCHUP_BUDGET_S)
            self.n.lag_steps += missed - done

    def send(self, desired, dt_cmd: float):
        """Clamp, slew-limit and write the targets, then while moving the feedback read (the CPG state
        it gives replaces ``q``) and a due health query; returns the writes' (start, end) and the read's seconds."""
        t = self.t
        self.q_cmd = slew(self.q_cmd, calib.clamp(t, desired), t.max_speed * dt_cmd)
        pkt = target_packet(self.bus, self.cal, t, self.q_cmd)
        w0 = self.clock()
        write(self.port, pkt)
        self.n.packets += 1
        self.n.nbytes += len(pkt)
        read_s, line_ok = 0.0, True
        if self.feedback is not None and not self.ramping:
            self.q, read_s = self.feedback.tick(self.port, self.collector, self.clock, self.q, self.q_cmd, self.n, w0)
            line_ok = self.feedback.ok  # after a failed read the health query waits for the next tick
        if self.poll_every and not self.ramping and self.outstanding is None and self.k >= self.next_poll and line_ok:
            self.send_poll()
        w1 = self.clock()
        if self.ramping and self.ramp_at is None:
            self.ramp_at = time.monotonic()
        return w0, w1, read_s

    def ramp_done(self, now: float) -> bool:
        if at_rest(self.t, self.q_cmd, self.tol):
            self.rested = True
            return True
        return bool(self.stop.urgent or now - self.t_stop > self.cfg.max_ramp)

    def motion_done(self, now: float, warn) -> bool:
        """Count a motion tick; once past ``WARN_AFTER_S``, warn (once) if the host cannot hold the rate."""
        self.n.motion_ticks += 1
        if warn is not None and not self.warned and now - self.t0 >= WARN_AFTER_S:
            self.n.motion_s = now - self.t0
            so_far = self.telemetry(samples=False)
            if so_far.degraded:
                self.warned = True
                warn(so_far.warning())
        return False
