"""Imitation by looking: babbling-based hand-eye coordination (seed, Section III).

The names below load ``cpgjax.imitation.babbling`` (and with it MuJoCo and MJX)
on first use, so the ``cpgjax`` command line does not pay for them in commands
that never imitate.
"""
import importlib

__all__ = ["BabbleConfig", "BabbleLog", "InverseModel", "babble", "default_config", "fit_inverse", "interesting",
           "path_size", "predict", "reprojection", "resample_closed"]


def __getattr__(name):
    if name in __all__:
        return getattr(importlib.import_module("cpgjax.imitation.babbling"), name)
    raise AttributeError(f"module 'cpgjax.imitation' has no attribute {name!r}")
