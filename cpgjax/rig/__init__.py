"""The hardware-in-the-loop rig: the simulated marionette behind real serial
bytes and a real video stream, for people (and tests) without a puppet.

``servos``: the emulated Maestro on a pty and the pulse -> spool map (and the
``servos.toml`` it writes); ``physics``: CPU MuJoCo paced to the wall clock;
``camera``: the puppet's camera rendered and JPEG-encoded; ``stream``: the
MJPEG server on 127.0.0.1; ``rig``: all of it as a context manager
(``Rig``); ``cli``: ``cpgjax rig``.

The names below load ``cpgjax.rig.rig`` (and with it MuJoCo, MJX and OpenCV)
on first use, so the ``cpgjax`` command line does not pay for them in
commands that never start a rig.
"""
import importlib

__all__ = ["Rig", "RigConfig", "default_config"]


def __getattr__(name):
    if name == "Rig":
        return importlib.import_module("cpgjax.rig.rig").Rig
    if name in __all__:
        return getattr(importlib.import_module("cpgjax.rig.config"), name)
    raise AttributeError(f"module 'cpgjax.rig' has no attribute {name!r}")
