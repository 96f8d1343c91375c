"""cpgjax: differentiable central pattern generators in JAX.

A base oscillator's limit cycle, bent by a forward map f1 and a backward map
f2 into any closed path in joint space (Ajallooeian et al.'s CPG model), with
margin-augmented training so the basin of attraction is explicit.
"""
import os as _os

# The marionette's camera renders headless; MuJoCo picks its OpenGL backend when it is first
# imported, so choose EGL (GPU, or Mesa's software rasteriser) before any submodule imports it,
# unless the user chose otherwise.
_os.environ.setdefault("MUJOCO_GL", "egl")
# A video FFmpeg cannot read is reported by cpgjax in one line; FFmpeg's own log lines on stderr
# ("moov atom not found") would make that two. Quiet unless the user asked for FFmpeg's logs.
_os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

from cpgjax.cpg import CPGParams, rollout, step, vector_field
from cpgjax.errors import InputError
from cpgjax.model import Model, load, save

__version__ = "0.1.0"

__all__ = ["CPGParams", "rollout", "step", "vector_field", "InputError", "Model", "load", "save"]
