"""Filming the imitator while ``cpgjax stream`` plays the CPG: every camera frame (in a temporary
Motion-JPEG AVI), its arrival time and the marker found in it; every tick's time and commands.

The camera's frames come when they come (a network camera, a loaded host); the comparison with the
mentor needs a path sampled uniformly in the puppet's time. ``grid`` gives the sample times (the
mentor's rate, over the CPG's playing, the wall clock scaled by the rig's time factor); ``resample``
interpolates the marker onto them and says which frame each sample shows (the newest one that had
arrived), so ``imitator.mp4`` is that frame at every sample: a video at the mentor's rate in the
puppet's time, as the simulated pipeline films it.
"""
from __future__ import annotations

import os
import time

import numpy as np

from cpgjax.errors import InputError
from cpgjax.live.preview import FrameFile


class Recording:
    """What ``Camera.on_frame`` and ``streamer.run(on_tick=...)`` hand over, kept for the report."""

    def __init__(self, folder: str, fps: float = 15.0, clock=time.monotonic):
        self.avi = os.path.join(folder, ".camera-recording.avi")
        self.clock = clock
        self.times: list = []  # arrival time of every frame (the camera's clock: time.monotonic)
        self.uv: list = []  # (u, v) or None per frame
        self.ticks: list = []  # (time, tick slot, servo commands) per stream tick
        self.size = None
        self.out = FrameFile(self.avi, fps)

    def on_frame(self, frame, bgr) -> None:
        if self.out.write(bgr, frame.size):
            self.size = tuple(frame.size)
            self.times.append(frame.t)
            self.uv.append(frame.uv)

    def on_tick(self, k: int, q_cmd) -> None:
        self.ticks.append((self.clock(), int(k), np.array(q_cmd, np.float64)))

    def close(self) -> None:
        self.out.close()

    def remove(self) -> None:
        if os.path.exists(self.avi):
            os.remove(self.avi)


def playing(ticks: list, motion_ticks: int | None):
    """(first, last) wall time of the ticks that played the CPG: the first ``motion_ticks`` (None: all; the
    others are the ramp to rest)."""
    times = [t for t, _, _ in ticks[:motion_ticks]]
    if len(times) < 2:
        raise InputError("the stream played too few ticks to film: give a longer --duration")
    return times[0], times[-1]


def caught_up(ticks: list, bound) -> float:
    """Wall time of the first tick from which no servo's command moved by its slew ``bound`` [N] (per tick): the
    stream's ramp from where the servos were onto the CPG is over (the CPG itself slews below the bound)."""
    q = np.asarray([x[2] for x in ticks])
    step = np.abs(np.diff(q, axis=0))
    limited = np.flatnonzero(np.any(step >= 0.99 * np.asarray(bound), axis=1))
    first = 0 if len(limited) == 0 else int(limited[0])
    # the ramp is the first run of slew-limited ticks; later ones (a fast stretch of the CPG) do not count
    run = first
    while run + 1 < len(step) and np.any(step[run + 1] >= 0.99 * np.asarray(bound)):
        run += 1
    return ticks[min(run + 1, len(ticks) - 1)][0] if len(limited) else ticks[0][0]


def grid(t0: float, t1: float, rate: float, factor: float) -> np.ndarray:
    """Wall times of samples every 1/``rate`` s of the puppet's time (``factor`` puppet s per wall s) in [t0, t1]."""
    n = int(np.floor((t1 - t0) * factor * rate)) + 1
    return t0 + np.arange(n) / (rate * factor)


def resample(times, uv, at: np.ndarray, max_missing: float = 0.25):
    """The marker [len(at), 2] at the wall times ``at`` (linear between the frames it was found in) and,
    per sample, the index of the newest frame that had arrived by then."""
    t = np.asarray(times, np.float64)
    if len(t) < 2:
        raise InputError(f"the camera gave {len(t)} frame(s) while the CPG played: check --camera and that it runs")
    found = np.array([p is not None for p in uv])
    inside = (t >= at[0]) & (t <= at[-1])
    if not found[inside].any():
        raise InputError("no marker found in any frame filmed while the CPG played: check --marker-rgb / --marker-samples "
                         "and that the marker is in the picture")
    missing = 1.0 - found[inside].mean()
    if missing > max_missing:
        raise InputError(f"the marker is missing from {missing:.0%} of the frames filmed while the CPG played (at most "
                         f"{max_missing:.0%} allowed): light it, keep it in the picture")
    pts = np.asarray([p for p in uv if p is not None], np.float64)
    out = np.stack([np.interp(at, t[found], pts[:, i]) for i in range(2)], 1)
    idx = np.clip(np.searchsorted(t, at, side="right") - 1, 0, len(t) - 1)
    return out, idx


def commands_at(ticks: list, at: np.ndarray, columns) -> np.ndarray:
    """The servo commands ``columns`` of the ticks, linearly at the wall times ``at`` [len(at), len(columns)]."""
    t = np.asarray([x[0] for x in ticks])
    q = np.asarray([x[2] for x in ticks])[:, list(columns)]
    return np.stack([np.interp(at, t, q[:, i]) for i in range(q.shape[1])], 1)


def write_video(avi: str, frame_index: np.ndarray, out_path: str, fps: float) -> int:
    """``out_path`` (mp4) showing frame ``frame_index[j]`` of ``avi`` as its j-th frame; returns the frames written."""
    import cv2  # OpenCV only when a video is written

    from cpgjax.imitation.video import VideoWriter  # MuJoCo loads with it: only when a video is written

    cap = cv2.VideoCapture(avi)
    writer, i, bgr, n = None, -1, None, 0
    try:
        for want in frame_index:
            while i < want:
                ok, nxt = cap.read()
                if not ok:
                    break
                bgr, i = nxt, i + 1
            if bgr is None:
                continue
            if writer is None:
                writer = VideoWriter(out_path, fps, (bgr.shape[1], bgr.shape[0]))
            writer.write(bgr[:, :, ::-1])
            n += 1
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        cap.release()
    if writer is not None:
        writer.close()
    return n
