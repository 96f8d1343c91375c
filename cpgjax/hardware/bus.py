"""What to say to each controller, with no I/O: a ``Bus`` per controller kind.

A ``Bus`` is a NamedTuple of pure functions over a ``Calibration``:

- ``targets(units) -> bytes``: one tick's packet (Maestro 0x9F per run of
  consecutive channels, or 0x84 per channel on a Micro; DYNAMIXEL one
  Sync Write of Goal Position);
- ``start()``: a generator that yields ``Request``s and is sent each reply
  (``None`` when there is no device, as in a dry run); it returns the
  servos' present outputs (µs / counts, or None if unknown);
- ``poll(i) -> Request``: the i-th health query, answered asynchronously;
  ``check(request, reply) -> str | None`` turns the answer into a fault;
- ``release() -> [bytes]``: Maestro target 0 (no pulses), DYNAMIXEL torque off;
- ``collector()``: a fresh incremental decoder of replies;
- ``sense() -> Request`` and ``sensed(replies) -> outputs`` (DYNAMIXEL only,
  else None): the Sync Read of Present Position that ``--feedback`` sends
  every tick, and its answers (one status packet per ID) as counts, or
  ``dynamixel.BadReply``. A Maestro reports only the target it sends, never
  where its servo is, so it has none;
- ``half_duplex``: the replies share the host's line (DYNAMIXEL TTL/RS-485),
  so nothing may be written while one is due (``streamer.py`` waits for it);
  a Maestro answers on its own TX line.

The streamer owns the port and the clock and runs these (``streamer.py``).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware import maestro as ms
from cpgjax.hardware.calibration import Calibration


class Request(NamedTuple):
    data: bytes
    reply: int | tuple | None  # Maestro: reply length in bytes; DYNAMIXEL: ID whose status packet answers (a Sync
    # Read: the IDs, one status packet each, in this order); None: no answer
    what: str  # for messages: what this asks


class DeviceFault(Exception):
    """The device answered, and what it said means the stream must not go on."""


class Garbled(str):
    """A health check's verdict on an answer the line garbled (a bad checksum or framing) or one of the wrong
    length (the late answer to a read the host gave up on), not on what the device said: a noisy or briefly
    colliding line, so the stream counts it and stops only when it repeats."""


GARBLED_IN_A_ROW = 3  # health answers the line garbled, one after another, that stop a stream


def health_fault(fault: str | None, garbled_in_a_row: int) -> tuple[str | None, int]:
    """A health check's verdict as the stream acts on it, and the garbled answers in a row after it: a garbled
    answer is no fault until ``GARBLED_IN_A_ROW`` come one after another; any other answer resets the run."""
    if not isinstance(fault, Garbled):
        return fault, 0
    n = garbled_in_a_row + 1
    return (None if n < GARBLED_IN_A_ROW else f"{fault} ({n} health answers in a row garbled on the line)"), n


class Bus(NamedTuple):
    kind: str
    targets: Callable  # (units [N] int) -> bytes
    start: Callable  # () -> generator of Request, returns present outputs [N] or None
    poll: Callable  # (i) -> Request
    check: Callable  # (Request, reply) -> fault text (a Garbled one: the line's, not the device's) or None
    release: Callable  # () -> list of bytes
    collector: Callable  # () -> object with feed(bytes) -> list of replies
    half_duplex: bool = False  # replies share the line the host writes on
    sense: Callable | None = None  # () -> Request of the servos' present positions (None: the bus cannot)
    sensed: Callable | None = None  # (replies) -> present outputs [N] (counts); raises dynamixel.BadReply


class _FixedCollector:
    """Maestro replies are bare bytes; a reply is complete after ``n`` of them."""

    def __init__(self):
        self.buf = bytearray()

    def take(self, n: int):
        if len(self.buf) < n:
            return None
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out

    def feed(self, chunk: bytes):
        self.buf += chunk


class _DxlCollector:
    def __init__(self):
        self.reader = dxl.PacketReader()
        self.packets: list = []

    def feed(self, chunk: bytes):
        self.packets += self.reader.feed(chunk)

    def take(self, dxl_id: int):
        for i, p in enumerate(self.packets):
            if isinstance(p, dxl.BadPacket) or p.id == dxl_id:
                return self.packets.pop(i)
        return None

    def take_all(self, ids):
        """The answers to a Sync Read of ``ids`` once as many packets as IDs are in (bad ones count), else None.

        Good packets ahead of the first ID's answer are dropped: another ID's late answer to an earlier read,
        which would otherwise shift this read's answers by one (and every read's after it, on a slow host)."""
        n = len(ids)
        while self.packets and not isinstance(self.packets[0], dxl.BadPacket) and self.packets[0].id != ids[0]:
            self.packets.pop(0)
        if len(self.packets) < n:
            return None
        out, self.packets = self.packets[:n], self.packets[n:]
        return out

    def clear(self) -> list:
        """Drop (and return) what came so far, a packet half in included: nothing is due before a new request."""
        out, self.packets, self.reader = self.packets, [], dxl.PacketReader()
        return out


def maestro(cal: Calibration) -> Bus:
    chans = [s.channel for s in cal.servos]
    multi = cal.model == "mini"
    fr = lambda pkt: ms.frame(pkt, protocol=cal.protocol, device=cal.device_number, crc=cal.crc)  # noqa: E731

    def targets(units):
        return ms.targets_packet(chans, units, multi=multi, protocol=cal.protocol, device=cal.device_number, crc=cal.crc)

    def start():
        # Get Errors first: it clears what an earlier session left (the Maestro
        # sent its servos home then) and proves the device answers.
        yield Request(fr(ms.get_errors()), 2, "Get Errors")
        for c in chans:
            # Host-side slew limiting is the only limiter, so the device's own
            # speed/acceleration limits would only add lag.
            yield Request(fr(ms.set_speed(c, 0)), None, "Set Speed")
            yield Request(fr(ms.set_acceleration(c, 0)), None, "Set Acceleration")
        present = []
        for c in chans:
            r = yield Request(fr(ms.get_position(c)), 2, f"Get Position of channel {c}")
            present.append(np.nan if r is None else ms.decode_u16(r) / 4.0)
        p = np.array(present)
        # 0 means the channel sends no pulses: its servo's angle is unknown.
        return None if not np.all(p > 0) else p

    def poll(i):
        return Request(fr(ms.get_errors()), 2, "Get Errors")

    def check(req, reply):
        bits = ms.decode_u16(reply)
        if bits:
            return "Maestro reports " + ", ".join(ms.error_names(bits)) + " (it sent its servos home)"
        return None

    def release():
        return [targets([0] * len(chans))]

    return Bus("maestro", targets, start, poll, check, release, _FixedCollector)


def _status_ok(p, dxl_id, what):
    if p is None:
        return None
    if isinstance(p, dxl.BadPacket):
        raise DeviceFault(f"bad status packet ({p.reason}) from DYNAMIXEL ID {dxl_id} answering {what}")
    if p.error & 0x7F:
        raise DeviceFault(f"DYNAMIXEL ID {dxl_id} refused {what}: {dxl.error_text(p.error)}")
    return p


# The DYNAMIXEL health read: one read covers Hardware Error Status (70) .. Bus Watchdog (98).
DXL_HEALTH = (dxl.HARDWARE_ERROR_STATUS[0], dxl.BUS_WATCHDOG[0] - dxl.HARDWARE_ERROR_STATUS[0] + 1)


def sense_reply_bytes(cal: Calibration) -> int:
    """Bytes of the answers to ``sense()`` on the line: one Present Position status packet per servo (0 on a Maestro)."""
    if cal.kind == "maestro":
        return 0
    return sum(len(dxl.status(s.channel, 0, bytes(dxl.PRESENT_POSITION[1]))) for s in cal.servos)


def poll_reply_bytes(cal: Calibration, req: Request) -> int:
    """Bytes of the answer to the health query ``req`` (``poll(i)``) on the line, 0 if none is expected."""
    if req.reply is None:
        return 0
    if cal.kind == "maestro":
        return int(req.reply)
    return len(dxl.status(req.reply, 0, bytes(DXL_HEALTH[1])))


def dynamixel(cal: Calibration) -> Bus:
    ids = [s.channel for s in cal.servos]
    span = DXL_HEALTH

    def targets(units):
        return dxl.goal_positions(ids, units)

    def start():
        present, dry = [], False
        for i in ids:
            p = _status_ok((yield Request(dxl.ping(i), i, "Ping")), i, "Ping")
            dry = dry or p is None  # no device answers in a dry run
            if not dry:
                p = _status_ok((yield Request(dxl.read(i, dxl.OPERATING_MODE), i, "Read Operating Mode")), i, "Read Operating Mode")
                mode = p.params[0]
                if mode not in dxl.POSITION_MODES:
                    raise DeviceFault(f"DYNAMIXEL ID {i} is in operating mode {mode}; set it to position control (3) with DYNAMIXEL Wizard")
                p = _status_ok((yield Request(dxl.read(i, dxl.STATUS_RETURN_LEVEL), i, "Read Status Return Level")), i, "Read Status Return Level")
                if p.params[0] != 2:
                    raise DeviceFault(f"DYNAMIXEL ID {i} has Status Return Level {p.params[0]}; set it to 2 so writes are acknowledged")
                p = _status_ok((yield Request(dxl.read(i, dxl.PRESENT_POSITION), i, "Read Present Position")), i, "Read Present Position")
                present.append(dxl.value_of(p.params))
            # Clear a Bus Watchdog error an earlier session left, hold where the
            # servo is so torque-on does not jump, then arm the watchdog.
            _status_ok((yield Request(dxl.write(i, dxl.BUS_WATCHDOG, 0), i, "clear Bus Watchdog")), i, "clear Bus Watchdog")
            if not dry:
                _status_ok((yield Request(dxl.write(i, dxl.GOAL_POSITION, present[-1]), i, "Write Goal Position")), i, "Write Goal Position")
            _status_ok((yield Request(dxl.write(i, dxl.TORQUE_ENABLE, 1), i, "Torque Enable")), i, "Torque Enable")
        if cal.watchdog > 0:
            # Armed last and for all at once: the first tick follows at once, so no
            # servo waits through the other servos' handshakes with its watchdog running.
            yield Request(dxl.bus_watchdog(ids, cal.watchdog), None, "arm Bus Watchdog")
        return None if dry else np.array(present, np.float64)

    def poll(k):
        i = ids[k % len(ids)]
        return Request(dxl.read(i, span), i, f"health read of ID {i}")

    def check(req, reply):
        i = req.reply
        if isinstance(reply, dxl.BadPacket):
            return Garbled(f"bad status packet ({reply.reason}) from DYNAMIXEL ID {i}")
        if reply.error & 0x7F:
            return f"DYNAMIXEL ID {i} reports {dxl.error_text(reply.error)}"
        if len(reply.params) != span[1]:  # most likely the late answer to a read the host gave up on (a
            # feedback read's 4 bytes): no fault of the servo's until it repeats; a servo that always answers
            # another length (another control table) stops the stream on its third
            return Garbled(f"DYNAMIXEL ID {i} answered {len(reply.params)} bytes, expected {span[1]} (a late answer to an earlier read?)")
        hw = reply.params[0]
        if hw or reply.error & dxl.ALERT:
            return f"DYNAMIXEL ID {i} hardware error: {dxl.hardware_error_text(hw)}"
        if reply.params[-1] == 0xFF:
            return f"DYNAMIXEL ID {i}: Bus Watchdog fired (the host was silent over {cal.watchdog:g} s); it stopped and ignores goals"
        return None

    def release():
        pk = [dxl.torque(ids, False)]
        if cal.watchdog > 0:
            pk.append(dxl.bus_watchdog(ids, 0))
        return pk

    def sense():
        return Request(dxl.present_positions(ids), tuple(ids), "present-position read")

    def sensed(replies):
        return np.array(dxl.sync_read_values(replies, ids, dxl.PRESENT_POSITION[1]), np.float64)

    return Bus("dynamixel", targets, start, poll, check, release, _DxlCollector, half_duplex=True, sense=sense, sensed=sensed)


def make(cal: Calibration) -> Bus:
    return maestro(cal) if cal.kind == "maestro" else dynamixel(cal)
