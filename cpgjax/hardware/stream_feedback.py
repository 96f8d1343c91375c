"""``--feedback``: every tick reads where the servos are and closes the loop on the CPG.

After its target packet a tick sends one Sync Read of Present Position
(DYNAMIXEL) and waits for the answers, one status packet per servo: the
half-duplex line is theirs until they are in, so nothing else is written
meanwhile. The positions go back to joint units through the calibration
(``calibration.from_output``, the inverse of the command's map), then:

- if any servo is over ``threshold`` times its joint's calibrated range
  (``joint_range``) off its command, the CPG state's joints all become the
  measured ones (two servos on one joint: their mean), and the CPG steps on
  from where the limb is. "Off its command" is the distance to the span
  between the last packet's command and this one's: a servo on its way from
  the one to the other (the read comes right after the new goal, or a late
  tick sent a longer step) is following, not held. A limb a hand holds stays
  put, so each time the CPG has moved a threshold away it is put back: it
  waits on its basin, pressing on the hand by at most the threshold plus two
  slew-limited steps (the last packet's and this one's). Let go, the limb
  springs to its command, that far at most, and the CPG runs on from where
  it waited: no jump;
- else the CPG steps on from its own state: the read only feeds the telemetry.

A read whose answers are not all in by its deadline (their line time plus
``FEEDBACK_SLACK_S`` after the tick's first write) or are corrupt is counted
and the tick goes on with the CPG's own state; it sends no health query
(``ok`` is False): answers it gave up on may still be on the line, and a
query lost in them would be a serial timeout. No good read for the
calibration's ``reply_timeout`` (and at least ``FEEDBACK_MIN_FAILS`` failed
in a row) is a ``Fault``: the same stop as a serial timeout.
"""
from __future__ import annotations

import time

import numpy as np

from cpgjax.hardware import calibration as calib
from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware.stream_config import LINE_POLL_S, StreamConfig
from cpgjax.hardware.stream_link import line_times, tick_line_s
from cpgjax.hardware.stream_port import Fault, pump, write

# Past the answers' line time, how long a read still waits for them. The
# line is the servos' until their answers are in: a host that gave up on
# answers still coming would write into them (a collision), so the wait is
# generous: a USB adapter's latency (up to 16 ms, an FTDI adapter's default
# latency timer) and a late wake-up of the host fit in it. It costs time
# only when an answer is really missing (a corrupt one still arrives whole).
FEEDBACK_SLACK_S = 0.020
FEEDBACK_MIN_FAILS = 3


class Feedback:
    """The present-position read of each tick, its counts (on the stream's ``Counters``) and its effect on the CPG."""

    def __init__(self, bus, cal: calib.Calibration, t: calib.Table, cfg: StreamConfig, baud: float | None):
        self.bus, self.t = bus, t
        self.ids = tuple(s.channel for s in cal.servos)
        self.span = np.abs(t.j_span)
        self.threshold = cfg.feedback_threshold * self.span
        self.joints = np.unique(t.joint)  # the CPG joints servos play; two servos on one joint give their mean
        self.per_joint = np.bincount(t.joint)[self.joints]
        # Without a known baud (a port that does not say), a read may take the whole tick.
        line = tick_line_s(line_times(cal, baud), True) if baud else 1.0 / cfg.rate
        self.wait_s = line + FEEDBACK_SLACK_S
        self.reply_timeout = cal.reply_timeout
        self.in_a_row = 0
        self.good_at: float | None = None  # clock() of the last good read (or of the first read)
        self.last_cmd = None  # the command of the tick before
        self.ok = True  # the last read was good (else the line may still carry its answers)

    def tick(self, port, collector, clock, q, q_cmd, n, since: float):
        """This tick's read, its target packet written at ``since``: (the CPG state to step on from, the read's seconds)."""
        r0 = clock()
        if self.good_at is None:
            self.good_at = r0
        before, self.last_cmd = (q_cmd if self.last_cmd is None else self.last_cmd), q_cmd
        req = self.bus.sense()
        collector.clear()  # answers to an earlier read that came too late: not this one's
        write(port, req.data)
        replies = self._wait(port, collector, clock, since + self.wait_s)
        now = clock()
        try:
            measured = calib.from_output(self.t, self.bus.sensed(replies))
        except dxl.BadReply as e:
            late = f" within {self.wait_s * 1e3:.1f} ms" if str(e).startswith("no answer") else ""
            self.ok = False
            self._failed(f"{e}{late}", now, n)
            return q, now - r0
        self.ok = True
        self.in_a_row = 0
        self.good_at = now
        n.fb_ok += 1
        return self.apply(q, before, q_cmd, measured, n), now - r0

    def _wait(self, port, collector, clock, deadline: float) -> list:
        """The answers once one per servo is in, else (past ``deadline``) those that came."""
        while True:
            pump(port, collector)
            got = collector.take_all(self.ids)
            if got is not None:
                return got
            if clock() > deadline:
                return collector.clear()
            time.sleep(LINE_POLL_S)

    def apply(self, q, before, q_cmd, measured, n):
        """The CPG state after a good read: the measured joints if any is a threshold off its command
        (the span from ``before``, the last tick's, to ``q_cmd``), else ``q``."""
        dev = np.maximum(np.maximum(np.minimum(before, q_cmd) - measured, measured - np.maximum(before, q_cmd)), 0.0)
        n.fb_max_dev = max(n.fb_max_dev or 0.0, float(np.max(dev / self.span)))
        if not np.any(dev > self.threshold):
            return q
        n.fb_held += 1
        q = np.array(q, np.float32)  # the step's output may be a read-only view
        q[self.joints] = np.bincount(self.t.joint, weights=measured)[self.joints] / self.per_joint
        return q

    def _failed(self, reason: str, now: float, n) -> None:
        n.fb_failed += 1
        self.in_a_row += 1
        quiet = now - self.good_at
        if self.in_a_row >= FEEDBACK_MIN_FAILS and quiet >= self.reply_timeout:
            raise Fault(f"feedback: no good present-position read for {quiet:.2f} s ({self.in_a_row} in a row failed, the last: "
                        f"{reason}); check the servos' wiring and set the USB adapter's latency timer to 1 ms")
