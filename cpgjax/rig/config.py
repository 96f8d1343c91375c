"""The rig's settings and their one-line checks.

Every value is checked before anything starts (no pty, no thread, no socket),
so a bad option costs nothing and says what to give instead.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from cpgjax.errors import InputError

HOST = "127.0.0.1"
STREAM_PATH = "/stream.mjpg"  # the MJPEG stream (multipart/x-mixed-replace)
FRAME_PATH = "/frame.jpg"  # the latest frame, one JPEG
# puppet.LEFT_ARM and puppet.LEFT_ARM + puppet.RIGHT_ARM, written out so the command line
# can check options without loading MuJoCo (tests/test_rig.py holds them equal).
LIMB_SERVOS = {"left": (0, 1), "both": (0, 1, 2, 3)}
MAX_TIME_FACTOR = 4.0
MAX_FPS = 60.0
SIZE_RANGE = (16, 4096)  # pixels, each side


class RigConfig(NamedTuple):
    time_factor: float = 1.0  # simulated seconds per wall second (0.5 = half speed)
    port: int = 0  # TCP port of the camera on 127.0.0.1; 0 = any free port
    fps: float = 15.0  # camera frames rendered and served per wall second (a VGA render takes 30-60 ms on a CPU)
    size: tuple = (640, 480)  # camera frame width, height (the seed's VGA)
    calibration_out: str | None = None  # where servos.toml goes; None = a temporary folder removed on exit
    limbs: str = "left"  # servos the calibration lists: "left" (2, as `cpgjax demo`) or "both" (4)
    pulse_range: tuple = (1000.0, 2000.0)  # µs at spool length 0 and at the spool's full reel
    jpeg_quality: int = 85  # OpenCV JPEG quality, 1..100
    max_lag: float = 0.25  # s (wall clock) the physics may fall behind before it slips (counted, warned)
    serial_timeout: float = 0.0  # the emulated Maestro's serial timeout setting, s (0 = off)


def default_config(**changes) -> RigConfig:
    return RigConfig()._replace(**changes)


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    w, sep, h = str(text).lower().partition("x")
    if not sep or not w.strip().isdigit() or not h.strip().isdigit():
        raise InputError(f"--size {text!r} is not WIDTHxHEIGHT: give e.g. 640x480")
    return int(w), int(h)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def check(config: RigConfig) -> RigConfig:
    """Refuse a setting the rig cannot run, in one line (InputError); returns the config."""
    c = config
    if not _finite(c.time_factor) or not 0 < c.time_factor <= MAX_TIME_FACTOR:
        raise InputError(f"time factor {c.time_factor!r} must be a number in (0, {MAX_TIME_FACTOR:g}]: 1 is real time, 0.5 half speed")
    if isinstance(c.port, bool) or not isinstance(c.port, int) or not 0 <= c.port <= 65535:
        raise InputError(f"port {c.port!r} must be an integer 0..65535 (0 picks a free one)")
    if not _finite(c.fps) or not 0 < c.fps <= MAX_FPS:
        raise InputError(f"fps {c.fps!r} must be a number in (0, {MAX_FPS:g}]: e.g. 20")
    lo, hi = SIZE_RANGE
    if len(c.size) != 2 or not all(isinstance(x, int) and lo <= x <= hi for x in c.size):
        raise InputError(f"frame size {c.size!r} must be two integers (width, height) in {lo}..{hi}: e.g. 640x480")
    if c.limbs not in LIMB_SERVOS:
        raise InputError(f"limbs {c.limbs!r} is unknown: use {' or '.join(LIMB_SERVOS)}")
    p0, p1 = c.pulse_range
    if not (_finite(p0) and _finite(p1) and 64.0 <= min(p0, p1) and max(p0, p1) <= 4095.75 and p0 != p1):
        raise InputError(f"pulse range {c.pulse_range!r} must be two different µs values in 64..4095.75")
    if isinstance(c.jpeg_quality, bool) or not isinstance(c.jpeg_quality, int) or not 1 <= c.jpeg_quality <= 100:
        raise InputError(f"JPEG quality {c.jpeg_quality!r} must be an integer 1..100")
    if not _finite(c.max_lag) or c.max_lag <= 0:
        raise InputError(f"max_lag {c.max_lag!r} must be a positive number of seconds")
    if not _finite(c.serial_timeout) or c.serial_timeout < 0:
        raise InputError(f"serial timeout {c.serial_timeout!r} must be >= 0 seconds (0 = off)")
    if c.calibration_out is not None and not str(c.calibration_out).lower().endswith(".toml"):
        raise InputError(f"calibration path {c.calibration_out!r} must end in .toml")
    return c
