"""A device emulated on a pseudo-terminal: a thread that owns the master side.

``port`` is the slave path, which pyserial (in this process or another) opens
like a real serial port. A subclass says what the device does with the bytes
it reads (``handle``) and on its own clock (``timers``). Faults on demand:

- ``go_silent()``: keep executing commands but stop answering (a broken TX
  wire, or a device whose replies are lost);
- ``disconnect()``: close the pty, as when a USB adapter is pulled; the
  device's own timers keep running, so its serial timeout / Bus Watchdog
  still fires.
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty


class PtyDevice(threading.Thread):
    """The pty and the thread that serves it; ``handle`` and ``timers`` are the device."""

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
                        self._emit(reply)
            with self.lock:
                self._send_due(time.monotonic())
                self.timers(now)

    def _send_due(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, data = self._pending.pop(0)
            if not self.silent and self.connected:
                self._emit(data)

    def _emit(self, data: bytes) -> None:
        """Write the device's answer to the host (lost if the pty is gone)."""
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
