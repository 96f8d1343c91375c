"""The stream's start: the controller's handshake (``Bus.start``), one request and
answer at a time, before the first tick. A stop request cuts it short."""
from __future__ import annotations

import time

from cpgjax.hardware import bus as buses
from cpgjax.hardware.stream_port import Fault, is_dry, pump, write
from cpgjax.hardware.stream_stop import Stop


class Stopped(Exception):
    """A stop was requested before the stream started moving."""


def transact(port, req: buses.Request, collector, timeout: float, stop: Stop | None = None):
    """Write ``req`` and wait up to ``timeout`` for its answer (None if none is expected or in a dry run)."""
    write(port, req.data)
    if req.reply is None or is_dry(port):
        return None
    end = time.perf_counter() + timeout
    while True:
        r = collector.take(req.reply)
        if r is not None:
            return r
        if stop is not None and stop.reason is not None:
            raise Stopped()
        if time.perf_counter() > end:
            raise Fault(f"no answer to {req.what} within {timeout:g} s")
        if not pump(port, collector):
            time.sleep(0.0005)


def handshake(port, bus: buses.Bus, timeout: float, stop: Stop | None = None):
    """Run the bus's start sequence; returns the present outputs or None.
    A stop request cuts it short (``Stopped``) between and during requests."""
    collector = bus.collector()
    gen = bus.start()
    reply = None
    try:
        while True:
            req = gen.send(reply)
            if stop is not None and stop.reason is not None:
                raise Stopped()
            reply = transact(port, req, collector, timeout, stop)
    except StopIteration as e:
        return e.value
    except buses.DeviceFault as e:
        raise Fault(str(e)) from None
