"""A bus of DYNAMIXEL X-series servos on a pty (XM430-W350 control table subset):
access rules, the EEPROM lock while torque is on, Status Return Level,
position limits, Sync Write/Read, and the Bus Watchdog; with ``baud`` also
the half-duplex line's timing (``emulator_line``). Bytes are decoded with the
host's own ``dynamixel.PacketReader``.

Present Position follows Goal Position at ``max_counts_per_s`` (at once if
None) while torque is on, and is brought up to date before each read is
answered. ``hold(id)`` is a hand on the limb: the servo stays where it is (or
at the position given) whatever its goal, and Present Position says so,
until ``let_go(id)``. ``spoil_reads(n)`` garbles (or, ``how="silent"``,
drops) the answers to the next n Sync Reads."""
from __future__ import annotations

import struct
import time

from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware.emulator_line import HalfDuplexLine
from cpgjax.hardware.emulator_pty import PtyDevice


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
        self.held: float | None = None  # a hand holds the limb here: goals do not move it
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

    def advance(self, now: float, dt: float, max_counts_per_s: float | None):
        wd = self.get(98, 1)
        if self.torque and 0 < wd <= 127 and now - self.last_comm > wd * dxl.WATCHDOG_UNIT_S:
            self.put(98, 1, 0xFF)  # -1: Bus Watchdog error
            self.put(116, 4, int(round(self.present)))  # stop where it is
            self.watchdog_fired_at = now
        if self.held is not None:
            self.present = self.held
        elif self.torque:
            goal = self.get(116, 4, True)
            step = float("inf") if max_counts_per_s is None else max_counts_per_s * dt
            p = self.present
            self.present = min(goal, p + step) if goal > p else max(goal, p - step)
        self.put(132, 4, int(round(self.present)))


class DynamixelEmulator(PtyDevice):
    """A bus of X-series servos. With ``baud``, the half-duplex line is modelled
    (``emulator_line.HalfDuplexLine``): answers arrive when a real line would
    carry them, and host bytes during an answer are a collision (``collisions``,
    and "collision" in ``bad_packets``); ``line`` records who was on the wire when."""

    def __init__(self, ids=(1, 2), *, positions=None, max_counts_per_s: float | None = 20000.0, baud: float | None = None,
                 return_delay: float = 500e-6):
        super().__init__()
        self.wire = HalfDuplexLine(baud, return_delay)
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
        self.sync_reads = 0  # Sync Read instructions answered (or spoiled)
        self.spoiled = 0  # of them, answers garbled or dropped (``spoil_reads``)
        self._spoil = [0, 0, "crc"]  # Sync Reads still to answer well, then to spoil, and how
        self._garble = 0  # answers to plain Reads (the streamer's health reads) still to garble
        self.garbled = 0  # of them, answers sent with a broken CRC (``garble_reads``)
        self._last = time.monotonic()

    # faults on demand ---------------------------------------------------
    def hold(self, dxl_id: int, position: float | None = None) -> None:
        """A hand holds servo ``dxl_id`` at ``position`` (counts; default where it is): goals no longer move it."""
        with self.lock:
            s = self.servos[dxl_id]
            self.timers(time.monotonic())
            s.held = s.present if position is None else float(position)
            s.present = s.held

    def let_go(self, dxl_id: int) -> None:
        """The hand lets go: the servo follows its goal again."""
        with self.lock:
            self.timers(time.monotonic())
            self.servos[dxl_id].held = None

    def garble_reads(self, n: int) -> None:
        """Break the CRC of the answers to the next ``n`` plain Reads (a noisy line): the streamer's health reads."""
        with self.lock:
            self._garble = int(n)

    def spoil_reads(self, n: int, how: str = "crc", after: int = 0) -> None:
        """After ``after`` more Sync Reads answered well, spoil the answers to the next ``n``: "crc" breaks the
        first servo's CRC (the others answer well), "silent" drops them all (no servo answers)."""
        if how not in ("crc", "silent"):
            raise ValueError(f"spoil_reads how={how!r}: use 'crc' or 'silent'")
        with self.lock:
            self._spoil = [int(after), int(n), how]

    @property
    def baud(self) -> float | None:
        return self.wire.baud

    @property
    def return_delay(self) -> float:
        return self.wire.return_delay

    @property
    def collisions(self) -> int:
        return self.wire.collisions

    @property
    def line(self) -> list[tuple[str, float, float, str]]:
        return self.wire.line

    def handle(self, chunk, now):
        if self.baud is None:
            out = bytearray()
            for p in self.reader.feed(chunk):
                out += self._packet(p, now)
            return bytes(out)
        self.wire.carry(chunk, now, self.reader, lambda p: self._packet(p, now), self._lost, self._pending)
        return b""

    def _lost(self) -> None:
        self.bad_packets.append("collision")  # lost on the line, not executed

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
            return self._sync_write(p, now)
        if p.instruction == dxl.SYNC_READ:
            return self._sync_read(p, now)
        return self._addressed(p, now)

    def _sync_write(self, p: dxl.Packet, now: float) -> bytes:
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

    def _sync_read(self, p: dxl.Packet, now: float) -> bytes:
        """One status packet per listed ID that is on the bus, in the order listed (the line model gives
        each its own return delay after the one before)."""
        if p.id != dxl.BROADCAST or len(p.params) < 5:
            self.bad_packets.append("instruction")
            return b""
        self.timers(now)  # Present Position as of this read
        addr, size = struct.unpack_from("<HH", p.params)
        answers = []
        for i in p.params[4:]:
            s = self.servos.get(i)
            if s is not None:
                s.last_comm = now
                err, data = s.read(addr, size)
                answers.append(self._reply(s, dxl.SYNC_READ, err, data))
        self.sync_reads += 1
        return self._spoiled(answers)

    def _spoiled(self, answers: list) -> bytes:
        """The answers to one Sync Read, as ``spoil_reads`` has them."""
        after, n, how = self._spoil
        if after > 0 or n <= 0 or not answers:
            self._spoil[0] = max(0, after - 1)
            return b"".join(answers)
        self._spoil[1] -= 1
        self.spoiled += 1
        if how == "silent":
            return b""
        first = bytearray(answers[0])
        first[-1] ^= 0xFF
        return bytes(first) + b"".join(answers[1:])

    def _addressed(self, p: dxl.Packet, now: float) -> bytes:
        """Ping, Read, Write (or an unknown instruction) to one ID or to all (broadcast)."""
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
                    answer = self._reply(s, dxl.READ, r[0], r[1])
                    if answer and self._garble > 0:
                        self._garble -= 1
                        self.garbled += 1
                        answer = answer[:-1] + bytes([answer[-1] ^ 0xFF])  # the CRC's high byte, flipped
                    out += answer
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
        dt = max(0.0, now - self._last)  # a caller's ``now`` may predate another thread's call (``hold``)
        self._last = max(self._last, now)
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
                    "present": {i: s.get(132, 4, True) for i, s in self.servos.items()},
                    "held": {i: s.held for i, s in self.servos.items()},
                    "instructions": self.instructions, "sync_writes": self.sync_writes,
                    "sync_reads": self.sync_reads, "spoiled": self.spoiled, "garbled": self.garbled,
                    "bad_packets": list(self.bad_packets), "collisions": self.collisions}
