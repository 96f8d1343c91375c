"""The babbling's servo side, from ``cpgjax.hardware``'s pieces: the controller's
handshake, slew-limited moves to a joint command, a health query per trial, the
rest ramp and the release (``stream_start``, ``stream_stop``, ``stream_port``).

Commands are per joint (the calibration's ``joint`` indices, k of them); each
servo plays its joint's value, clamped into its limits and slewed at its
``max_speed``. A stop request ends a move at its next tick (``Stopped``); a
write that fails is ``PortDead``; a device fault or a missing answer is ``Fault``.
"""
from __future__ import annotations

import time

import numpy as np

from cpgjax.errors import InputError
from cpgjax.hardware import bus as buses
from cpgjax.hardware import calibration as calib
from cpgjax.hardware.stream_config import StreamConfig
from cpgjax.hardware.stream_port import Fault, release, write
from cpgjax.hardware.stream_start import Stopped, handshake, transact
from cpgjax.hardware.stream_stop import Stop, ramp_to_rest, sleep_until, slew, target_packet

MOVE_RATE = 50.0  # target packets per second while a move runs
# s between target packets while the picture settles: the held command is sent again this often, so a
# device-side timeout (Maestro serial timeout, DYNAMIXEL Bus Watchdog, ~0.1 s) never fires mid-trial.
HOLD_EVERY_S = 0.04
# s the handshake's and the per-trial health query's answers may take: babbling is in no hurry between
# trials, and a busy host (or an emulated controller on one) can answer later than the stream's reply_timeout.
HEALTH_TIMEOUT_S = 1.0
HEALTH_TRIES = 3  # ... asked again before it counts as a fault (a starved emulator on a loaded host missed one)


def joint_limits(cal: calib.Calibration) -> tuple[np.ndarray, np.ndarray]:
    """(low [k], high [k]): each joint's command range, the tightest of its servos' limits."""
    t = calib.table(cal)
    k = int(t.joint.max()) + 1
    if sorted(set(t.joint.tolist())) != list(range(k)):
        raise InputError(f"the calibration's servos play joints {sorted(set(t.joint.tolist()))}: babbling needs joints 0..k-1, each played")
    low = np.array([t.lim_lo[t.joint == j].max() for j in range(k)])
    high = np.array([t.lim_hi[t.joint == j].min() for j in range(k)])
    if np.any(high <= low):
        raise InputError("a joint's servos have limits that do not overlap: babbling needs a range per joint")
    return low, high


class Servos:
    def __init__(self, cal: calib.Calibration, port, stop: Stop, rate: float = MOVE_RATE, clock=time.perf_counter):
        self.cal, self.port, self.stop, self.clock = cal, port, stop, clock
        self.t = calib.table(cal)
        self.bus = buses.make(cal)
        self.cfg = StreamConfig(rate=rate)  # the rest ramp's rate, tolerance and time limit
        self.T = 1.0 / rate
        self.q = self.t.rest.copy()  # [N] per servo: what it was last sent
        self.collector = self.bus.collector()
        self.polls = 0
        self.moved = False  # a target went out: there is something to ramp and release
        self.t_write = None  # clock() of the last target packet

    def start(self) -> None:
        """The handshake; the first move starts from where the servos are (if the controller says)."""
        present = handshake(self.port, self.bus, max(self.cal.reply_timeout, HEALTH_TIMEOUT_S), self.stop)
        if present is not None:
            self.q = calib.clamp(self.t, calib.from_output(self.t, present))

    def move(self, cmd) -> None:
        """Slew to the joint command ``cmd`` [k] (clamped into the limits), one packet per tick."""
        target = calib.clamp(self.t, np.asarray(cmd, np.float64)[self.t.joint])
        deadline = self.clock()
        while True:
            self.q = slew(self.q, target, self.t.max_speed * self.T)
            self._send()
            if np.allclose(self.q, target, rtol=0, atol=1e-12):
                return
            deadline += self.T
            if sleep_until(deadline, self.cfg.spin, self.clock, lambda: self.stop.reason is not None):
                raise Stopped()

    def _send(self) -> None:
        write(self.port, target_packet(self.bus, self.cal, self.t, self.q))
        self.moved, self.t_write = True, self.clock()

    def hold(self) -> None:
        """Send the held command again if ``HOLD_EVERY_S`` has passed since the last packet (a keep-alive)."""
        if self.moved and self.clock() - self.t_write >= HOLD_EVERY_S:
            self._send()

    def check(self) -> None:
        """One health query and its answer (Maestro Get Errors, DYNAMIXEL Hardware Error Status), asked up to
        ``HEALTH_TRIES`` times: a device that answers none of them is a ``Fault``."""
        timeout = max(self.cal.reply_timeout, HEALTH_TIMEOUT_S)
        for n in range(HEALTH_TRIES):
            req = self.bus.poll(self.polls)
            self.polls += 1
            try:
                reply = transact(self.port, req, self.collector, timeout, self.stop)
                break
            except Fault:
                if n == HEALTH_TRIES - 1:
                    raise Fault(f"no answer to {req.what} in {HEALTH_TRIES} tries of {timeout:g} s") from None
        if reply is not None:
            fault = self.bus.check(req, reply)
            if fault:
                raise Fault(fault)

    def rest(self):
        """The slew-limited ramp to rest: True at rest, False cut short (a second stop request), None port failed."""
        if not self.moved:
            return True
        return ramp_to_rest(self.port, self.bus, self.cal, self.t, self.q, self.cfg, self.stop, self.clock)

    def release(self) -> bool:
        return release(self.port, self.bus)
