"""The rig's physics: CPU MuJoCo stepping the marionette on its own thread,
paced to the wall clock times a time factor.

Each physics step reads the emulated servos' positions, maps them to spool
lengths (``servos.spool_lengths``) and moves each spool's setpoint toward
its length at most the env's servo speed (the same slew as the simulated
demo), then ``mj_step``. The clock is honest: step k is due at wall time
anchor + k dt / time_factor. A late thread catches up by stepping the steps
it owes; falling more than ``max_lag`` seconds (wall clock) behind, it gives
that time up (a *slip*: counted, added to ``slipped_s`` and reported through
``warn``) rather than drifting silently.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import mujoco
import numpy as np

from cpgjax.marionette import env as menv
from cpgjax.rig import servos as rs

WARN_EVERY = 5.0  # s of wall time between two warnings of the same kind


def settle(m: mujoco.MjModel, d: mujoco.MjData, lengths, seconds: float, servo_speed: float) -> np.ndarray:
    """Reel from the slack hanging pose to spool ``lengths`` at the servo speed and settle for ``seconds``
    (simulated). Returns the setpoints reached."""
    sp = np.zeros(m.nu)
    max_delta = servo_speed * m.opt.timestep
    for _ in range(max(1, round(seconds / m.opt.timestep))):
        sp = menv.slew(sp, lengths, max_delta, xp=np)
        d.ctrl[:] = sp
        mujoco.mj_step(m, d)
    return sp


class Physics(threading.Thread):
    """Owns ``data`` (read it under ``lock``); ``stats()`` says how well it kept time."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData, maestro: rs.RigMaestro, smap: rs.ServoMap,
                 setpoint, *, servo_speed: float, time_factor: float, max_lag: float, warn: Callable[[str], None]):
        super().__init__(name="rig-physics", daemon=True)
        self.m, self.d, self.maestro, self.smap = m, d, maestro, smap
        self.lock = threading.Lock()
        self.setpoint = np.array(setpoint, np.float64)
        self.max_delta = servo_speed * m.opt.timestep
        self.time_factor = float(time_factor)
        self.max_lag = float(max_lag)
        self.warn = warn
        self._halt = threading.Event()
        self.steps = 0
        self.slips = 0
        self.slipped_s = 0.0  # simulated seconds given up
        self.wall_start = None
        self.latencies: list[float] = []  # s from a target packet to the first physics step that used it
        self._seen_target = None
        self._last_warn = -1e9

    def run(self):
        dt = self.m.opt.timestep
        per_wall = self.time_factor / dt  # steps due per wall second
        self.wall_start = anchor = time.monotonic()
        done = 0  # steps since the anchor
        while not self._halt.is_set():
            now = time.monotonic()
            due = int((now - anchor) * per_wall) - done
            if due <= 0:
                self._halt.wait(min(0.005, (done + 1 - (now - anchor) * per_wall) / per_wall))
                continue
            if due / per_wall > self.max_lag:
                self._slip(due - 1, dt, now)
                done += due - 1
                due = 1
            self._step(min(due, 20))
            done += min(due, 20)

    def _slip(self, steps: int, dt: float, now: float) -> None:
        self.slips += 1
        self.slipped_s += steps * dt
        if now - self._last_warn >= WARN_EVERY:
            self._last_warn = now
            self.warn(f"rig: the physics fell {steps * dt / self.time_factor:.2f} s behind {self.time_factor:g}x real time and "
                      f"skipped {steps * dt:.2f} simulated s ({self.slips} slip(s), {self.slipped_s:.2f} s in all): the host cannot keep up; try a lower --time-factor or --fps")

    def _step(self, n: int) -> None:
        positions, stamp = self.maestro.snapshot()
        lengths = rs.spool_lengths(self.smap, positions)
        with self.lock:
            for _ in range(n):
                self.setpoint = menv.slew(self.setpoint, lengths, self.max_delta, xp=np)
                self.d.ctrl[:] = self.setpoint
                mujoco.mj_step(self.m, self.d)
            self.steps += n
        if stamp is not None and stamp != self._seen_target:
            self._seen_target = stamp
            self.latencies.append(time.monotonic() - stamp)
            if len(self.latencies) > 2 * rs.KEEP_HISTORY:
                del self.latencies[: -rs.KEEP_HISTORY]

    def stats(self) -> dict:
        """Simulated and wall seconds, the real-time factor kept (simulated / wall), slips."""
        wall = 0.0 if self.wall_start is None else time.monotonic() - self.wall_start
        sim = self.steps * self.m.opt.timestep
        return {"sim_s": sim, "wall_s": wall, "time_factor": self.time_factor,
                "realtime_factor": sim / wall if wall > 0 else None, "slips": self.slips, "slipped_s": self.slipped_s,
                "serial_to_step_ms_p50": _ms(self.latencies, 50), "serial_to_step_ms_max": _ms(self.latencies, 100)}

    def stop(self):
        self._halt.set()
        if self.is_alive():
            self.join(timeout=5)


def _ms(values, q):
    return float(np.percentile(values, q) * 1e3) if values else None
