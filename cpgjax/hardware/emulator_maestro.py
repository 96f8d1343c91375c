"""A Mini (or Micro) Maestro on a pty: targets, speed limits, the error
register (cleared by Get Errors; any error sends servos to home = off), the
CRC-7 mode and the *serial timeout* device setting. Bytes are parsed with the
host's own decoder (``maestro.Parser``); malformed packets set the error bits
the device sets."""
from __future__ import annotations

import struct
import threading
import time

from cpgjax.hardware import maestro as ms
from cpgjax.hardware.emulator_pty import PtyDevice


class MaestroEmulator(PtyDevice):
    """A Maestro with ``channels`` servo channels ("mini" takes Set Multiple Targets, "micro" does not)."""

    def __init__(self, *, channels: int = 24, model: str = "mini", crc: bool = False, device_number: int = 12,
                 serial_timeout: float = 0.0, home=None):
        super().__init__()
        self.n = channels
        self.model = model
        self.crc = crc
        self.device_number = device_number
        self.serial_timeout = float(serial_timeout)  # device setting (Control Center); 0 = off
        self.home = list(home) if home is not None else [0] * channels  # quarter-µs; 0 = off
        self.parser = ms.Parser(crc=crc, multi=(model == "mini"))
        self.targets = [0] * channels
        self.positions = [0.0] * channels
        self.speeds = [0] * channels
        self.accels = [0] * channels
        self.errors = 0  # error register (cleared by Get Errors)
        self._errors_lock = threading.Lock()  # tests raise errors from their own thread
        self.error_log: list[int] = []  # every error bit mask raised, in order
        self.commands = 0  # valid packets executed
        self.target_packets = 0  # packets that set targets
        self.history: list[tuple] = []  # targets after each target packet
        self.times: list[float] = []  # time.monotonic() each target packet was read (one per history entry)
        self.counts: dict[int, int] = {}
        self.last_valid = time.monotonic()
        self._last_move = time.monotonic()
        self._timed_out = False

    def raise_error(self, bits: int):
        """Raise the error ``bits`` as the device does: latched in the error register (until
        Get Errors), logged, and every servo sent home. Safe to call from another thread."""
        with self._errors_lock:
            self.errors |= bits
            self.error_log.append(bits)
        self.targets = list(self.home)  # guide 4.e: on any error, servos go home

    def handle(self, chunk, now):
        out = bytearray()
        for item in self.parser.feed(chunk):
            if isinstance(item, int):
                self.raise_error(item)
                continue
            if item.device is not None and item.device != self.device_number:
                continue  # another device on the line
            before = self.target_packets
            reply = self._execute(item)
            self.times.extend([now] * (self.target_packets - before))
            if reply is None:
                self.raise_error(ms.ERR_PROTOCOL)
                continue
            self.commands += 1
            self.counts[item.command] = self.counts.get(item.command, 0) + 1
            self.last_valid = now
            self._timed_out = False
            out += reply
        return bytes(out)

    def _execute(self, c: ms.Command):
        d = c.data
        if c.command in (ms.SET_TARGET, ms.SET_SPEED, ms.SET_ACCELERATION):
            ch = d[0]
            if ch >= self.n:
                return None
            v = c.value()
            if c.command == ms.SET_TARGET:
                self.targets[ch] = v
                self.target_packets += 1
                self.history.append(tuple(self.targets))
            elif c.command == ms.SET_SPEED:
                self.speeds[ch] = v
            else:
                self.accels[ch] = v
            return b""
        if c.command == ms.SET_MULTIPLE_TARGETS:
            count, first = d[0], d[1]
            if first + count > self.n:
                return None
            for k in range(count):
                self.targets[first + k] = d[2 + 2 * k] | (d[3 + 2 * k] << 7)
            self.target_packets += 1
            self.history.append(tuple(self.targets))
            return b""
        if c.command == ms.GET_POSITION:
            if d[0] >= self.n:
                return None
            return struct.pack("<H", int(round(self.positions[d[0]])))
        if c.command == ms.GET_ERRORS:
            with self._errors_lock:
                e, self.errors = self.errors, 0
            return struct.pack("<H", e)
        if c.command == ms.GET_MOVING_STATE:
            return bytes((int(any(abs(p - t) > 0.5 for p, t in zip(self.positions, self.targets) if t)),))
        if c.command == ms.GO_HOME:
            self.targets = list(self.home)
            return b""
        return b""  # Set PWM: accepted, no effect on servo channels

    def timers(self, now):
        dt = now - self._last_move
        self._last_move = now
        for ch in range(self.n):
            t = self.targets[ch]
            if t == 0 or self.positions[ch] == 0 or self.speeds[ch] == 0:
                self.positions[ch] = float(t)  # pulses start (or stop) at the target at once
                continue
            step = self.speeds[ch] * dt / 0.010  # speed unit: 0.25 µs per 10 ms
            p = self.positions[ch]
            self.positions[ch] = min(t, p + step) if t > p else max(t, p - step)
        if self.serial_timeout > 0 and not self._timed_out and now - self.last_valid > self.serial_timeout:
            self._timed_out = True
            self.raise_error(ms.ERR_TIMEOUT)

    @property
    def released(self) -> bool:
        return all(t == 0 for t in self.targets)

    def state(self) -> dict:
        with self.lock:
            return {"kind": "maestro", "targets": list(self.targets), "errors": self.errors, "error_log": list(self.error_log),
                    "commands": self.commands, "target_packets": self.target_packets, "released": self.released,
                    "speeds": list(self.speeds), "accels": list(self.accels)}
