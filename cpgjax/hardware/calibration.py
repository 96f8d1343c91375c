"""Servo calibration: which servo plays which CPG joint, and how far.

A calibration file (TOML, written once per robot) holds a ``[controller]``
table and one ``[[servo]]`` table per servo. Joint values are in the model's
units (what the CPG outputs). Per servo, the affine map

    u   = (q + offset - joint_range[0]) / (joint_range[1] - joint_range[0])
    u   = 1 - u                              if sign = -1
    out = out_range[0] + u * (out_range[1] - out_range[0])

turns a joint value into a pulse width in µs (Maestro, ``pulse_range``) or a
position in counts (DYNAMIXEL, ``position_range``). ``limits`` (joint units)
clamp every command before the map, and the result is clamped again to
``out_range``; ``rest`` is the pose the stream starts from and ends at;
``max_speed`` (joint units per second) bounds the commanded slew rate.

``Table`` holds the same numbers as arrays so one tick converts all servos
with a few NumPy operations.
"""
from __future__ import annotations

import math
import os
import tomllib
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import files
from cpgjax.errors import InputError

KINDS = ("maestro", "dynamixel")
MAESTRO_MODELS = ("mini", "micro")
MAESTRO_PROTOCOLS = ("compact", "pololu")
MAESTRO_PULSE_US = (64.0, 4095.75)  # the 14-bit quarter-µs target (0 = off, kept for release)
DXL_COUNTS = (0, 4095)  # position control mode, one turn


class Servo(NamedTuple):
    joint: int  # index of the CPG output this servo plays
    channel: int  # Maestro channel or DYNAMIXEL ID
    joint_range: tuple[float, float]  # joint units mapped onto out_range
    out_range: tuple[float, float]  # µs (Maestro) or counts (DYNAMIXEL)
    sign: int  # +1, or -1 to reverse the direction
    offset: float  # joint units added before the map (horn mounted off by this much)
    limits: tuple[float, float]  # joint units: every command is clamped into this
    rest: float  # joint units: start and end pose
    max_speed: float  # joint units per second: slew-rate bound


class Calibration(NamedTuple):
    kind: str  # "maestro" or "dynamixel"
    model: str  # maestro: "mini" | "micro"; dynamixel: "x"
    protocol: str  # maestro: "compact" | "pololu"; dynamixel: "2.0"
    device_number: int  # Pololu-protocol device number (Maestro)
    crc: bool  # Maestro CRC-7 mode (must match the device setting)
    reply_timeout: float  # s without an answer to the health poll before the stream stops
    watchdog: float  # s: DYNAMIXEL Bus Watchdog armed at start (0 = off)
    servos: tuple  # Servo, in send order


class Table(NamedTuple):
    joint: np.ndarray  # [N] int, CPG output index per servo
    j_lo: np.ndarray  # [N] joint_range[0]
    j_span: np.ndarray  # [N] joint_range[1] - joint_range[0]
    o_lo: np.ndarray  # [N] out_range[0]
    o_span: np.ndarray  # [N] out_range[1] - out_range[0]
    sign: np.ndarray  # [N] +1 / -1
    offset: np.ndarray  # [N]
    lim_lo: np.ndarray  # [N] joint limits
    lim_hi: np.ndarray  # [N]
    out_lo: np.ndarray  # [N] min(out_range)
    out_hi: np.ndarray  # [N] max(out_range)
    rest: np.ndarray  # [N]
    max_speed: np.ndarray  # [N]


def table(cal: Calibration) -> Table:
    s = cal.servos
    f = lambda fn: np.array([fn(x) for x in s], np.float64)  # noqa: E731
    return Table(
        joint=np.array([x.joint for x in s], np.int64),
        j_lo=f(lambda x: x.joint_range[0]), j_span=f(lambda x: x.joint_range[1] - x.joint_range[0]),
        o_lo=f(lambda x: x.out_range[0]), o_span=f(lambda x: x.out_range[1] - x.out_range[0]),
        sign=f(lambda x: x.sign), offset=f(lambda x: x.offset),
        lim_lo=f(lambda x: x.limits[0]), lim_hi=f(lambda x: x.limits[1]),
        out_lo=f(lambda x: min(x.out_range)), out_hi=f(lambda x: max(x.out_range)),
        rest=f(lambda x: x.rest), max_speed=f(lambda x: x.max_speed),
    )


def clamp(t: Table, q):
    """Joint values [N] clamped into the limits."""
    return np.minimum(np.maximum(q, t.lim_lo), t.lim_hi)


def to_output(t: Table, q):
    """Joint values [N] -> pulse µs / counts [N] (float), clamped to out_range."""
    u = (q + t.offset - t.j_lo) / t.j_span
    u = np.where(t.sign < 0, 1.0 - u, u)
    return np.minimum(np.maximum(t.o_lo + u * t.o_span, t.out_lo), t.out_hi)


def from_output(t: Table, out):
    """Inverse of ``to_output`` (before its clamp): device units -> joint values."""
    u = (np.asarray(out, np.float64) - t.o_lo) / t.o_span
    u = np.where(t.sign < 0, 1.0 - u, u)
    return t.j_lo + u * t.j_span - t.offset


def device_units(cal: Calibration, out) -> np.ndarray:
    """Integers the protocol sends: quarter-µs targets (Maestro) or counts."""
    scale = 4.0 if cal.kind == "maestro" else 1.0
    return np.rint(np.asarray(out) * scale).astype(np.int64)


# ---------------------------------------------------------------- file I/O


def _pair(path, where, key, v):
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        raise InputError(f"{path}: {where}: {key} must be a list of two numbers, like [-1.0, 1.0]")
    a, b = float(v[0]), float(v[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InputError(f"{path}: {where}: {key} must be finite numbers")
    return a, b


def _num(path, where, key, v, *, positive=False):
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(float(v)):
        raise InputError(f"{path}: {where}: {key} must be a finite number")
    if positive and float(v) <= 0:
        raise InputError(f"{path}: {where}: {key} must be > 0")
    return float(v)


def _int(path, where, key, v):
    if not isinstance(v, int) or isinstance(v, bool):
        raise InputError(f"{path}: {where}: {key} must be an integer")
    return int(v)


def parse(doc: dict, path: str = "calibration") -> Calibration:
    """Validate a parsed TOML document into a ``Calibration``."""
    kind, model, protocol, device_number, crc, reply_timeout, watchdog = _controller(doc, path)
    raw = doc.get("servo")
    if not isinstance(raw, list) or not raw:
        raise InputError(f"{path}: no [[servo]] tables; add one per servo")
    servos = [_servo(s, f"servo {i + 1}", kind, path) for i, s in enumerate(raw)]
    chans = [s.channel for s in servos]
    dup = sorted({c for c in chans if chans.count(c) > 1})
    if dup:
        raise InputError(f"{path}: {'channel' if kind == 'maestro' else 'id'} {dup[0]} is used by more than one servo")
    if kind == "maestro":
        # Set Multiple Targets wants ascending channels; sending in channel order costs nothing.
        servos.sort(key=lambda s: s.channel)
    return Calibration(kind, model, protocol, device_number, crc, reply_timeout, watchdog, tuple(servos))


def _controller(doc: dict, path: str) -> tuple:
    """The [controller] table: (kind, model, protocol, device_number, crc, reply_timeout, watchdog)."""
    ctl = doc.get("controller")
    if not isinstance(ctl, dict):
        raise InputError(f"{path}: missing [controller] table; start from `cpgjax calibrate --template MODEL --out {os.path.basename(path)}`")
    kind = ctl.get("kind")
    if kind not in KINDS:
        raise InputError(f"{path}: [controller] kind = {kind!r}; use \"maestro\" or \"dynamixel\"")
    known = {"kind", "model", "protocol", "device_number", "crc", "reply_timeout", "watchdog"}
    extra = sorted(set(ctl) - known)
    if extra:
        raise InputError(f"{path}: [controller] has unknown key {extra[0]!r}; known keys: {', '.join(sorted(known))}")
    if kind == "maestro":
        model = ctl.get("model", "mini")
        if model not in MAESTRO_MODELS:
            raise InputError(f"{path}: [controller] model = {model!r}; use \"mini\" (Mini Maestro 12/18/24) or \"micro\" (Micro Maestro 6)")
        protocol = ctl.get("protocol", "compact")
        if protocol not in MAESTRO_PROTOCOLS:
            raise InputError(f"{path}: [controller] protocol = {protocol!r}; use \"compact\" or \"pololu\"")
    else:
        model = ctl.get("model", "x")
        if model != "x":
            raise InputError(f"{path}: [controller] model = {model!r}; only \"x\" (X-series control table) is supported")
        protocol = "2.0"
    device_number = _int(path, "[controller]", "device_number", ctl.get("device_number", 12))
    if not 0 <= device_number <= 127:
        raise InputError(f"{path}: [controller] device_number must be 0..127")
    crc = ctl.get("crc", False)
    if not isinstance(crc, bool):
        raise InputError(f"{path}: [controller] crc must be true or false")
    reply_timeout = _num(path, "[controller]", "reply_timeout", ctl.get("reply_timeout", 0.25), positive=True)
    watchdog = _num(path, "[controller]", "watchdog", ctl.get("watchdog", 0.1 if kind == "dynamixel" else 0.0))
    if not 0 <= watchdog <= 127 * 0.02:
        raise InputError(f"{path}: [controller] watchdog must be 0..2.54 s (20 ms steps)")
    return kind, model, protocol, device_number, crc, reply_timeout, watchdog


def _servo(s, where: str, kind: str, path: str) -> Servo:
    """One [[servo]] table of a ``kind`` calibration."""
    out_key = "pulse_range" if kind == "maestro" else "position_range"
    if not isinstance(s, dict):
        raise InputError(f"{path}: {where} is not a table")
    allowed = {"joint", "channel", "id", "joint_range", out_key, "sign", "offset", "limits", "rest", "max_speed"}
    extra = sorted(set(s) - allowed)
    if extra:
        raise InputError(f"{path}: {where}: unknown key {extra[0]!r}" + (
            f" (a {kind} calibration uses {out_key})" if extra[0] in ("pulse_range", "position_range") else ""))
    for key in ("joint", "joint_range", out_key):
        if key not in s:
            raise InputError(f"{path}: {where}: missing {key}")
    chan_key = "channel" if kind == "maestro" else "id"
    if chan_key not in s:
        raise InputError(f"{path}: {where}: missing {chan_key}")
    joint = _int(path, where, "joint", s["joint"])
    channel = _int(path, where, chan_key, s[chan_key])
    if not 0 <= joint < 2**31:
        raise InputError(f"{path}: {where}: joint {joint} is not a CPG output index (0, 1, ...)")
    if kind == "maestro" and not 0 <= channel <= 23:
        raise InputError(f"{path}: {where}: channel {channel} outside 0..23")
    if kind == "dynamixel" and not 0 <= channel <= 252:
        raise InputError(f"{path}: {where}: id {channel} outside 0..252")
    jr, orng = _ranges(s, where, kind, out_key, path)
    sign = _int(path, where, "sign", s.get("sign", 1))
    if sign not in (1, -1):
        raise InputError(f"{path}: {where}: sign must be 1 or -1")
    offset = _num(path, where, "offset", s.get("offset", 0.0))
    limits = _pair(path, where, "limits", s.get("limits", list(jr)))
    if limits[1] <= limits[0]:
        raise InputError(f"{path}: {where}: limits must be increasing")
    lo_j, hi_j = jr[0] - offset, jr[1] - offset
    if limits[0] < lo_j - 1e-9 or limits[1] > hi_j + 1e-9:
        raise InputError(f"{path}: {where}: limits [{limits[0]:g}, {limits[1]:g}] reach outside joint_range minus offset [{lo_j:g}, {hi_j:g}]; narrow them")
    rest = _num(path, where, "rest", s.get("rest", 0.5 * (limits[0] + limits[1])))
    if not limits[0] <= rest <= limits[1]:
        raise InputError(f"{path}: {where}: rest {rest:g} outside limits [{limits[0]:g}, {limits[1]:g}]")
    if "max_speed" not in s:
        raise InputError(f"{path}: {where}: missing max_speed (joint units per second)")
    max_speed = _num(path, where, "max_speed", s["max_speed"], positive=True)
    return Servo(joint, channel, jr, orng, sign, offset, limits, rest, max_speed)


def _ranges(s: dict, where: str, kind: str, out_key: str, path: str):
    """A servo's joint_range (increasing) and output range (a span inside what the device takes)."""
    jr = _pair(path, where, "joint_range", s["joint_range"])
    orng = _pair(path, where, out_key, s[out_key])
    if jr[1] <= jr[0]:
        raise InputError(f"{path}: {where}: joint_range must be increasing, got [{jr[0]}, {jr[1]}]")
    if orng[0] == orng[1]:
        raise InputError(f"{path}: {where}: {out_key} must span a range, got [{orng[0]}, {orng[1]}]")
    lo_ok, hi_ok = MAESTRO_PULSE_US if kind == "maestro" else DXL_COUNTS
    if min(orng) < lo_ok or max(orng) > hi_ok:
        unit = "µs" if kind == "maestro" else "counts"
        raise InputError(f"{path}: {where}: {out_key} [{orng[0]:g}, {orng[1]:g}] outside the device's {lo_ok:g}..{hi_ok:g} {unit}")
    return jr, orng


def load(path: str) -> Calibration:
    """Read and validate a calibration file; every problem is one line (InputError)."""
    text = files.read_text(path, "calibration file", "write one with `cpgjax calibrate --template MODEL --out FILE`")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        raise InputError(f"calibration file {path!r} is not valid TOML ({msg})") from None
    return parse(doc, path)


def check_model(cal: Calibration, dim: int, path: str = "calibration") -> None:
    for i, s in enumerate(cal.servos):
        if s.joint >= dim:
            raise InputError(f"{path}: servo {i + 1} plays joint {s.joint} but the model has {dim} joints (0..{dim - 1})")


def template(model, kind: str = "maestro") -> str:
    """A commented calibration for ``model``: joint i on channel/ID i, each
    joint's demo range (plus a quarter of its span each side) mapped onto
    1000..2000 µs (Maestro) or 1536..2560 counts, +-45 degrees (DYNAMIXEL X)."""
    if kind not in KINDS:
        raise InputError(f"unknown controller kind {kind!r}; use maestro or dynamixel")
    pts = cyc.sample(model.cycle, 512)
    vel = cyc.sample(model.cycle, 512, deriv=1) * (2 * np.pi / model.period)
    lo, hi = pts.min(0), pts.max(0)
    span = np.maximum(hi - lo, 1e-3 * max(1.0, float(np.abs(pts).max())))
    j_lo, j_hi = lo - 0.25 * span, hi + 0.25 * span
    vmax = np.abs(vel).max(0)
    speed = np.maximum(2.0 * vmax, 0.1 * span)
    rest = 0.5 * (lo + hi)
    out = (1000.0, 2000.0) if kind == "maestro" else (1536, 2560)
    lines = [
        "# cpgjax servo calibration (generated by `cpgjax calibrate --template`). Edit, then stream:",
        "#   cpgjax stream MODEL --device %s --calibration THIS_FILE --dry-run" % ("maestro:/dev/ttyACM0" if kind == "maestro" else "dynamixel:/dev/ttyUSB0@1000000"),
        f"# Model: {model.dim} joints, period {model.period:.3f} s. Joint values are in the model's units.",
        "# Each servo maps joint_range linearly onto its output range; limits clamp every command first;",
        "# rest is where the stream starts and ends; max_speed bounds the slew rate (joint units / s).",
        "# Defaults are deliberately narrow: widen the output range only after moving the servo by hand",
        "# with `cpgjax calibrate --device ... --channel N`.",
        "",
        "[controller]",
        f'kind = "{kind}"',
    ]
    if kind == "maestro":
        lines += [
            'model = "mini"           # "mini" = Mini Maestro 12/18/24 (one Set Multiple Targets per tick);',
            '                         # "micro" = Micro Maestro 6 (no 0x9F: one Set Target per channel)',
            'protocol = "compact"     # or "pololu" (0xAA + device_number) when devices share the line',
            "device_number = 12       # Pololu protocol only (the Maestro's default is 12)",
            "crc = false              # must match \"Enable CRC\" in the Maestro Control Center",
            "reply_timeout = 0.25     # s: no answer to the Get Errors poll for this long stops the stream",
            "# The Maestro's own serial timeout is set in the Control Center (Serial Settings), not here:",
            "# set it (e.g. 0.5 s) so the servos go to their home setting if this host vanishes.",
        ]
    else:
        lines += [
            'model = "x"              # X-series control table (Goal Position 116, Torque Enable 64)',
            "reply_timeout = 0.25     # s: no answer to the health poll for this long stops the stream",
            "watchdog = 0.1           # s: Bus Watchdog (address 98) armed at start; the servo stops if the",
            "                         #    bus is silent this long. 0 disarms. Needs firmware v38+.",
        ]
    key, chan = ("pulse_range", "channel") if kind == "maestro" else ("position_range", "id")
    unit = "µs" if kind == "maestro" else "counts"
    for j in range(model.dim):
        lines += [
            "",
            "[[servo]]",
            f"joint = {j}",
            f"{chan} = {j if kind == 'maestro' else j + 1}",
            f"joint_range = [{j_lo[j]:.6g}, {j_hi[j]:.6g}]   # demo range {lo[j]:.6g}..{hi[j]:.6g} plus a quarter span each side",
            f"{key} = [{out[0]}, {out[1]}]   # {unit} at joint_range[0], joint_range[1]",
            "sign = 1                 # -1 reverses the direction",
            "offset = 0.0             # joint units added before the map",
            f"limits = [{j_lo[j]:.6g}, {j_hi[j]:.6g}]",
            f"rest = {rest[j]:.6g}",
            f"max_speed = {speed[j]:.6g}   # twice the demo's fastest speed on this joint",
        ]
    return "\n".join(lines) + "\n"
