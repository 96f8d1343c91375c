"""The half-duplex line of a DYNAMIXEL bus, in time: who is on the wire when.

The host's bytes take 10 bits each at ``baud`` (queued behind its earlier
bytes); a servo answers ``return_delay`` after the instruction ends (or, when
several answer one instruction, as to a Sync Read, after the answer before
its own ends), and its
status packet reaches the host only when its last byte would have (so the
host sees the line free exactly when it is). Host bytes on the line while a
servo is answering are a *collision*: counted (``collisions``), the
instruction is lost and the answer arrives corrupted (a CRC error), as on a
real bus. ``line`` records every (who, start, end, what) interval: "host"
chunks and "servo" answers.
"""
from __future__ import annotations

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
LINE_LOG_MAX = 100000  # intervals kept in ``line``; past it the older half is dropped


class HalfDuplexLine:
    def __init__(self, baud: float | None, return_delay: float = 500e-6):
        self.baud = baud
        self.return_delay = float(return_delay)
        self.collisions = 0
        self.line: list[tuple[str, float, float, str]] = []
        self._host_end = 0.0  # when the host's bytes read so far have left the line (modelled)
        self._answers: list[list] = []  # [start, end, pending entry, garbled] of servo answers on the line
        self._garbled = False  # the packet being received had bytes on the line during an answer

    def carry(self, chunk: bytes, now: float, reader, respond, lost, pending: list) -> None:
        """Put the host's ``chunk``, read at ``now``, on the line byte by byte. Each byte goes to
        ``reader.feed``; each packet it completes is answered by ``respond(packet) -> bytes`` (the
        answer is queued on ``pending`` as [due, bytes] for when its last byte would arrive) or,
        if one of its bytes collided with an answer, reported to ``lost()`` and not executed."""
        byte_s = BITS_PER_BYTE / self.baud
        start = max(now, self._host_end)
        self._host_end = start + len(chunk) * byte_s
        self._answers = [a for a in self._answers if a[1] > now - 1.0]
        if len(self.line) > LINE_LOG_MAX:
            del self.line[:LINE_LOG_MAX // 2]  # a long run from the command line: keep the recent past
        self.line.append(("host", start, self._host_end, chunk[:8].hex()))
        answer_end = max((a[1] for a in self._answers), default=0.0)  # answers are queued one after another
        # Byte i of the chunk is on the line over [start + i b, start + (i + 1) b].
        for i, byte in enumerate(chunk):
            b0, b1 = start + i * byte_s, start + (i + 1) * byte_s
            self._collide(b0, b1)
            for p in reader.feed(bytes((byte,))):
                if self._garbled:
                    self._garbled = False
                    lost()
                    continue
                for reply in _status_packets(respond(p)):
                    answer_end = self._answer(reply, max(b1, answer_end) + self.return_delay, byte_s, pending)

    def _collide(self, b0: float, b1: float) -> None:
        """A host byte on the line over [b0, b1]: any answer it overlaps is garbled (the host gets a CRC failure)."""
        hit = [a for a in self._answers if b0 < a[1] and b1 > a[0]]
        if hit:
            self._garbled = True
            for a in hit:
                if not a[3]:
                    a[3] = True
                    self.collisions += 1
                    data = bytearray(a[2][1])
                    data[-1] ^= 0xFF
                    a[2][1] = bytes(data)

    def _answer(self, reply: bytes, t: float, byte_s: float, pending: list) -> float:
        """Queue a servo's answer that starts at ``t``; returns when its last byte is on the line."""
        end = t + len(reply) * byte_s
        entry = [end, reply]
        pending.append(entry)
        pending.sort(key=lambda e: e[0])
        self._answers.append([t, end, entry, False])
        self.line.append(("servo", t, end, reply[:8].hex()))
        return end


def _status_packets(data: bytes) -> list[bytes]:
    """The status packets one answer is made of (each servo's is its own on the line), by their length fields."""
    out = []
    while len(data) >= 7:
        n = 7 + (data[5] | data[6] << 8)
        out.append(data[:n])
        data = data[n:]
    return out + ([data] if data else [])
