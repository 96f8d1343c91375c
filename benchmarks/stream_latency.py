"""Streamer timing against a pty emulator (issue 4 targets).

    taskset -c 1 .venv/bin/python benchmarks/stream_latency.py --device maestro --rate 200 --ticks 10000

The emulator runs in its own process (as a real controller is its own
device), on a pseudo-terminal opened by pyserial like a real port. The stream
plays a stand-in model (random-weight maps, Hopf base, ``--dim`` joints) for
``--ticks`` / ``--rate`` seconds of wall time, then ramps to rest and
releases. Reported: tick lateness p50/p99/max, CPG step compute, write time,
whole-tick work, overruns, achieved rate, the degraded flag, and lost packets
= target packets sent - target packets the emulator parsed (plus any
protocol/CRC error it logged). Targets: p99 lateness < 1 ms, CPG compute
< 100 µs, zero lost packets, not degraded.

``--backend jax`` forces the jitted JAX step (on a GPU host, JAX's default
device is used, so the same command measures the GPU dispatch).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import tomllib

import serial

from cpgjax import files
from cpgjax.hardware import calibration as calib
from cpgjax.hardware import demo, streamer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", choices=("maestro", "dynamixel"), default="maestro")
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--ticks", type=int, default=10000)
    ap.add_argument("--dim", type=int, default=8, help="CPG joints = servos (8 as on the seed's marionette)")
    ap.add_argument("--width", type=int, default=64, help="hidden width of f1 and f2")
    ap.add_argument("--method", choices=("euler", "rk4"), default="euler")
    ap.add_argument("--backend", choices=("auto", "numpy", "jax"), default="auto")
    ap.add_argument("--spin", type=float, default=0.0003, help="s busy-waited before each deadline")
    ap.add_argument("--realtime", type=int, default=0, metavar="PRIO", help="SCHED_FIFO priority of the loop (0 = off)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    if args.json:
        files.check_output(args.json, "--json")

    model = demo.toy_model(args.dim, 1.0, width=args.width)
    text = calib.template(model, args.device)
    cal = calib.parse(tomllib.loads(text), "template")
    if args.device == "dynamixel":
        cmd = [sys.executable, "-m", "cpgjax.hardware.emulator", "dynamixel", "--ids", ",".join(str(s.channel) for s in cal.servos)]
        baud = 1_000_000
    else:
        cmd = [sys.executable, "-m", "cpgjax.hardware.emulator", "maestro"]
        baud = 115200
    emu = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = emu.stdout.readline().strip()
        if not path:
            print("emulator did not start: " + emu.stderr.read(), file=sys.stderr)
            return 1
        port = serial.Serial(path, baudrate=baud, timeout=0, write_timeout=0.5)
        cfg = streamer.StreamConfig(rate=args.rate, duration=args.ticks / args.rate, method=args.method,
                                    backend=args.backend, spin=args.spin, warmup_ticks=0,
                                    realtime=args.realtime)
        t0 = time.perf_counter()
        res = streamer.run(model, cal, port, cfg)
        wall = time.perf_counter() - t0
        time.sleep(0.2)  # let the emulator parse the last bytes
        port.close()
    finally:
        emu.send_signal(signal.SIGINT)
        try:
            _, err = emu.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            emu.kill()
            _, err = emu.communicate()
    state = json.loads(err.strip().splitlines()[-1])
    tel = res.telemetry
    received = state["target_packets"] if args.device == "maestro" else state["sync_writes"]
    errors = state.get("error_log", []) or state.get("bad_packets", [])
    # The handshake sends no target packets on a Maestro; the release is one more.
    expected = tel.packets + (1 if args.device == "maestro" else 0)
    out = tel.summary()
    out.update(device=args.device, rate=args.rate, ticks_requested=args.ticks, dim=args.dim, width=args.width,
               method=args.method, wall_s=wall, reason=res.reason, released=res.released, emulator_released=state["released"],
               packets_received=received, packets_expected=expected, lost_packets=expected - received,
               device_errors=len(errors), cpu=os.sched_getaffinity(0).__len__())
    print(json.dumps(out, indent=1, allow_nan=False))
    lat99, cpu99 = out["lateness_us"]["p99"], out["compute_us"]["p99"]  # None when no tick was recorded
    ok = (lat99 is not None and lat99 < 1000 and cpu99 is not None and cpu99 < 100 and out["lost_packets"] == 0
          and out["device_errors"] == 0 and not out["degraded"])
    n = lambda v: "-" if v is None else f"{v:.0f}"  # noqa: E731 - None: no tick was recorded
    print(f"\n{args.device} {args.rate:g} Hz x {tel.ticks} ticks ({tel.backend} {args.method}, D={args.dim}, width {args.width}, "
          f"{'SCHED_FIFO' if tel.realtime else 'normal scheduling'}): "
          f"lateness p50 {n(out['lateness_us']['p50'])} / p99 {n(lat99)} / max {n(out['lateness_us']['max'])} µs; "
          f"CPG p50 {n(out['compute_us']['p50'])} / p99 {n(cpu99)} µs; "
          f"write p99 {n(out['write_us']['p99'])} µs; work p99 {n(out['work_us']['p99'])} µs; overruns {tel.overruns}; "
          f"achieved {n(out['achieved_hz'])} Hz{' (DEGRADED)' if out['degraded'] else ''}; "
          f"lost {out['lost_packets']}; device errors {out['device_errors']} -> {'PASS' if ok else 'FAIL'}")
    if args.json:
        files.write_text(args.json, json.dumps(out, indent=1, allow_nan=False) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
