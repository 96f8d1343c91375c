"""Has the picture settled? The strings swing after every move, so a move is
judged only once the marker's successive positions agree.

A ``Settler`` is fed (time, marker) readings of the frames that came after a
move. Readings in the first ``dead`` s after the move do not count (the servo's
and the camera's latency: frames that old still show the pose before the move).
It settles once the readings of the last ``window`` s (and at least the last
``frames``, from a run of readings at least that long) all lie within ``tol`` px of
their mean; the reading is then that mean. The window spans a good part of a
swing: a few frames near a turning point of the swing look still, a whole
window does not. A frame without the marker breaks the run and restarts the
timeout (a hand over the marker is waited out, not judged). After ``timeout`` s
it gives up and takes the latest reading (``settled`` False): a puppet that never
stops swinging still gets judged, and the log says so. Pure: no clock, no camera.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class SettleConfig(NamedTuple):
    tol: float = 0.5  # px: the readings of a settled window lie this close to their mean
    window: float = 0.5  # s of successive readings that must agree
    frames: int = 4  # ... and at least this many of them
    dead: float = 0.35  # s after the move before a reading counts (servo + camera latency)
    timeout: float = 4.0  # s after the move (or the marker's last absence): judge the latest reading, unsettled


class Verdict(NamedTuple):
    uv: np.ndarray  # [2] the marker, px
    settled: bool  # False: the timeout's latest reading
    t: float  # time of the reading that decided


class Settler:
    """Readings of one move; ``feed`` returns a ``Verdict`` once it is decided, else None."""

    def __init__(self, config: SettleConfig, t_move: float):
        self.c, self.t0 = config, float(t_move)
        self.run: list = []  # (t, uv) since the dead time or the marker's last absence
        self.t_gap = self.t0  # the timeout runs from the move, or from the last frame without the marker

    def feed(self, t: float, uv) -> Verdict | None:
        t = float(t)
        if t - self.t0 < self.c.dead:
            return None
        if uv is None:
            self.run.clear()
            self.t_gap = t
            return None
        self.run.append((t, np.asarray(uv, np.float64)))
        if t - self.run[0][0] >= self.c.window and len(self.run) >= self.c.frames:
            n = max(self.c.frames, sum(s >= t - self.c.window for s, _ in self.run))
            recent = np.asarray([p for _, p in self.run[-n:]])
            mean = recent.mean(0)
            if np.linalg.norm(recent - mean, axis=1).max() <= self.c.tol:
                return Verdict(mean, True, t)
        if t - self.t_gap >= self.c.timeout:
            return Verdict(self.run[-1][1], False, t)
        return None
