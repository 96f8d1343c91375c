"""The stream's port: the errors a port raises, a device-less ``DryPort``, and the
small non-blocking reads and writes the loop does on it."""
from __future__ import annotations

import time

import serial

# pyserial raises its own types (SerialException subclasses IOError = OSError, SerialTimeoutException too)
PORT_ERRORS = (OSError, serial.SerialException)


class DryPort:
    """A port with no device: writes are counted and, with ``log``, written as
    one line per packet ("<seconds> <hex>"); nothing ever answers."""

    dry = True

    def __init__(self, log=None):
        self.log = log
        self.bytes = 0
        self.writes = 0
        self._t0 = time.perf_counter()
        self.in_waiting = 0

    def write(self, data: bytes):
        self.bytes += len(data)
        self.writes += 1
        if self.log is not None:
            self.log.write(f"{time.perf_counter() - self._t0:.6f} {data.hex()}\n")
        return len(data)

    def read(self, n=1):
        return b""

    def flush(self):
        if self.log is not None:
            self.log.flush()

    def reset_input_buffer(self):
        pass

    def close(self):
        self.flush()


class PortDead(Exception):
    pass


class Fault(Exception):
    """Stop now: the message says why (timeout, device error, bad CPG state)."""


def is_dry(port) -> bool:
    return getattr(port, "dry", False)


def read_available(port) -> bytes:
    n = port.in_waiting
    return port.read(n) if n else b""


def pump(port, collector) -> bool:
    """Feed whatever the port has to ``collector`` (non-blocking); whether anything came. A read error is PortDead."""
    try:
        chunk = read_available(port)
    except PORT_ERRORS as e:
        raise PortDead(f"read failed ({e})") from None
    if chunk:
        collector.feed(chunk)
    return bool(chunk)


def write(port, *packets: bytes) -> None:
    """Write each packet in turn; a write error is PortDead."""
    try:
        for data in packets:
            port.write(data)
    except PORT_ERRORS as e:
        raise PortDead(f"write failed ({e})") from None


def release(port, bus) -> bool:
    """Write the bus's release packets (Maestro target 0, DYNAMIXEL torque off); False if the port failed."""
    try:
        for pkt in bus.release():
            port.write(pkt)
        port.flush()
        return True
    except PORT_ERRORS:
        return False
