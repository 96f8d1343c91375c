"""How well `cpgjax rig` keeps up on this host: frames per second a client receives, the
real-time factor the physics keeps, and the serial -> motion latency a client sees.

The rig runs as its own process (`python -m cpgjax.cli rig`), as it would beside a host
program; this script is the host: it reads the camera with cv2.VideoCapture and writes
Maestro bytes with pyserial.

    python benchmarks/rig_throughput.py [--fps 15,20,30] [--seconds 10] [--trials 6] [--size 640x480]

Per fps (at --size): frames received per second by one client reading the whole time, the rig's own
summary (real-time factor, slips, frame slots missed). Latency (at the first fps): a Set
Multiple Targets write (at 640x480) to the first frame read whose tracked marker is 3 px or more off
its settled place, over --trials moves between two arm poses; then the same moves on a rig
in this process, timed on the exact marker pixel, to split that into the physics' share
and the camera's.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import serial

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from cpgjax.hardware import maestro as ms  # noqa: E402
from cpgjax.vision import marker  # noqa: E402

RED = np.array((0.85, 0.05, 0.05)) * 255
VGA = "640x480"  # latency is measured at the seed's VGA: the default marker detector wants its ~250 marker pixels
POSES_US = ((1280.0, 1600.0), (1440.0, 1880.0))  # two left-arm poses, µs on channels 0, 1 (0.07/0.15 m and 0.11/0.22 m)


def start_rig(fps: float, size: str, seconds: float):
    p = subprocess.Popen([sys.executable, "-m", "cpgjax.cli", "rig", "--fps", str(fps), "--size", size, "--seconds", str(seconds)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = dict(p.stdout.readline().strip().split(": ", 1) for _ in range(3))
    return p, lines["device"].split(":", 1)[1], lines["camera"]


def stop_rig(p) -> str:
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=30)
    return err.strip().splitlines()[-1] if err.strip() else ""


def detect(frame):
    return marker.detect(frame[..., ::-1], RED)


def throughput(fps: float, size: str, seconds: float) -> dict:
    p, _, url = start_rig(fps, size, seconds + 30)
    try:
        cap = cv2.VideoCapture(url)
        cap.read()
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            ok, _ = cap.read()
            if not ok:
                break
            n += 1
        received = n / (time.monotonic() - t0)
        cap.release()
    finally:
        summary = stop_rig(p)
    rt = re.search(r"physics at ([\d.]+)x real time \(asked [\d.]+x; (\d+) slip", summary)
    missed = re.search(r"camera (\d+) frames \(([\d.]+) fps, (\d+) slots missed\)", summary)
    return {"fps": fps, "received_fps": received, "realtime_factor": float(rt.group(1)) if rt else None,
            "slips": int(rt.group(2)) if rt else None, "rendered": int(missed.group(1)) if missed else None,
            "missed": int(missed.group(3)) if missed else None, "summary": summary}


def _settled(cap, timeout=6.0):
    """Read until the tracked marker has stayed within 1 px for 0.5 s; its place."""
    last, since, t_end = None, time.monotonic(), time.monotonic() + timeout
    while time.monotonic() < t_end:
        ok, f = cap.read()
        uv = detect(f) if ok else None
        if uv is None:
            continue
        uv = np.array(uv)
        if last is None or np.abs(uv - last).max() > 1.0:
            since = time.monotonic()
        last = uv
        if time.monotonic() - since > 0.5:
            return last
    raise RuntimeError("the marker did not settle")


def latency(fps: float, size: str, trials: int) -> list[float]:
    p, pty, url = start_rig(fps, size, 600)
    out = []
    try:
        cap = cv2.VideoCapture(url)
        with serial.Serial(pty, timeout=0.1) as port:
            for k in range(trials + 1):
                pose = POSES_US[k % 2]
                base = _settled(cap)
                t_write = time.monotonic()
                port.write(ms.set_multiple_targets(0, [int(round(4 * x)) for x in pose]))
                while True:
                    ok, f = cap.read()
                    uv = detect(f) if ok else None
                    if uv is not None and np.abs(np.array(uv) - base).max() >= 3.0:
                        break
                if k:  # the first move starts from the idle pose, not one of the two
                    out.append(time.monotonic() - t_write)
        cap.release()
    finally:
        stop_rig(p)
    return out


def truth_latency(trials: int) -> tuple[list[float], dict]:
    """The same moves on a rig in this process, timed on the exact marker pixel (no camera in the way)."""
    from cpgjax.rig import Rig  # MuJoCo loads with it: the subprocess parts above do not need it here

    out = []
    with Rig() as r, serial.Serial(r.pty_path, timeout=0.1) as port:
        for k in range(trials + 1):
            time.sleep(2.5)  # settled (the strings swing about a second)
            base = r.marker_uv()
            t_write = time.monotonic()
            port.write(ms.set_multiple_targets(0, [int(round(4 * x)) for x in POSES_US[k % 2]]))
            while np.abs(r.marker_uv() - base).max() < 3.0:
                time.sleep(0.001)
            if k:
                out.append(time.monotonic() - t_write)
        return out, r.stats()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fps", default="15,20,30")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    rates = [float(x) for x in args.fps.split(",")]
    print(f"rig at {args.size}, one client reading every frame, {args.seconds:g} s per rate ({os.cpu_count()} CPUs)")
    for fps in rates:
        r = throughput(fps, args.size, args.seconds)
        print(f"  asked {fps:g} fps: received {r['received_fps']:.1f} fps; rendered {r['rendered']}, slots missed {r['missed']}; "
              f"physics {r['realtime_factor']}x real time, {r['slips']} slip(s)")
    lat = np.array(latency(rates[0], VGA, args.trials)) * 1e3
    print(f"  serial write -> first client frame with the marker moved >= 3 px, at {VGA} and {rates[0]:g} fps over {len(lat)} moves: "
          f"median {np.median(lat):.0f} ms, min {lat.min():.0f} ms, max {lat.max():.0f} ms")
    truth, st = truth_latency(args.trials)
    truth = np.array(truth) * 1e3
    print(f"    of which: serial write -> first physics step on the new positions median {st['serial_to_step_ms_p50']:.1f} ms "
          f"(max {st['serial_to_step_ms_max']:.1f}); write -> exact marker moved >= 3 px median {np.median(truth):.0f} ms "
          f"(min {truth.min():.0f}, max {truth.max():.0f}): the spool's slew and the arm's own dynamics")
    return 0


if __name__ == "__main__":
    sys.exit(main())
