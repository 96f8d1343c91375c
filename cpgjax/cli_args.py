"""Argument types and helpers every command shares (one home, so each CLI module reads them the same way)."""
from __future__ import annotations

import argparse

import numpy as np

from cpgjax import files
from cpgjax import model as model_io
from cpgjax.errors import InputError


def positive(name):
    def parse(s):
        try:
            v = float(s)
        except ValueError:
            raise InputError(f"{name} must be a number, got {s!r}") from None
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive number, got {s!r}")
        return v
    return parse


def whole(name, lo: int = 1):
    """A whole number of at least ``lo``; anything else is one line naming the option."""
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise InputError(f"{name} must be a whole number, got {s!r}") from None
        if v < lo:
            raise InputError(f"{name} must be at least {lo}, got {v}")
        return v
    return parse


PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")
MAX_SEED = 2**32 - 1  # JAX's PRNGKey takes 32 bits here: larger seeds would wrap onto smaller ones
MAX_CHECK_GRID = 1024  # the report's 2-D grid: 1 M starts, seconds on a CPU; `cpgjax basin` sweeps more


def option_type(name: str, parse):
    """argparse ``type=`` of a ``positive`` or ``whole`` parser for option ``name``: its one-line message, not
    argparse's "invalid parse value" (argparse reports only an ArgumentTypeError's own words)."""
    def typed(text):
        try:
            return parse(text)
        except InputError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(f"{name} ")) from None
    return typed


def seed_arg(text: str) -> int:
    """argparse type: a whole number 0 .. 2**32 - 1 (so two different seeds never give the same fit)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number from 0 to {MAX_SEED}, got {text!r}") from None
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be from 0 to {MAX_SEED} (seeds are 32-bit), got {v}")
    return v


def add_base_option(p) -> None:
    """--base FILE: the user's oscillator a model was fitted with (checked against the hash the model stores)."""
    p.add_argument("--base", dest="base_file", metavar="FILE.py", default=None,
                   help="the base oscillator file the model was fitted with, if not a built-in (trusted: its code runs)")


def open_model(args, attr: str = "model"):

    return model_io.load(getattr(args, attr), base_file=getattr(args, "base_file", None))


def dump_json(obj) -> str:
    """Strict JSON for the terminal (see :func:`cpgjax.files.strict_json`), indented."""
    return files.strict_json(obj, indent=2)


def memory_arg(text: str) -> int:
    """argparse type: a memory size in bytes, with an optional K/M/G/T suffix ("4G", "512M")."""
    t = text.strip().upper().removesuffix("IB").removesuffix("B")
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    try:
        v = float(t[:-1] if t[-1:] in "KMGT" and t else t) * mult
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a size such as 4G or 512M, got {text!r}") from None
    if not (np.isfinite(v) and v >= 1 << 20):
        raise argparse.ArgumentTypeError(f"must be at least 1M, got {text!r}")
    return int(v)
