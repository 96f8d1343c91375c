"""The rig's camera: the puppet's ``front`` camera rendered on CPU MuJoCo at
a stated rate (wall-clock frames per second), JPEG-encoded once per frame
and handed to the stream's ``FrameHub``.

The GL context belongs to the thread that made it, so the renderer is
opened, used and closed on the camera thread; ``ready`` is set once it is
open (or ``error`` says why it could not be). The scene is copied from the
physics under its lock (``update_scene``, well under a millisecond) and
rendered outside it, so the physics never waits for a frame. Frame slots
missed because a render ran long are skipped, counted (``missed``) and
reported through ``warn``: the stream never falls behind the clock.

Rendering is the rig's one heavy load, so the camera thread runs at a lower
CPU priority (``NICE``): where the host under test shares the machine, its
stream and the emulated servos' replies keep their timing and the camera
drops frames instead (counted, as any missed slot).
"""
from __future__ import annotations

import os
import threading
import time
from typing import Callable, NamedTuple

import cv2
import mujoco
import numpy as np

from cpgjax.marionette import puppet
from cpgjax.rig.physics import WARN_EVERY, Physics

HIDDEN_GROUP = 3  # a geom group the renderer does not draw by default
WINDOW = 2.0  # s of wall time over which missed frame slots are judged
MISSED_WARN = 0.1  # warn when more than this share of a window's slots was missed
NICE = 10  # how much lower the camera thread's CPU priority is than the rig's


def _yield_cpu() -> None:
    """Lower this thread's CPU priority by ``NICE`` (Linux: per thread); where the OS refuses, leave it."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + NICE))
    except (OSError, AttributeError):  # no per-thread priorities here (not Linux), or not allowed
        pass


class FrameInfo(NamedTuple):
    seq: int  # 1, 2, ... in render order
    sim_time: float  # s, the physics time the frame shows
    wall_time: float  # time.monotonic() the scene was taken
    marker_uv: tuple  # the marker's exact pixel in that frame (ground truth), (u, v)
    marker_shown: bool  # False while the marker is covered


class Cover:
    """Hides the marker geom (moves it to a group the renderer skips) until a wall time."""

    def __init__(self, m: mujoco.MjModel, geom: str = puppet.MARKER_SITE):
        self.geom = m.geom(geom).id
        self.group = int(m.geom_group[self.geom])
        self.until = 0.0

    def apply(self, m: mujoco.MjModel, now: float) -> bool:
        """Set the geom's group for ``now``; True if the marker is shown."""
        shown = now >= self.until
        m.geom_group[self.geom] = self.group if shown else HIDDEN_GROUP
        return shown


class Camera(threading.Thread):
    def __init__(self, physics: Physics, publish: Callable, *, fps: float, quality: int, cover: Cover,
                 warn: Callable[[str], None], paused: Callable[[], bool] = lambda: False, on_fail: Callable[[], None] = lambda: None):
        super().__init__(name="rig-camera", daemon=True)
        self.physics, self.publish, self.cover, self.warn, self.paused = physics, publish, cover, warn, paused
        self.on_fail = on_fail  # called when a render fails mid-run (the stream should end, not freeze)
        self.period = 1.0 / float(fps)
        self.params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        self.ready = threading.Event()
        self.error: str | None = None
        self._halt = threading.Event()
        self.rendered = 0
        self.missed = 0
        self.render_ms: list[float] = []
        self.started = None  # time.monotonic() of the first frame slot
        self._last_warn = -1e9

    def run(self):
        _yield_cpu()
        m = self.physics.m
        w, h = puppet.camera_size(m)
        try:
            r = mujoco.Renderer(m, h, w)
        except Exception as e:  # noqa: BLE001 - a missing GL backend surfaces as assorted errors
            self.error = (f"cannot open a MuJoCo renderer ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                          "set MUJOCO_GL=egl or MUJOCO_GL=osmesa and install its libraries (see README)")
            self.ready.set()
            return
        try:
            self.ready.set()
            self._loop(r)
        except Exception as e:  # noqa: BLE001 - a GL or encoder failure mid-run: say so and end the stream
            self.error = f"the camera stopped ({type(e).__name__}: {e})"
            self.warn(f"rig: {self.error}; its stream ends")
            self.on_fail()
        finally:
            r.close()

    def _loop(self, r: mujoco.Renderer) -> None:
        due = window = self.started = time.monotonic()
        slots = missed = 0  # in the current window
        while not self._halt.is_set():
            wait = due - time.monotonic()
            if wait > 0 and self._halt.wait(wait):
                break
            if not self.paused():
                self._frame(r)
            due += self.period
            slots += 1
            now = time.monotonic()
            if now - due > self.period:
                skipped = int((now - due) / self.period)
                self.missed += skipped
                missed += skipped
                slots += skipped
                due += skipped * self.period
            if now - window >= WINDOW:
                if missed > MISSED_WARN * slots:
                    self._report_missed(missed, slots)
                window, slots, missed = now, 0, 0

    def _frame(self, r: mujoco.Renderer) -> None:
        m, d = self.physics.m, self.physics.d
        t0 = time.monotonic()
        with self.physics.lock:
            shown = self.cover.apply(m, t0)
            r.update_scene(d, puppet.CAMERA)
            uv = puppet.project_marker(m, d)
            sim_time = float(d.time)
        rgb = r.render()
        ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), self.params)
        self.rendered += 1
        self.render_ms.append((time.monotonic() - t0) * 1e3)
        if len(self.render_ms) > 2000:
            del self.render_ms[:-1000]
        if ok:
            self.publish(jpeg.tobytes(), FrameInfo(self.rendered, sim_time, t0, (float(uv[0]), float(uv[1])), shown))

    def _report_missed(self, missed: int, slots: int) -> None:
        now = time.monotonic()
        if now - self._last_warn >= WARN_EVERY:
            self._last_warn = now
            self.warn(f"rig: the camera missed {missed} of {slots} frame slots at {1 / self.period:g} fps in the last "
                      f"{WINDOW:g} s ({self.missed} in all; a render took longer than a frame): the host cannot keep up; "
                      "try a lower --fps or --size")

    def stats(self) -> dict:
        wall = None if self.started is None else time.monotonic() - self.started
        return {"frames_rendered": self.rendered, "frames_missed": self.missed, "fps_rendered": self.rendered / wall if wall else None,
                "render_ms_p50": float(np.median(self.render_ms)) if self.render_ms else None}

    def stop(self):
        self._halt.set()
        if self.is_alive():
            self.join(timeout=5)
