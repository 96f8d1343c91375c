"""A 10-DoF string marionette in MuJoCo/MJX after the seed's Hootan.

``puppet``: the MJCF asset, camera model, exact marker projection, rendering.
``env``: pure MJX ``reset``/``step``/``observe`` and the plain-MuJoCo twin.

Rendering needs an OpenGL backend chosen before MuJoCo loads it: EGL (a GPU, or
Mesa's software rasteriser on a CPU) unless the user set ``MUJOCO_GL``.
"""
import contextlib
import io
import os

os.environ.setdefault("MUJOCO_GL", "egl")
# mujoco.mjx prints notes about its optional Warp backend on import ("Failed to import
# warp") where warp-lang is absent; stdout carries our JSON reports: swallow them.
# (EnvConfig(impl="warp") checks for Warp itself and says how to install it.)
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    from mujoco import mjx  # noqa: F401

from cpgjax.marionette.env import Env, EnvConfig, State, default_config, make, mj_replay, mj_reset_to, set_mentor, setpoints
from cpgjax.marionette.puppet import (ASSET, LEFT, LEFT_ARM, LIMBS, RIGHT, RIGHT_ARM, SERVOS, FrameRenderer, Limb, load, marker_visibility,
                                      project, project_marker, project_markers, render)

__all__ = [
    "Env", "EnvConfig", "State", "default_config", "make", "mj_replay", "mj_reset_to", "set_mentor", "setpoints",
    "ASSET", "LEFT", "LEFT_ARM", "LIMBS", "RIGHT", "RIGHT_ARM", "SERVOS", "FrameRenderer", "Limb", "load", "marker_visibility",
    "project", "project_marker", "project_markers", "render",
]
