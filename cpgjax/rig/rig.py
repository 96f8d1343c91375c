"""``Rig``: the simulated marionette behind an emulated Maestro on a pty and
an MJPEG camera on 127.0.0.1, as one context manager.

    with Rig(default_config(time_factor=0.5)) as r:
        r.pty_path            # pass as --device maestro:PATH
        r.url                 # cv2.VideoCapture(r.url)
        r.calibration_path    # --calibration PATH
        r.marker_uv()         # the palm marker's exact pixel now (ground truth)
        r.drop_camera(); r.vanish_port(); r.cover_marker(2.0)   # faults

Start order: every setting and the calibration path are checked, the puppet
is settled (its spools at the idle length), the port is bound, then the
Maestro and camera threads start, the first frame is rendered, the physics
starts its clock and the server accepts clients; a failure on the way undoes what was
started. ``close`` (and leaving the ``with``) stops the server (its clients'
threads joined), the camera (its renderer closed on its own thread), the
physics and the pty, and removes a temporary calibration.
"""
from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
import time

import mujoco
import numpy as np

from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet
from cpgjax.rig import servos as rs
from cpgjax.rig.camera import Camera, Cover
from cpgjax.rig.config import LIMB_SERVOS, RigConfig, check, default_config
from cpgjax.rig.physics import Physics, settle
from cpgjax.rig.stream import FrameHub, MjpegServer

FIRST_FRAME_S = 30.0  # s to wait for the renderer to open and the first frame (a cold software GL is slow)


def _warn(line: str) -> None:
    print(f"cpgjax: warning: {line}", file=sys.stderr, flush=True)


def env_config(config: RigConfig) -> menv.EnvConfig:
    """The simulated demo's env settings for the rig's limbs (servos, markers, ranges)."""
    d = menv.default_config()
    limbs = puppet.LIMBS[config.limbs]
    return d._replace(active=LIMB_SERVOS[config.limbs], markers=tuple(limb.marker for limb in limbs),
                      low=tuple(d.low) * len(limbs), high=tuple(d.high) * len(limbs))


def set_size(m: mujoco.MjModel, size) -> None:
    """Render (and project) the camera at ``size`` = (width, height) pixels."""
    w, h = size
    m.cam_resolution[m.camera(puppet.CAMERA).id] = (w, h)
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), w)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), h)


def check_calibration_out(path: str | None) -> str | None:
    """A calibration path the rig may write: a new file, or one the rig wrote before."""
    if path is None:
        return None
    target = files.check_output(path, "calibration", suffixes=(".toml",))
    if os.path.exists(target):
        with open(target, encoding="utf-8", errors="replace") as f:
            first = f.readline()
        if not first.startswith(rs.HEADER):
            raise InputError(f"{path!r} exists and is not a calibration the rig wrote: give a new file name, or remove it")
    return target


class Rig:
    """The rig; see the module's docstring. ``warn(line)`` gets the can't-keep-up lines (default: stderr)."""

    def __init__(self, config: RigConfig | None = None, *, warn=None):
        self.config = check(default_config() if config is None else config)
        self.warn = _warn if warn is None else warn
        self.server = self.camera = self.physics = self.maestro = self.cover = None
        self._tmp = None
        self.calibration_path = None
        self.started_at = None

    # lifecycle ----------------------------------------------------------------
    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def start(self) -> None:
        c = self.config
        target = check_calibration_out(c.calibration_out)
        ecfg = env_config(c)
        m = menv.mj_model(ecfg)
        set_size(m, c.size)
        d = mujoco.MjData(m)
        smap = rs.servo_map(c.pulse_range, m, ecfg)
        setpoint = settle(m, d, np.full(m.nu, smap.off_length), ecfg.reset_time, ecfg.servo_speed)
        hub = FrameHub()
        self.server = MjpegServer(hub, c.port)
        try:
            self.maestro = rs.RigMaestro(serial_timeout=c.serial_timeout)
            self.physics = Physics(m, d, self.maestro, smap, setpoint, servo_speed=ecfg.servo_speed,
                                   time_factor=c.time_factor, max_lag=c.max_lag, warn=self.warn)
            self.cover = Cover(m)
            self.camera = Camera(self.physics, hub.publish, fps=c.fps, quality=c.jpeg_quality, cover=self.cover,
                                 warn=self.warn, paused=lambda: self.server.dropped, on_fail=self.server.drop)
            self.maestro.start()
            self.camera.start()
            self._first_frame(hub)  # the renderer's start-up is heavy: the physics' clock starts after it
            self.physics.start()
            self.server.start()
            self._write_calibration(target, smap, ecfg)
            self.started_at = time.monotonic()
        except BaseException:
            self.close()
            raise

    def _first_frame(self, hub: FrameHub) -> None:
        self.camera.ready.wait(FIRST_FRAME_S)
        if self.camera.error:
            raise InputError(self.camera.error)
        if hub.next(0, timeout=FIRST_FRAME_S) is None:
            raise InputError(f"the rig's camera rendered no frame in {FIRST_FRAME_S:g} s: check MUJOCO_GL and the GL libraries")

    def _write_calibration(self, target, smap, ecfg) -> None:
        ranges = dict(zip(ecfg.active, zip(ecfg.low, ecfg.high)))
        text = rs.calibration_text(smap, LIMB_SERVOS[self.config.limbs], ecfg, lambda s: ranges[s])
        if target is None:
            self._tmp = tempfile.mkdtemp(prefix="cpgjax-rig-")
            target = os.path.join(self._tmp, "servos.toml")
        files.write_text(target, text)
        self.calibration_path = target

    def close(self) -> None:
        """Stop everything that was started (idempotent)."""
        if self.server is not None:
            self.server.close()
        for part in (self.camera, self.physics, self.maestro):
            if part is not None:
                part.stop()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    # what a client needs -------------------------------------------------------
    @property
    def pty_path(self) -> str:
        return self.maestro.port

    @property
    def device(self) -> str:
        return f"maestro:{self.maestro.port}"

    @property
    def url(self) -> str:
        return self.server.url

    def marker_uv(self, site: str = puppet.MARKER_SITE) -> np.ndarray:
        """The marker's exact pixel (u, v) now, from the physics (seen or covered alike)."""
        with self.physics.lock:
            return puppet.project_marker(self.physics.m, self.physics.d, site=site)

    def frame_info(self):
        """The newest rendered frame's ``FrameInfo`` (its time and exact marker pixel)."""
        return self.server.hub.info

    def stats(self) -> dict:
        """How well the rig keeps time: the physics' and the camera's figures, frames served."""
        return {**self.physics.stats(), **self.camera.stats(), "frames_served": self.server.hub.served,
                "camera_dropped": self.server.dropped, "camera_error": self.camera.error, "port_vanished": not self.maestro.connected}

    # faults --------------------------------------------------------------------
    def drop_camera(self) -> None:
        """Camera loss: cut every stream and refuse new connections (for the rest of the run)."""
        self.server.drop()

    def vanish_port(self) -> None:
        """Port loss (a USB cable pulled): the pty closes; the host's next write or read fails.
        The servos hold their last positions."""
        self.maestro.disconnect()

    def cover_marker(self, seconds: float) -> None:
        """Hide the palm marker from the camera for ``seconds`` of wall time (a hand over it)."""
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) or seconds <= 0:
            raise InputError(f"cover time {seconds!r} must be a positive number of seconds")
        self.cover.until = time.monotonic() + float(seconds)
