"""Servo controllers emulated on a pseudo-terminal, for tests and benchmarks.

Each emulator is a thread that owns the master side of a pty; ``port`` is the
slave path, which pyserial (in this process or another) opens like a real
serial port. Bytes are parsed with the same decoders the host uses, a
control table is kept, queries are answered, and malformed packets are
counted and reported the way the device reports them. Faults on demand:

- ``go_silent()``: keep executing commands but stop answering (a broken TX
  wire, or a device whose replies are lost);
- ``disconnect()``: close the pty, as when a USB adapter is pulled; the
  device's own timers keep running, so its serial timeout / Bus Watchdog
  still fires.

``MaestroEmulator`` models a Mini (or Micro) Maestro: targets, speed limits,
the error register (cleared by Get Errors; any error sends servos to home =
off), the CRC-7 mode and the *serial timeout* device setting.
``DynamixelEmulator`` models a bus of X-series servos (XM430-W350 control
table subset): access rules, the EEPROM lock while torque is on, Status Return
Level, position limits, Sync Write/Read, and the Bus Watchdog; with ``baud``
also the half-duplex line's timing (answers arrive when a real line would
carry them; host bytes during an answer are counted as collisions).

Run ``python -m cpgjax.hardware.emulator maestro|dynamixel`` to get one on
the command line: it prints the port path and, on exit, its final state.
"""
from __future__ import annotations

import json
import os
import select
import struct
import sys
import threading
import time
import tty

from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware import maestro as ms


class PtyDevice(threading.Thread):
    def __init__(self):
        super().__init__(daemon=True)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.lock = threading.RLock()
        self.silent = False
        self.connected = True
        self._halt = threading.Event()
        self._unplug = threading.Event()
        self._unplugged = threading.Event()
        self.bytes_in = 0
        self.bytes_out = 0
        self._pending: list[list] = []  # [due (time.monotonic()), bytes]: replies held until the line would have carried them

    # device behaviour -------------------------------------------------
    def handle(self, chunk: bytes, now: float) -> bytes:  # pragma: no cover - abstract
        raise NotImplementedError

    def timers(self, now: float) -> None:
        pass

    # thread -------------------------------------------------------------
    def run(self):
        while not self._halt.is_set():
            if self._unplug.is_set() and self.connected:
                self._close_fds()
            if not self.connected:
                with self.lock:
                    self.timers(time.monotonic())
                time.sleep(0.002)
                continue
            wait = 0.002
            if self._pending:
                wait = min(wait, max(0.0, self._pending[0][0] - time.monotonic()))
            try:
                r, _, _ = select.select([self._master], [], [], wait)
            except (OSError, ValueError):
                r = []
            now = time.monotonic()
            if r:
                try:
                    chunk = os.read(self._master, 4096)
                except OSError:
                    chunk = b""
                if chunk:
                    with self.lock:
                        self.bytes_in += len(chunk)
                        reply = self.handle(chunk, now)
                    if reply and not self.silent:
                        try:
                            os.write(self._master, reply)
                            self.bytes_out += len(reply)
                        except OSError:
                            pass
            with self.lock:
                self._send_due(time.monotonic())
                self.timers(now)

    def _send_due(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, data = self._pending.pop(0)
            if not self.silent and self.connected:
                try:
                    os.write(self._master, data)
                    self.bytes_out += len(data)
                except OSError:
                    pass

    def go_silent(self):
        self.silent = True

    def _close_fds(self):
        with self.lock:
            self.connected = False
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._unplugged.set()

    def disconnect(self):
        """Close both pty ends: the host's next read or write fails with EIO.
        The emulator thread closes them itself, so no other thread can be
        reading a file descriptor number that the OS is about to reuse."""
        if not self.connected:
            return
        if self.is_alive():
            self._unplug.set()
            self._unplugged.wait(timeout=2)
        else:
            self._close_fds()

    def stop(self):
        self._halt.set()
        if self.is_alive():
            self.join(timeout=2)
        if self.connected:
            self._close_fds()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()


class MaestroEmulator(PtyDevice):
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

    def _error(self, bits: int):
        with self._errors_lock:
            self.errors |= bits
            self.error_log.append(bits)
        self.targets = list(self.home)  # guide 4.e: on any error, servos go home

    def handle(self, chunk, now):
        out = bytearray()
        for item in self.parser.feed(chunk):
            if isinstance(item, int):
                self._error(item)
                continue
            if item.device is not None and item.device != self.device_number:
                continue  # another device on the line
            before = self.target_packets
            reply = self._execute(item)
            self.times.extend([now] * (self.target_packets - before))
            if reply is None:
                self._error(ms.ERR_PROTOCOL)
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
            self._error(ms.ERR_TIMEOUT)

    @property
    def released(self) -> bool:
        return all(t == 0 for t in self.targets)

    def state(self) -> dict:
        with self.lock:
            return {"kind": "maestro", "targets": list(self.targets), "errors": self.errors, "error_log": list(self.error_log),
                    "commands": self.commands, "target_packets": self.target_packets, "released": self.released,
                    "speeds": list(self.speeds), "accels": list(self.accels)}


# X-series items this emulator knows: address -> (size, access, eeprom)
_X_ITEMS = {
    0: (2, "R"), 2: (4, "R"), 6: (1, "R"), 7: (1, "RW"), 8: (1, "RW"), 9: (1, "RW"), 10: (1, "RW"), 11: (1, "RW"),
    12: (1, "RW"), 13: (1, "RW"), 20: (4, "RW"), 24: (4, "RW"), 31: (1, "RW"), 32: (2, "RW"), 34: (2, "RW"),
    36: (2, "RW"), 38: (2, "RW"), 40: (4, "RW"), 44: (4, "RW"), 48: (4, "RW"), 52: (4, "RW"), 63: (1, "RW"),
    64: (1, "RW"), 65: (1, "RW"), 68: (1, "RW"), 69: (1, "R"), 70: (1, "R"), 76: (2, "RW"), 78: (2, "RW"),
    80: (2, "RW"), 82: (2, "RW"), 84: (2, "RW"), 88: (2, "RW"), 90: (2, "RW"), 98: (1, "RW"), 100: (2, "RW"),
    102: (2, "RW"), 104: (4, "RW"), 108: (4, "RW"), 112: (4, "RW"), 116: (4, "RW"), 120: (2, "R"), 122: (1, "R"),
    123: (1, "R"), 124: (2, "R"), 126: (2, "R"), 128: (4, "R"), 132: (4, "R"), 136: (4, "R"), 140: (4, "R"),
    144: (2, "R"), 146: (1, "R"),
}
_TABLE_SIZE = 147


class XServo:
    """One X-series servo's control table and motion."""

    def __init__(self, dxl_id: int, position: int = 2048):
        t = bytearray(_TABLE_SIZE)
        self.t = t
        self.put(0, 2, 1020)  # XM430-W350 model number
        self.put(6, 1, 45)
        self.put(7, 1, dxl_id)
        self.put(8, 1, 1)
        self.put(9, 1, 250)
        self.put(11, 1, 3)
        self.put(13, 1, 2)
        self.put(44, 4, 350)
        self.put(48, 4, 4095)
        self.put(52, 4, 0)
        self.put(63, 1, 52)
        self.put(68, 1, 2)
        self.put(116, 4, position)
        self.put(132, 4, position)
        self.present = float(position)
        self.last_comm = time.monotonic()
        self.watchdog_fired_at: float | None = None

    def get(self, addr, size, signed=False):
        return int.from_bytes(self.t[addr:addr + size], "little", signed=signed)

    def put(self, addr, size, value):
        self.t[addr:addr + size] = (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    @property
    def id(self):
        return self.t[7]

    @property
    def torque(self):
        return self.t[64] == 1

    def write(self, addr: int, data: bytes) -> int:
        """Apply a write; returns the Protocol 2.0 error number (0 = done)."""
        a, end = addr, addr + len(data)
        while a < end:
            item = _X_ITEMS.get(a)
            if item is None:
                return dxl.ERR_ACCESS
            size, access = item
            if a + size > end:
                return dxl.ERR_LENGTH
            if access == "R":
                return dxl.ERR_ACCESS
            if a < 64 and self.torque:
                return dxl.ERR_ACCESS  # EEPROM is locked while torque is on
            a += size
        if addr <= 116 < end:
            goal = int.from_bytes(data[116 - addr:120 - addr], "little", signed=True)
            if self.get(98, 1) == 0xFF:
                return dxl.ERR_RANGE  # Bus Watchdog error: goal values are read-only
            if not self.get(52, 4, True) <= goal <= self.get(48, 4, True):
                return dxl.ERR_LIMIT
        if addr <= 98 < end:
            v = data[98 - addr]
            if v != 0 and not v <= 127:
                return dxl.ERR_RANGE
            if v == 0:
                self.watchdog_fired_at = None
        if addr <= 64 < end and data[64 - addr] not in (0, 1):
            return dxl.ERR_RANGE
        self.t[addr:end] = data
        return 0

    def read(self, addr: int, size: int):
        if addr + size > _TABLE_SIZE or size == 0:
            return dxl.ERR_ACCESS, b""
        return 0, bytes(self.t[addr:addr + size])

    def alert(self) -> int:
        return dxl.ALERT if self.t[70] else 0

    def advance(self, now: float, dt: float, max_counts_per_s: float):
        wd = self.get(98, 1)
        if self.torque and 0 < wd <= 127 and now - self.last_comm > wd * dxl.WATCHDOG_UNIT_S:
            self.put(98, 1, 0xFF)  # -1: Bus Watchdog error
            self.put(116, 4, int(round(self.present)))  # stop where it is
            self.watchdog_fired_at = now
        if self.torque:
            goal = self.get(116, 4, True)
            step = max_counts_per_s * dt
            p = self.present
            self.present = min(goal, p + step) if goal > p else max(goal, p - step)
        self.put(132, 4, int(round(self.present)))


class DynamixelEmulator(PtyDevice):
    """A bus of X-series servos. With ``baud``, the half-duplex line is modelled:
    the host's bytes take 10 bits each at ``baud`` (queued behind its earlier
    bytes), a servo answers ``return_delay`` after the instruction ends and its
    status packet reaches the host only when its last byte would have (so the
    host sees the line free exactly when it is). Host bytes on the line while a
    servo is answering are a *collision*: counted (``collisions``, and
    "collision" in ``bad_packets``), the instruction is lost and the answer
    arrives corrupted (a CRC error), as on a real bus. ``line`` records every
    (who, start, end, what) interval: "host" chunks and "servo" answers."""

    def __init__(self, ids=(1, 2), *, positions=None, max_counts_per_s: float = 20000.0, baud: float | None = None,
                 return_delay: float = 500e-6):
        super().__init__()
        self.baud = baud
        self.return_delay = float(return_delay)
        self.collisions = 0
        self.line: list[tuple[str, float, float, str]] = []
        self._host_end = 0.0  # when the host's bytes read so far have left the line (modelled)
        self._answers: list[list] = []  # [start, end, pending entry, garbled] of servo answers on the line
        self._garbled = False  # the packet being received had bytes on the line during an answer
        positions = positions or [2048] * len(ids)
        self.servos = {i: XServo(i, p) for i, p in zip(ids, positions)}
        self.reader = dxl.PacketReader()
        self.max_counts_per_s = max_counts_per_s
        self.instructions = 0  # valid instruction packets
        self.sync_writes = 0  # Sync Writes of Goal Position
        self.bad_packets: list[str] = []  # "crc" / "length" / "instruction"
        self.writes: list[tuple[int, int, bytes]] = []  # (id, address, data) of every write applied, in order
        self.sync_write_times: list[float] = []  # time.monotonic() each Goal Position Sync Write was read
        self.instruction_log: list[tuple[float, int, int]] = []  # (time read, instruction, ID) of each valid instruction
        self._last = time.monotonic()

    def handle(self, chunk, now):
        if self.baud is None:
            out = bytearray()
            for p in self.reader.feed(chunk):
                out += self._packet(p, now)
            return bytes(out)
        # The line model: byte i of the chunk is on the line over [start + i b, start + (i + 1) b].
        byte_s = 10.0 / self.baud
        start = max(now, self._host_end)
        self._host_end = start + len(chunk) * byte_s
        self._answers = [a for a in self._answers if a[1] > now - 1.0]
        if len(self.line) > 100000:
            del self.line[:50000]  # a long session on the command line: keep the recent past
        self.line.append(("host", start, self._host_end, chunk[:8].hex()))
        answer_end = max((a[1] for a in self._answers), default=0.0)  # answers are queued one after another
        for i, byte in enumerate(chunk):
            b0, b1 = start + i * byte_s, start + (i + 1) * byte_s
            hit = [a for a in self._answers if b0 < a[1] and b1 > a[0]]
            if hit:
                self._garbled = True
                for a in hit:  # the answer on the line is garbled: the host gets a CRC failure
                    if not a[3]:
                        a[3] = True
                        self.collisions += 1
                        data = bytearray(a[2][1])
                        data[-1] ^= 0xFF
                        a[2][1] = bytes(data)
            for p in self.reader.feed(bytes((byte,))):
                if self._garbled:
                    self._garbled = False
                    self.bad_packets.append("collision")  # lost on the line, not executed
                    continue
                reply = self._packet(p, now)
                if reply:
                    t = max(b1 + self.return_delay, answer_end)
                    answer_end = t + len(reply) * byte_s
                    entry = [answer_end, reply]
                    self._pending.append(entry)
                    self._pending.sort(key=lambda e: e[0])
                    self._answers.append([t, answer_end, entry, False])
                    self.line.append(("servo", t, answer_end, reply[:8].hex()))
        return b""

    def _packet(self, p, now) -> bytes:
        """One decoded packet: its status answer (or b"")."""
        if isinstance(p, dxl.BadPacket):
            self.bad_packets.append(p.reason)
            target = p.raw[4] if len(p.raw) > 4 else None
            s = self.servos.get(target)
            if p.reason == "crc" and s is not None and s.t[68] >= 1:
                return dxl.status(s.id, dxl.ERR_CRC | s.alert())
            return b""
        if p.instruction == dxl.STATUS:
            return b""  # another servo's answer on the shared bus
        self.instructions += 1
        self.instruction_log.append((now, p.instruction, p.id))
        return self._execute(p, now)

    def _reply(self, s: XServo, instruction: int, error: int, params: bytes = b"") -> bytes:
        level = s.t[68]
        if instruction == dxl.PING or (level >= 2) or (level == 1 and instruction in (dxl.READ, dxl.SYNC_READ)):
            return dxl.status(s.id, error | s.alert(), params)
        return b""

    def _execute(self, p: dxl.Packet, now: float) -> bytes:
        if p.instruction == dxl.SYNC_WRITE:
            if p.id != dxl.BROADCAST or len(p.params) < 4:
                self.bad_packets.append("instruction")
                return b""
            addr, size = struct.unpack_from("<HH", p.params)
            body = p.params[4:]
            if size == 0 or len(body) % (size + 1):
                self.bad_packets.append("length")
                return b""
            for k in range(0, len(body), size + 1):
                s = self.servos.get(body[k])
                if s is not None:
                    s.last_comm = now
                    if s.write(addr, body[k + 1:k + 1 + size]) == 0:
                        self.writes.append((s.id, addr, bytes(body[k + 1:k + 1 + size])))
            if (addr, size) == dxl.GOAL_POSITION:
                self.sync_writes += 1
                self.sync_write_times.append(now)
            return b""
        if p.instruction == dxl.SYNC_READ:
            addr, size = struct.unpack_from("<HH", p.params)
            out = bytearray()
            for i in p.params[4:]:
                s = self.servos.get(i)
                if s is not None:
                    s.last_comm = now
                    err, data = s.read(addr, size)
                    out += self._reply(s, dxl.SYNC_READ, err, data)
            return bytes(out)
        targets = list(self.servos.values()) if p.id == dxl.BROADCAST else [self.servos[p.id]] if p.id in self.servos else []
        out = bytearray()
        for s in targets:
            s.last_comm = now
            if p.instruction == dxl.PING:
                out += self._reply(s, dxl.PING, 0, struct.pack("<HB", s.get(0, 2), s.t[6]))
                continue
            if p.instruction == dxl.READ:
                if len(p.params) != 4:
                    r = (dxl.ERR_LENGTH, b"")
                else:
                    r = s.read(*struct.unpack("<HH", p.params))
                if p.id != dxl.BROADCAST:
                    out += self._reply(s, dxl.READ, r[0], r[1])
                continue
            if p.instruction == dxl.WRITE:
                if len(p.params) < 3:
                    err = dxl.ERR_LENGTH
                else:
                    addr = struct.unpack_from("<H", p.params)[0]
                    err = s.write(addr, p.params[2:])
                    if err == 0:
                        self.writes.append((s.id, addr, bytes(p.params[2:])))
                if p.id != dxl.BROADCAST:
                    out += self._reply(s, dxl.WRITE, err)
                continue
            out += self._reply(s, p.instruction, dxl.ERR_INSTRUCTION)
        return bytes(out)

    def timers(self, now):
        dt = now - self._last
        self._last = now
        for s in self.servos.values():
            s.advance(now, dt, self.max_counts_per_s)

    @property
    def released(self) -> bool:
        return all(not s.torque for s in self.servos.values())

    def state(self) -> dict:
        with self.lock:
            return {"kind": "dynamixel", "released": self.released,
                    "torque": {i: s.t[64] for i, s in self.servos.items()},
                    "goal": {i: s.get(116, 4, True) for i, s in self.servos.items()},
                    "watchdog": {i: s.get(98, 1, True) for i, s in self.servos.items()},
                    "watchdog_fired": {i: s.watchdog_fired_at is not None for i, s in self.servos.items()},
                    "instructions": self.instructions, "sync_writes": self.sync_writes,
                    "bad_packets": list(self.bad_packets), "collisions": self.collisions}


def main(argv=None) -> int:
    import argparse
    import signal

    ap = argparse.ArgumentParser(prog="python -m cpgjax.hardware.emulator", description="Emulate a servo controller on a pty.")
    ap.add_argument("kind", choices=("maestro", "dynamixel"))
    ap.add_argument("--ids", default="1,2", help="DYNAMIXEL IDs on the bus (comma separated)")
    ap.add_argument("--model", default="mini", choices=("mini", "micro"))
    ap.add_argument("--crc", action="store_true")
    ap.add_argument("--serial-timeout", type=float, default=0.0, help="Maestro serial timeout device setting (s)")
    ap.add_argument("--baud", type=float, default=None,
                    help="DYNAMIXEL: model the half-duplex line at this baud (answers take their line time; collisions are counted)")
    args = ap.parse_args(argv)
    if args.kind == "maestro":
        dev = MaestroEmulator(model=args.model, crc=args.crc, serial_timeout=args.serial_timeout)
    else:
        dev = DynamixelEmulator([int(x) for x in args.ids.split(",")], baud=args.baud)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: done.set())
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    with dev:
        print(dev.port, flush=True)
        done.wait()
        print(json.dumps(dev.state()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
