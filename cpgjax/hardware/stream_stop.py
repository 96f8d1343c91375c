"""Stopping a stream: the shared stop request, the sleeps that keep looking at it,
the exit status it gives, and the slew-limited ramp to rest after a fault.

A stop request is seen within ``STOP_CHECK_S`` (no sleep is longer) plus one
tick's work; a second request skips the rest ramp.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from cpgjax.hardware import calibration as calib
from cpgjax.hardware.stream_config import STOP_CHECK_S
from cpgjax.hardware.stream_port import PORT_ERRORS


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


def signal_code(reason: str) -> int:
    """Exit status of a requested stop: the shell's 128 + signal number, 0 for a plain request."""
    return {"SIGINT": 130, "SIGTERM": 143}.get(reason, 0)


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


def slew(q_cmd: np.ndarray, desired, dmax) -> np.ndarray:
    """Move the commands toward ``desired`` by at most ``dmax`` per joint: the slew limit."""
    return q_cmd + np.clip(desired - q_cmd, -dmax, dmax)


def target_packet(bus, cal: calib.Calibration, t: calib.Table, q_cmd) -> bytes:
    """The bus's target packet for the joint commands ``q_cmd``."""
    return bus.targets(calib.device_units(cal, calib.to_output(t, q_cmd)))


def at_rest(t: calib.Table, q_cmd, tol) -> bool:
    return bool(np.all(np.abs(q_cmd - t.rest) <= tol))


def ramp_to_rest(port, bus, cal, t, q_cmd, cfg, stop, clock):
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
        q_cmd = slew(q_cmd, t.rest, t.max_speed * T * (1 + missed))
        try:
            port.write(target_packet(bus, cal, t, q_cmd))
        except PORT_ERRORS:
            return None
        if at_rest(t, q_cmd, tol):
            return True
        if stop.urgent or now - start > cfg.max_ramp:
            return False
        k += 1
