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
  still fires;
- ``MaestroEmulator.raise_error(bits)``: a device error, as the Maestro
  raises it (latched, and every servo sent home);
- ``DynamixelEmulator.hold(id)`` / ``let_go(id)``: a hand holds a servo where
  it is (goals do not move it; Present Position says where it is held), then
  lets go; ``spoil_reads(n)``: the next n Sync Read answers garbled or lost.

``MaestroEmulator`` models a Mini (or Micro) Maestro: targets, speed limits,
the error register (cleared by Get Errors; any error sends servos to home =
off), the CRC-7 mode and the *serial timeout* device setting.
``DynamixelEmulator`` models a bus of X-series servos (XM430-W350 control
table subset): access rules, the EEPROM lock while torque is on, Status Return
Level, position limits, Sync Write/Read, and the Bus Watchdog; with ``baud``
also the half-duplex line's timing (answers arrive when a real line would
carry them; host bytes during an answer are counted as collisions).

The pieces: ``emulator_pty`` (the pty thread), ``emulator_maestro``,
``emulator_dynamixel`` (the devices), ``emulator_line`` (the half-duplex line
model); this module re-exports them and is the command line:
``python -m cpgjax.hardware.emulator maestro|dynamixel`` prints the port path
and, on exit, its final state. A DYNAMIXEL bus also takes lines on stdin:
``hold ID [COUNTS]``, ``let-go ID``, ``spoil N [crc|silent]``.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from cpgjax.hardware.emulator_dynamixel import DynamixelEmulator, XServo
from cpgjax.hardware.emulator_line import HalfDuplexLine
from cpgjax.hardware.emulator_maestro import MaestroEmulator
from cpgjax.hardware.emulator_pty import PtyDevice

__all__ = ["PtyDevice", "MaestroEmulator", "DynamixelEmulator", "XServo", "HalfDuplexLine", "main"]


def main(argv=None) -> int:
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
        if args.kind == "dynamixel":
            threading.Thread(target=_stdin_faults, args=(dev,), daemon=True).start()
        done.wait()
        print(json.dumps(dev.state()), file=sys.stderr)
    return 0


def _stdin_faults(dev: DynamixelEmulator) -> None:
    """``hold ID [COUNTS]``, ``let-go ID``, ``spoil N [crc|silent]`` from stdin, one a line, acknowledged on stderr."""
    for line in sys.stdin:
        word, *rest = line.split() or [""]
        try:
            if word == "hold" and 1 <= len(rest) <= 2:
                dev.hold(int(rest[0]), float(rest[1]) if len(rest) == 2 else None)
            elif word == "let-go" and len(rest) == 1:
                dev.let_go(int(rest[0]))
            elif word == "spoil" and 1 <= len(rest) <= 2:
                dev.spoil_reads(int(rest[0]), *rest[1:])
            else:
                raise ValueError("use: hold ID [COUNTS] | let-go ID | spoil N [crc|silent]")
        except KeyError:
            print(f"? {line.strip()!r}: no servo with that ID on this bus", file=sys.stderr, flush=True)
            continue
        except ValueError as e:
            print(f"? {line.strip()!r}: {e}", file=sys.stderr, flush=True)
            continue
        print(f"ok: {line.strip()}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
