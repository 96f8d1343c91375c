"""The camera: a device index, a video-stream URL or a video file, read on its own
thread with the palm marker detected in every frame.

``Camera.next(after, timeout)`` gives the first ``Frame`` newer than ``after``.
A source that stops giving frames is *lost*: ``read()`` failing (a stream cut, a
device unplugged, a file at its end) or no frame for ``stall`` s; ``lost`` then
says why, and ``next`` returns None at once. A video file is paced at its own
frame rate (a replay: the frames come as they were filmed). ``on_frame(frame,
rgb)`` (the preview) runs on the reader thread for every frame.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Callable, NamedTuple

import numpy as np

from cpgjax.errors import InputError
from cpgjax.vision import marker

OPEN_TIMEOUT_S = 10.0  # s OpenCV may take to open a stream (FFmpeg's own open timeout)
# s a read may block (FFmpeg's read timeout): ``close`` waits this long for the reader thread, which must
# not be left inside FFmpeg when the interpreter exits (that aborts the process).
READ_TIMEOUT_S = 5.0


class Frame(NamedTuple):
    seq: int  # 1, 2, ... in arrival order
    t: float  # time.monotonic() at arrival
    uv: tuple | None  # the marker (u, v), px, or None: not found
    size: tuple  # (width, height)


def kind_of(source: str) -> str:
    """'index', 'url' or 'file' (what ``--camera`` names)."""
    s = str(source).strip()
    if s.isdigit():
        return "index"
    if "://" in s:
        return "url"
    return "file"


def open_capture(source: str):
    """The opened ``cv2.VideoCapture`` of ``source``, or a one-line InputError."""
    import cv2  # OpenCV only when a camera is opened

    kind = kind_of(source)
    if kind == "file" and not os.path.isfile(source):
        raise InputError(f"--camera {source!r}: no such video file (give a device index like 0, a stream URL, or a video file)")
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(OPEN_TIMEOUT_S * 1000), cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(READ_TIMEOUT_S * 1000)]
    cap = cv2.VideoCapture(int(source) if kind == "index" else source, cv2.CAP_ANY, params)
    if not cap.isOpened():
        raise InputError(f"--camera {source!r}: OpenCV cannot open it (check the device index, that the stream runs, or the file's format)")
    return cap


class Camera:
    """The reader thread over an opened capture (see the module's docstring)."""

    def __init__(self, cap, detector: marker.Detector, *, kind: str = "url", stall: float = 3.0,
                 on_frame: Callable | None = None):
        import cv2  # OpenCV only when a camera runs

        self.cap, self.det, self.stall, self.on_frame = cap, detector, float(stall), on_frame
        fps = cap.get(cv2.CAP_PROP_FPS) if kind == "file" else 0.0
        self.period = 1.0 / fps if fps and fps > 0 else 0.0
        self.cond = threading.Condition()
        self.latest: Frame | None = None
        self.lost: str | None = None
        self.frames = 0
        self._quit = False
        self._t_last = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="cpgjax-camera", daemon=True)

    def start(self) -> "Camera":
        self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._quit:
            try:
                ok, bgr = self.cap.read()
            except Exception as e:  # noqa: BLE001 - a backend failure is a lost camera, said in one line
                ok, bgr = False, f"{type(e).__name__}: {e}"
            if not ok or bgr is None or getattr(bgr, "ndim", 0) != 3:
                why = bgr if isinstance(bgr, str) else "the source gave no more frames (stream cut, device gone or end of the file)"
                self._lose(why)
                return
            if self.period:
                next_t += self.period
                time.sleep(max(0.0, next_t - time.monotonic()))
            rgb = bgr[:, :, ::-1]
            uv = marker.detect(rgb, self.det)
            now = time.monotonic()
            with self.cond:
                self.frames += 1
                self.latest = Frame(self.frames, now, uv, (bgr.shape[1], bgr.shape[0]))
                self._t_last = now
                self.cond.notify_all()
            if self.on_frame is not None:
                self.on_frame(self.latest, bgr)

    def _lose(self, why: str) -> None:
        with self.cond:
            if self.lost is None:
                self.lost = why
            self.cond.notify_all()

    def next(self, after: int, timeout: float) -> Frame | None:
        """The newest frame with ``seq > after``, waiting up to ``timeout`` s; None if none came
        (``lost`` is set when the source is gone or stalled past ``stall`` s)."""
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                if self.lost is not None:
                    return None
                if self.latest is not None and self.latest.seq > after:
                    return self.latest
                now = time.monotonic()
                if now - self._t_last > self.stall:
                    self.lost = f"no frame for {self.stall:g} s (the stream stalled or the camera hangs)"
                    return None
                if now >= end:
                    return None
                self.cond.wait(min(end - now, 0.05))

    def close(self) -> None:
        """Stop reading; the capture is released when the thread is not stuck in a read (a stall)."""
        self._quit = True
        self._thread.join(timeout=READ_TIMEOUT_S + 1.0)
        if not self._thread.is_alive():
            self.cap.release()
