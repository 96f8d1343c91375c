"""``cpgjax calibrate`` and ``cpgjax stream``: thin wrappers over the adapter.

    cpgjax calibrate --template MODEL --out servos.toml [--kind maestro|dynamixel] [--base FILE.py]
    cpgjax calibrate --device maestro:/dev/ttyACM0 --channel 3      (jog one servo from stdin)
    cpgjax stream MODEL --device maestro:/dev/ttyACM0 --calibration servos.toml
                  [--rate HZ] [--duration S] [--speed X] [--amplitude X] [--dry-run] [--base FILE.py]
                  [--feedback [--feedback-threshold F]] [--record DIR --camera SOURCE --mentor VIDEO]

``--feedback`` (DYNAMIXEL only) reads the servos' present positions every tick
and lets a limb held away from its command hold the CPG there
(``stream_feedback``).

``--record DIR`` films the puppet meanwhile and reports its loop against the
mentor's (``cpgjax.live.stream_record``; docs/real-puppet.md).

``--base FILE.py`` opens a model fitted on a user's oscillator (checked against
the source hash the model stores; see ``cpgjax trust-base``).

``--device`` is ``maestro:PORT[@BAUD]`` or ``dynamixel:PORT[@BAUD]``. The
stream prints one line on stderr saying why it stopped and what it did to
the servos, and a JSON telemetry line on stdout (strict JSON: no NaN); its
exit status is 0 when ``--duration`` (wall time) ran out, 130/143 after
SIGINT/SIGTERM, 1 after a fault. Bad input, output paths included, is refused
in one line (exit 2) before any port is opened: a --rate above
``streamer.MAX_RATE`` or above what the line's baud carries
(``streamer.check_rate``, with --feedback's read counted), a --log or
--telemetry that cannot be written, a ``--backend numpy`` for a base with no
NumPy step, --feedback on a Maestro, a jog channel the controller lacks.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time

import serial

from cpgjax import files
from cpgjax.cli_args import add_base_option, open_model
from cpgjax.errors import InputError
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware import maestro as ms
from cpgjax.hardware import step as hstep
from cpgjax.hardware import streamer
from cpgjax.live import stream_record  # --record's options (its work loads OpenCV, MuJoCo: only with --record)

DEFAULT_BAUD = {"maestro": 115200, "dynamixel": 57600}
CHANNELS = {"maestro": (0, 23), "dynamixel": (0, 252)}  # Mini Maestro 24 channels; DYNAMIXEL IDs (253+ reserved/broadcast)


def parse_device(spec: str):
    """'kind:port[@baud]' -> (kind, port, baud)."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind not in DEFAULT_BAUD or not rest:
        raise InputError(f"--device {spec!r}: use maestro:PORT[@BAUD] or dynamixel:PORT[@BAUD], e.g. maestro:/dev/ttyACM0")
    port, at, baud = rest.rpartition("@") if "@" in rest else (rest, "", "")
    if at:
        if not baud.isdigit() or int(baud) <= 0:
            raise InputError(f"--device {spec!r}: baud rate {baud!r} is not a positive integer")
        return kind, port, int(baud)
    return kind, port, DEFAULT_BAUD[kind]


def open_port(port: str, baud: int, write_timeout: float = 0.5):
    try:
        return serial.Serial(port, baudrate=baud, timeout=0, write_timeout=write_timeout)
    except (serial.SerialException, OSError, ValueError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"cannot open serial port {port!r} ({msg}); check the cable, the path and that you may use it (dialout group)") from None


def _positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number") from None
        if not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"{name} must be a positive finite number")
        return v
    return conv


def register(subparsers) -> None:
    c = subparsers.add_parser("calibrate", help="write a servo calibration template, or jog one servo to find its range",
                              description="Write a commented calibration template for a model (--template), or move one servo "
                                          "at a time from stdin (--device ... --channel N) to find its pulse/position range.")
    c.add_argument("--template", metavar="MODEL", help="model file to write a calibration template for")
    c.add_argument("--out", help="where to write the template (TOML)")
    c.add_argument("--kind", choices=("maestro", "dynamixel"), default=None, help="controller of the template (default maestro)")
    c.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    c.add_argument("--device", help="maestro:PORT[@BAUD] or dynamixel:PORT[@BAUD] to jog a servo on")
    c.add_argument("--channel", type=int, help="Maestro channel or DYNAMIXEL ID to jog")
    c.add_argument("--start", type=float, default=None, help="first position (µs or counts; default 1500 µs / 2048 counts)")
    add_base_option(c)
    c.set_defaults(func=_calibrate)

    s = subparsers.add_parser("stream", help="play a model on servos (Maestro, DYNAMIXEL) at a fixed rate",
                              description="Step the CPG at a fixed rate and send every tick to the servos; ends by ramping to "
                                          "the rest pose and releasing them.")
    s.add_argument("model", help="model file (cpgjax fit)")
    s.add_argument("--device", required=True, help="maestro:PORT[@BAUD] or dynamixel:PORT[@BAUD]")
    s.add_argument("--calibration", required=True, help="servo calibration (TOML), see `cpgjax calibrate --template`")
    s.add_argument("--rate", type=_positive("--rate"), default=100.0,
                   help="ticks per second (default 100; at most 2000 and what the baud carries)")
    s.add_argument("--duration", type=_positive("--duration"), default=None,
                   help="seconds of wall time to play, then rest and release")
    s.add_argument("--speed", type=_positive("--speed"), default=1.0, help="speed factor (1 = the demo's period)")
    s.add_argument("--amplitude", type=_positive("--amplitude"), default=1.0, help="amplitude factor about the cycle's center")
    s.add_argument("--tau", type=float, default=0.5, help="time constant (s) of online speed/amplitude changes")
    s.add_argument("--method", choices=("euler", "rk4"), default="euler", help="CPG integration (default euler, seed eq. 8)")
    s.add_argument("--backend", choices=("auto", "numpy", "jax"), default="auto", help="host CPG step (default: the faster here)")
    s.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                   help="run the loop under SCHED_FIFO at this priority (1..99; needs CAP_SYS_NICE); 0 = off")
    s.add_argument("--control", action="store_true", help="read 'speed X' / 'amplitude X' lines from stdin while streaming")
    s.add_argument("--dry-run", action="store_true", help="run the same pipeline into a null sink (no port is opened)")
    s.add_argument("--log", help="write every packet sent as '<seconds> <hex>' lines to this file")
    s.add_argument("--telemetry", help="write the telemetry summary (JSON) to this file")
    s.add_argument("--feedback", action="store_true",
                   help="DYNAMIXEL: read the servos' present positions every tick; a joint held away from its command "
                        "holds the CPG where it is, and it resumes from there when let go")
    s.add_argument("--feedback-threshold", type=_positive("--feedback-threshold"), default=None, metavar="F",
                   help="with --feedback: how far off its command (a fraction of the joint's calibrated range, "
                        "default 0.05) a joint must be for the CPG to take the measured state")
    stream_record.add_options(s)
    add_base_option(s)
    s.set_defaults(func=_stream)


def _check_out(path: str, flag: str, inputs=()) -> str:
    """``files.check_output`` with the flag's name in the message, and the command's inputs protected."""
    if path is not None and str(path).strip():
        target = files.resolve(path)
        for src in inputs:
            if src and os.path.exists(src) and files.resolve(src) == target:
                raise InputError(f"{flag} {path!r} is the input {src!r}: writing it would destroy it; give another file name")
    return files.check_output(path, flag, ())


def _calibrate(args) -> int:
    if args.template:
        if args.device:
            raise InputError("give either --template MODEL --out FILE or --device ... --channel N, not both")
        if not args.out:
            raise InputError("--template needs --out FILE (e.g. --out servos.toml)")
        _check_out(args.out, "--out", (args.template, args.base_file))
        if os.path.exists(args.out) and not args.force:
            raise InputError(f"{args.out!r} exists; pass --force to overwrite it")
        text = calib.template(open_model(args, "template"), args.kind or "maestro")
        files.write_text(args.out, text)
        base = f" --base {args.base_file}" if args.base_file else ""
        print(f"wrote {args.out}: edit channels, ranges, rest pose and max_speed, then try `cpgjax stream {args.template}{base} "
              f"--device ... --calibration {args.out} --dry-run`")
        return 0
    if args.device:
        if args.channel is None:
            raise InputError("--device needs --channel N (the Maestro channel or DYNAMIXEL ID to move)")
        return _jog(args)
    raise InputError("give --template MODEL --out FILE, or --device KIND:PORT --channel N")


def _jog(args) -> int:
    """Move one servo from stdin lines: a number goes there (ramped), +N / -N nudge,
    'off' releases, 'q' quits (and releases)."""
    kind, path, baud = parse_device(args.device)
    ch = int(args.channel)
    lo_ch, hi_ch = CHANNELS[kind]
    if not lo_ch <= ch <= hi_ch:
        what = "Maestro channel" if kind == "maestro" else "DYNAMIXEL ID"
        raise InputError(f"--channel {ch}: a {what} is {lo_ch}..{hi_ch}")
    lo, hi, unit, rate, pos, move, off = _jog_commands(kind, ch, args.start)
    if not lo <= pos <= hi:
        raise InputError(f"--start {pos:g} outside {lo:g}..{hi:g} {unit}")
    port = open_port(path, baud)
    released = False
    try:
        if kind == "dynamixel":
            port.write(dxl.write(ch, dxl.TORQUE_ENABLE, 1))
        port.write(move(pos))
        print(f"channel {ch} at {pos:g} {unit}; type a position, +N / -N, 'off' or 'q'", flush=True)
        for line in sys.stdin:
            cmd = line.strip()
            if cmd in ("q", "quit", "exit"):
                break
            if cmd == "off":
                port.write(off())
                print(f"channel {ch} released", flush=True)
                continue
            try:
                v = pos + float(cmd) if cmd[:1] in "+-" else float(cmd)
            except ValueError:
                print(f"? {cmd!r}: type a number, +N, -N, off or q", flush=True)
                continue
            v = min(max(v, lo), hi)
            if kind == "dynamixel":
                port.write(dxl.write(ch, dxl.TORQUE_ENABLE, 1))
            n = max(1, int(abs(v - pos) / rate * 50))
            for i in range(1, n + 1):
                port.write(move(pos + (v - pos) * i / n))
                time.sleep(0.02)
            pos = v
            print(f"channel {ch} at {pos:g} {unit}", flush=True)
        port.write(off())
        port.flush()
        released = True
    finally:
        if not released:  # Ctrl-C or a failure while jogging: still let the servo go
            try:
                port.write(off())
                port.flush()
            except Exception:  # noqa: BLE001 - the port may be gone; nothing more can be done
                pass
        port.close()
    return 0


def _jog_commands(kind: str, ch: int, start: float | None):
    """(lo, hi, unit, speed while moving per s, start position, move(v) -> packet, off() -> packet) of one servo."""
    if kind == "maestro":
        lo, hi, unit, rate = 500.0, 2500.0, "µs", 1000.0  # µs/s while moving
        pos = start if start is not None else 1500.0

        def move(v):
            return ms.set_target(ch, int(round(v * 4)))

        def off():
            return ms.set_target(ch, 0)
    else:
        lo, hi, unit, rate = 0.0, 4095.0, "counts", 2000.0
        pos = start if start is not None else 2048.0

        def move(v):
            return dxl.write(ch, dxl.GOAL_POSITION, int(round(v)))

        def off():
            return dxl.write(ch, dxl.TORQUE_ENABLE, 0)
    return lo, hi, unit, rate, pos, move, off


def _stdin_control(q: "queue.Queue"):
    for line in sys.stdin:
        parts = line.split()
        if len(parts) == 2 and parts[0] in ("speed", "amplitude"):
            try:
                v = float(parts[1])
            except ValueError:
                continue
            if v > 0 and v == v and v != float("inf"):
                q.put((parts[0], v))
                print(f"{parts[0]} -> {v:g}", file=sys.stderr, flush=True)


def _stream(args) -> int:
    kind, path, baud = parse_device(args.device)
    stream_record.check_args(args)
    _check_stream_outputs(args)
    model, cal, cfg = _stream_inputs(args, kind, baud)
    control = _control(args.control)
    if args.record is not None:  # film the puppet meanwhile and compare its loop with the mentor's
        return stream_record.stream(args, model, cal, cfg, lambda c, cal_, on_tick: _play(args, path, baud, model, cal_, c, control, on_tick),
                                    lambda r: _report(args, cal, r))
    res = _play(args, path, baud, model, cal, cfg, control)
    _report(args, cal, res)
    return res.code


def _check_stream_outputs(args) -> None:
    """Outputs first: a bad --log / --telemetry costs nothing, and no port is opened."""
    inputs = (args.model, args.calibration, args.base_file)
    if args.log is not None:
        _check_out(args.log, "--log", inputs)
    if args.telemetry is not None:
        _check_out(args.telemetry, "--telemetry", inputs)
    if args.log is not None and args.telemetry is not None and files.resolve(args.log) == files.resolve(args.telemetry):
        raise InputError(f"--log and --telemetry are the same file {args.log!r}; give two names")


def _stream_inputs(args, kind: str, baud: int):
    """The model, the calibration and the StreamConfig, each refused in one line before any port."""
    if args.feedback_threshold is not None and not args.feedback:
        raise InputError("--feedback-threshold needs --feedback")
    threshold = 0.05 if args.feedback_threshold is None else args.feedback_threshold
    if args.feedback:
        streamer.check_feedback(kind, threshold)
    model = open_model(args, "model")
    if args.backend == "numpy" and not hstep.numpy_supported(model.params):
        hstep.numpy_step(model.params, 1.0 / args.rate, args.method)  # refuses in one line, before any port
    cal = calib.load(args.calibration)
    if cal.kind != kind:
        raise InputError(f"--device is a {kind} but {args.calibration!r} is a {cal.kind} calibration; use a matching pair")
    calib.check_model(cal, model.dim, args.calibration)
    if args.tau < 0:
        raise InputError("--tau must be >= 0 seconds")
    if not 0 <= args.realtime <= 99:
        raise InputError("--realtime must be 0 (off) or a SCHED_FIFO priority 1..99")
    cfg = streamer.StreamConfig(rate=args.rate, duration=args.duration, speed=args.speed, amplitude=args.amplitude,
                                tau=args.tau, method=args.method, backend=args.backend, realtime=args.realtime,
                                feedback=args.feedback, feedback_threshold=threshold)
    # The dry run rehearses the real one: the same line limit applies.
    streamer.check_rate(cal, args.rate, baud, cfg.poll_period, cfg.feedback)
    return model, cal, cfg


def _control(enabled: bool):
    """With --control: a thread reading stdin and the ``control()`` the stream polls; else None."""
    if not enabled:
        return None
    controls: queue.Queue = queue.Queue()

    def control():
        out = []
        while True:
            try:
                out.append(controls.get_nowait())
            except queue.Empty:
                return out

    threading.Thread(target=_stdin_control, args=(controls,), daemon=True).start()
    return control


def _warn(line):
    print(f"cpgjax: warning: {line}", file=sys.stderr, flush=True)


def _play(args, path: str, baud: int, model, cal, cfg, control, on_tick=None):
    """Run the stream with SIGINT/SIGTERM as stop requests, on the port (or a DryPort), logging if asked."""
    stop = streamer.Stop()
    old = {sig: signal.signal(sig, lambda n, f: stop.request(signal.Signals(n).name)) for sig in (signal.SIGINT, signal.SIGTERM)}
    log = None
    try:
        port = None if args.dry_run else open_port(path, baud)
        try:
            log = open(args.log, "w", encoding="utf-8") if args.log else None  # streamed line by line
            if port is None:
                port = streamer.DryPort(log)
            elif log is not None:
                port = _LoggedPort(port, log)
            return streamer.run(model, cal, port, cfg, stop=stop, control=control, on_tick=on_tick, warn=_warn)
        finally:
            if port is not None:
                try:
                    port.close()
                except Exception:  # noqa: BLE001 - the port may already be gone; nothing left to do with it
                    pass
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if log is not None:
            log.close()


def _report(args, cal, res) -> None:
    """The telemetry line on stdout (and --telemetry), and one line on stderr saying why it stopped."""
    summary = res.telemetry.summary()
    summary.update(reason=res.reason, rested=res.rested, released=res.released, dry_run=bool(args.dry_run))
    text = json.dumps(summary, allow_nan=False)  # strict JSON: a NaN here is a bug, and fails loudly
    print(text, flush=True)
    if args.telemetry:
        files.write_text(args.telemetry, text + "\n")
    what = ("ramped to rest and " if res.rested else "did not reach rest, ") + (
        f"released {len(cal.servos)} servo(s)" if res.released else "could NOT release the servos")
    head = f"stream stopped by {res.reason}" if res.reason in ("SIGINT", "SIGTERM") else f"stream stopped: {res.reason}"
    if res.released or res.code == 0:
        print(f"cpgjax: {head}; {what}", file=sys.stderr, flush=True)
    else:
        print(f"cpgjax: {head}", file=sys.stderr, flush=True)


class _LoggedPort:
    """A real port that also logs what is written (``--log`` without ``--dry-run``)."""

    def __init__(self, port, log):
        self._port, self._log, self._t0 = port, log, time.perf_counter()

    def write(self, data):
        self._log.write(f"{time.perf_counter() - self._t0:.6f} {bytes(data).hex()}\n")
        return self._port.write(data)

    def __getattr__(self, name):
        return getattr(self._port, name)
