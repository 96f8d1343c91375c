"""Drive real servos from a CPG: protocols, calibration, streamer, emulators.

- ``maestro``, ``dynamixel``: byte-exact protocol encoders/decoders (pure);
- ``calibration``: the TOML servo map (joint units -> µs / counts);
- ``bus``: what each controller is told at start, per tick, on release;
- ``step``: the CPG tick as a warmed-up host function (NumPy or jitted JAX);
- ``streamer``: the fixed-rate loop, its telemetry, its stop paths and
  ``--feedback`` (``run``; its pieces are the ``stream_*`` modules,
  re-exported there);
- ``emulator``: pty devices that parse the real bytes (tests, benchmarks;
  its pieces are the ``emulator_*`` modules, re-exported there);
- ``cli``: ``cpgjax calibrate`` and ``cpgjax stream``.
"""
from cpgjax.hardware import bus, calibration, dynamixel, maestro, step, streamer
from cpgjax.hardware.calibration import Calibration, Servo
from cpgjax.hardware.streamer import Result, Stop, StreamConfig, run

__all__ = ["bus", "calibration", "dynamixel", "maestro", "step", "streamer",
           "Calibration", "Servo", "StreamConfig", "Stop", "Result", "run"]
