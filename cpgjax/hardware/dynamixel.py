"""DYNAMIXEL Protocol 2.0: pure packet encoders and a streaming decoder.

Facts used (ROBOTIS e-Manual, "Protocol 2.0", and the X-series control
tables, e.g. XM430-W350):

- Instruction packet: header FF FF FD, reserved 00, ID, length (2 bytes, low
  first) = parameters + 3, instruction, parameters, CRC (2 bytes, low first).
  Broadcast ID is 0xFE; a broadcast Read/Write gets no status packet, and
  Sync Write never does.
- Sync Read (0x82): broadcast, parameters address (2 bytes) and length (2),
  then the IDs; each listed servo answers with one status packet carrying
  ``length`` bytes from ``address``, in the order the IDs are listed.
- Byte stuffing ("Packet Process"): from the instruction to the last
  parameter, each FF FF FD gets an extra FD; the length and the CRC are of the
  stuffed packet. A receiver checks the CRC over the stuffed bytes, then
  removes the stuffing.
- CRC ("CRC Calculation"): CRC-16 with polynomial 0x8005, initial value 0,
  MSB first, no final XOR, over header to last parameter.
- Status packet: instruction 0x55 then an error byte: bit 7 = alert (see
  Hardware Error Status), bits 0-6 the error number (1 result fail,
  2 instruction error, 3 CRC error, 4 data range error, 5 data length error,
  6 data limit error, 7 access error).
- X-series control table (RAM): Torque Enable 64 (1 byte), Status Return
  Level 68 (1), Hardware Error Status 70 (1), Bus Watchdog 98 (1 byte, units
  of 20 ms, 1..127 arms it, 0 disarms and clears its error, -1 = it fired),
  Goal Position 116 (4), Present Position 132 (4); EEPROM: Operating Mode
  11, Max/Min Position Limit 48/52. The Bus Watchdog runs only while torque
  is on; when it fires the servo stops and writes to goal values answer a
  Data Range Error until it is written 0 (firmware v38 or later).

Encoders are pure functions of integers to ``bytes``. ``PacketReader``
decodes a byte stream fed in arbitrary chunks (so a packet split across
reads decodes the same as one read whole), resynchronises after garbage and
reports CRC failures instead of dropping them silently.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

HEADER = b"\xff\xff\xfd\x00"
BROADCAST = 0xFE

PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
BULK_READ = 0x92
BULK_WRITE = 0x93

# X-series control table (address, size in bytes).
MODEL_NUMBER = (0, 2)
OPERATING_MODE = (11, 1)
MAX_POSITION_LIMIT = (48, 4)
MIN_POSITION_LIMIT = (52, 4)
TORQUE_ENABLE = (64, 1)
STATUS_RETURN_LEVEL = (68, 1)
HARDWARE_ERROR_STATUS = (70, 1)
BUS_WATCHDOG = (98, 1)
GOAL_POSITION = (116, 4)
PRESENT_POSITION = (132, 4)

WATCHDOG_UNIT_S = 0.020
POSITION_MODES = (3, 4, 5)  # position, extended position, current-based position

ERRORS = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_LIMIT, ERR_ACCESS = range(1, 8)
ALERT = 0x80
HARDWARE_ERRORS = ("input voltage error", None, "overheating error", "motor encoder error",
                   "electrical shock error", "overload error")


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/0x8005, MSB first, init 0: the Protocol 2.0 packet checksum."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert an FD after every FF FF FD (so the header never appears inside a packet)."""
    out = bytearray()
    run = 0  # how much of FF FF FD the tail of ``out`` matches
    for byte in body:
        out.append(byte)
        if byte == 0xFF:
            run = 2 if run >= 1 else 1
        elif byte == 0xFD and run == 2:
            out.append(0xFD)
            run = 0
        else:
            run = 0
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the FD that follows each FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and i >= 2 and body[i - 2:i] == b"\xff\xff" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def _check_id(dxl_id: int, broadcast_ok: bool = True) -> int:
    i = int(dxl_id)
    if not (0 <= i <= 252 or (broadcast_ok and i == BROADCAST)):
        raise ValueError(f"DYNAMIXEL ID {i} outside 0..252" + (" (or 254 broadcast)" if broadcast_ok else ""))
    return i


def packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One instruction (or status) packet: header, ID, length, stuffed body, CRC."""
    body = stuff(bytes((instruction,)) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes((_check_id(dxl_id), length & 0xFF, length >> 8))
    crc = crc16(head + body)
    return head + body + struct.pack("<H", crc)


def _le(value: int, size: int) -> bytes:
    v = int(value)
    lo, hi = (-(1 << (8 * size - 1)), (1 << (8 * size)) - 1)
    if not lo <= v <= hi:
        raise ValueError(f"value {v} does not fit {size} byte(s)")
    return (v & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def ping(dxl_id: int) -> bytes:
    return packet(dxl_id, PING)


def read(dxl_id: int, item: tuple[int, int]) -> bytes:
    addr, size = item
    return packet(dxl_id, READ, struct.pack("<HH", addr, size))


def write(dxl_id: int, item: tuple[int, int], value: int) -> bytes:
    addr, size = item
    return packet(dxl_id, WRITE, struct.pack("<H", addr) + _le(value, size))


def sync_write(item: tuple[int, int], ids, values) -> bytes:
    """One broadcast Sync Write of ``item`` for each (ID, value)."""
    addr, size = item
    ids, values = list(ids), list(values)
    if not ids or len(ids) != len(values):
        raise ValueError("sync_write needs one value per ID and at least one ID")
    params = struct.pack("<HH", addr, size) + b"".join(
        bytes((_check_id(i, broadcast_ok=False),)) + _le(v, size) for i, v in zip(ids, values))
    return packet(BROADCAST, SYNC_WRITE, params)


def goal_positions(ids, counts) -> bytes:
    return sync_write(GOAL_POSITION, ids, counts)


def torque(ids, on: bool) -> bytes:
    return sync_write(TORQUE_ENABLE, ids, [1 if on else 0] * len(list(ids)))


def bus_watchdog(ids, seconds: float) -> bytes:
    """Arm the Bus Watchdog of each ID (0 disarms); rounds up to 20 ms steps."""
    units = 0 if seconds <= 0 else -(-round(seconds * 1000) // round(WATCHDOG_UNIT_S * 1000))
    if not 0 <= units <= 127:
        raise ValueError(f"bus watchdog {seconds} s outside 0..{127 * WATCHDOG_UNIT_S:.2f} s")
    return sync_write(BUS_WATCHDOG, ids, [units] * len(list(ids)))


def sync_read(item: tuple[int, int], ids) -> bytes:
    """One broadcast Sync Read of ``item`` from each ID (each answers one status packet, in this order)."""
    addr, size = item
    ids = list(ids)
    if not ids:
        raise ValueError("sync_read needs at least one ID")
    return packet(BROADCAST, SYNC_READ, struct.pack("<HH", addr, size) + bytes(_check_id(i, broadcast_ok=False) for i in ids))


def present_positions(ids) -> bytes:
    """Sync Read of Present Position (132, 4 bytes) of ``ids``."""
    return sync_read(PRESENT_POSITION, ids)


def status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """A status packet, as a servo sends it (used by the emulator)."""
    return packet(dxl_id, STATUS, bytes((error,)) + bytes(params))


class Packet(NamedTuple):
    id: int
    instruction: int
    params: bytes  # unstuffed parameters (for a status packet: without the error byte)
    error: int  # status error byte (0 for instruction packets)


class BadPacket(NamedTuple):
    reason: str  # "crc" or "length"
    raw: bytes


def error_text(error: int) -> str:
    parts = []
    if error & 0x7F:
        parts.append(ERRORS.get(error & 0x7F, f"error number {error & 0x7F}"))
    if error & ALERT:
        parts.append("hardware alert")
    return ", ".join(parts) or "no error"


def hardware_error_text(bits: int) -> str:
    names = [n for i, n in enumerate(HARDWARE_ERRORS) if n and bits >> i & 1]
    return ", ".join(names) or f"0x{bits:02x}"


def value_of(params: bytes, signed: bool = True) -> int:
    return int.from_bytes(params, "little", signed=signed)


class PacketReader:
    """Incremental Protocol 2.0 decoder: ``feed(chunk)`` returns the ``Packet``s
    and ``BadPacket``s completed so far. Bytes before a header are skipped."""

    MAX_LENGTH = 1024  # far above any packet this adapter sends or expects

    def __init__(self):
        self._buf = bytearray()
        self.skipped = 0  # bytes dropped while looking for a header

    @property
    def pending(self) -> int:
        """Bytes held back as the start of a packet not yet complete."""
        return len(self._buf)

    def feed(self, chunk: bytes) -> list:
        self._buf += chunk
        out: list = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                keep = 3 if self._buf.endswith(b"\xff\xff\xfd") else 2 if self._buf.endswith(b"\xff\xff") else \
                    1 if self._buf.endswith(b"\xff") else 0
                self.skipped += len(self._buf) - keep
                del self._buf[: len(self._buf) - keep]
                return out
            if start:
                self.skipped += start
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > self.MAX_LENGTH:
                out.append(BadPacket("length", bytes(self._buf[:7])))
                del self._buf[:1]
                continue
            total = 7 + length
            if len(self._buf) < total:
                return out
            raw = bytes(self._buf[:total])
            del self._buf[:total]
            if crc16(raw[:-2]) != (raw[-2] | (raw[-1] << 8)):
                out.append(BadPacket("crc", raw))
                continue
            body = unstuff(raw[7:-2])
            inst = body[0]
            if inst == STATUS:
                if len(body) < 2:
                    out.append(BadPacket("length", raw))
                    continue
                out.append(Packet(raw[4], inst, bytes(body[2:]), body[1]))
            else:
                out.append(Packet(raw[4], inst, bytes(body[1:]), 0))


class BadReply(ValueError):
    """A Sync Read's answers are not one good status packet per ID, in order: the message says what."""


def sync_read_values(replies, ids, size: int, signed: bool = True) -> list[int]:
    """The values a Sync Read of ``size`` bytes from ``ids`` answered, in ID order.

    ``replies`` are the ``Packet``s / ``BadPacket``s a ``PacketReader`` decoded
    from the answers, in arrival order. Each ID must answer exactly one status
    packet, in the order asked, without an error and with ``size`` bytes;
    anything else raises ``BadReply`` naming the first problem.
    """
    ids, replies = list(ids), list(replies)
    for k, i in enumerate(ids):
        if k >= len(replies):
            raise BadReply(f"no answer from DYNAMIXEL ID {i}")
        p = replies[k]
        if isinstance(p, BadPacket):
            raise BadReply(f"bad status packet ({p.reason}) where ID {i} answers")
        if p.instruction != STATUS or p.id != i:
            raise BadReply(f"ID {p.id} answered where ID {i} answers" if p.instruction == STATUS
                           else f"instruction 0x{p.instruction:02x} where ID {i} answers")
        if p.error & 0x7F:
            raise BadReply(f"DYNAMIXEL ID {i} reports {error_text(p.error)}")
        if len(p.params) != size:
            raise BadReply(f"DYNAMIXEL ID {i} answered {len(p.params)} bytes, expected {size}")
    if len(replies) > len(ids):
        raise BadReply(f"{len(replies) - len(ids)} status packet(s) more than the {len(ids)} IDs asked")
    return [value_of(p.params, signed) for p in replies]


def decode_present_positions(data: bytes, ids) -> list[int]:
    """The Present Positions in the bytes that answered ``present_positions(ids)`` (``BadReply`` if they do not)."""
    reader = PacketReader()
    replies = reader.feed(data)
    if reader.skipped or reader.pending:
        raise BadReply(f"{reader.skipped + reader.pending} byte(s) outside any whole status packet")
    return sync_read_values(replies, ids, PRESENT_POSITION[1])
