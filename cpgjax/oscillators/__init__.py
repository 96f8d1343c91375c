"""Base oscillators (space B). One file per oscillator, one contract.

Built-ins are found by name (``get("hopf")``). A user's own oscillator is one
Python file that defines ``OSCILLATOR = Oscillator(...)`` (see
``cpgjax/oscillators/base.py``); pass it as ``path/to/file.py`` or
``package.module`` wherever a base name is accepted.

**A model file is data, never code.** A model fitted on a user's oscillator
stores that oscillator by content (:func:`describe`: its name, source text and
SHA-256), not by path. Opening the model (:func:`from_spec`) runs that source
only where the user has said they trust it: by passing the file again
(``--base FILE``, checked against the stored hash) or by having registered it
(:func:`trust`, ``cpgjax trust-base FILE``; fitting with ``--base FILE``
registers the file it ran). Otherwise opening the model is refused in one line
that names the oscillator and its hash.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import sys
import types

import numpy as np

from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.oscillators.base import Oscillator, flat_planar, margin

BUILTIN = ("hopf", "vanderpol")


def _builtin(name: str) -> Oscillator:
    return importlib.import_module(f"cpgjax.oscillators.{name}").OSCILLATOR


def builtin_name(osc: Oscillator) -> str | None:
    """The built-in's name if ``osc`` *is* that built-in (not a user's oscillator that reuses its name)."""
    return osc.name if osc.name in BUILTIN and osc is _builtin(osc.name) else None


def sha256(source: str) -> str:
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


def _read_source(path: str) -> str:
    return files.read_text(path, "oscillator file")


def _module_file(spec: str) -> str:
    try:
        found = importlib.util.find_spec(spec)
    except (ImportError, ValueError):
        found = None
    if found is None or not found.origin or not found.origin.endswith(".py"):
        raise InputError(f"unknown base oscillator {spec!r}; use one of {', '.join(BUILTIN)}, a module path or a .py file")
    return found.origin


def _exec(source: str, label: str, digest: str) -> Oscillator:
    """Run a user's oscillator source (already trusted) and return its OSCILLATOR, errors as one line."""
    name = f"cpgjax_user_osc_{digest[:16]}"
    module = sys.modules.get(name)
    if module is None:
        module = types.ModuleType(name)
        module.__file__ = label
        try:
            code = compile(source, label, "exec")
            exec(code, module.__dict__)  # noqa: S102 - the user trusted this exact source (hash checked)
        except SyntaxError as e:
            raise InputError(f"oscillator file {label!r} has a syntax error at line {e.lineno}: {e.msg}") from None
        except Exception as e:  # the user's code raised while defining the oscillator
            raise InputError(f"oscillator file {label!r} raised {type(e).__name__} when loaded: {_first_line(e)}") from None
        sys.modules[name] = module
    osc = getattr(module, "OSCILLATOR", None)
    if not isinstance(osc, Oscillator):
        raise InputError(f"{label!r} defines no OSCILLATOR = Oscillator(...); see cpgjax/oscillators/base.py")
    _check_interface(osc, label)
    return osc


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0][:200] if text else "(no message)"


def _check_interface(osc: Oscillator, label: str) -> None:
    """Call the oscillator once on its defaults, so a wrong interface is one line now, not a traceback later."""
    try:
        p = osc.init()
        T = float(osc.period(p))
        c = np.asarray(osc.cycle(p, np.linspace(0.0, 2 * np.pi, 8, endpoint=False)), float)
        v = np.asarray(osc.vector_field(p, np.asarray(c[0], np.float32)), float)
    except Exception as e:
        raise InputError(f"oscillator {label!r} does not follow the Oscillator contract ({type(e).__name__}: {_first_line(e)}); "
                         "see cpgjax/oscillators/base.py") from None
    if not (np.isfinite(T) and T > 0) or c.shape != (8, 2) or v.shape != (2,) or not (np.all(np.isfinite(c)) and np.all(np.isfinite(v))):
        raise InputError(f"oscillator {label!r} does not follow the Oscillator contract: period(params) must be a positive number, "
                         "cycle(params, phase[K]) a finite [K, 2] array and vector_field(params, p[2]) a finite [2] vector")
    if osc.planar is not None:
        _check_planar(osc, p, c, label)


def _check_planar(osc: Oscillator, p, c, label: str) -> None:
    """``planar`` must be ``vector_field`` on coordinates: the kernels and the NumPy stream step run it instead."""
    try:
        pts = np.asarray(c, np.float32)
        got = np.array([np.asarray(osc.planar(p, x, y), float) for x, y in pts])
        want = np.array([np.asarray(osc.vector_field(p, q), float) for q in pts])
    except Exception as e:
        raise InputError(f"oscillator {label!r}: planar(params, x, y) failed ({type(e).__name__}: {_first_line(e)}); "
                         "it must return (dx, dy) with + - * / only, or be left out") from None
    if got.shape != want.shape or not np.allclose(got, want, rtol=1e-4, atol=1e-5 * (1.0 + np.abs(want).max())):
        raise InputError(f"oscillator {label!r}: planar(params, x, y) disagrees with vector_field(params, p) on its own cycle; "
                         "give the same field (e.g. vector_field = field_from_planar(planar)) or leave planar out")


def get(spec: str) -> Oscillator:
    """Look up an oscillator by built-in name, module path or ``.py`` file (the user asks to run that code)."""
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"base oscillator {spec!r} is not a name; use one of {', '.join(BUILTIN)}, a module path or a .py file")
    if spec in BUILTIN:
        return _builtin(spec)
    path = spec if spec.endswith(".py") else _module_file(spec)
    if not os.path.isfile(path):
        raise InputError(f"oscillator file {spec!r} not found; give a built-in ({', '.join(BUILTIN)}) or an existing .py file")
    source = _read_source(path)
    return _exec(source, path, sha256(source))


def describe(spec: str) -> str | dict:
    """What a model stores of its base: a built-in's name, or a user's oscillator by content."""
    if spec in BUILTIN:
        return spec
    path = spec if spec.endswith(".py") else _module_file(spec)
    source = _read_source(path)
    osc = _exec(source, path, sha256(source))
    return {"name": osc.name, "file": os.path.basename(path), "sha256": sha256(source), "source": source}


# -- trust: which users' oscillators may run when a model is opened -----------------------------------------

def trust_dir() -> str:
    """Where trusted oscillator sources live (``$CPGJAX_CONFIG_DIR`` or ``~/.config/cpgjax``)/oscillators."""
    root = os.environ.get("CPGJAX_CONFIG_DIR") or os.path.join(
        os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config"), "cpgjax")
    return os.path.join(root, "oscillators")


def trust(path: str) -> str:
    """Register a user's oscillator file as trusted (a copy keyed by its SHA-256); returns the hash."""
    source = _read_source(path)
    digest = sha256(source)
    _exec(source, path, digest)  # refuse a file that is no oscillator before trusting it
    folder = trust_dir()
    os.makedirs(folder, exist_ok=True)
    dest = os.path.join(folder, f"{digest}.py")
    if not os.path.exists(dest):
        files.write_text(dest, source)
    return digest


def _trusted(digest: str) -> str | None:
    p = os.path.join(trust_dir(), f"{digest}.py")
    if not os.path.isfile(p):
        return None
    with open(p, "rb") as f:
        source = f.read().decode("utf-8", errors="replace")
    return source if sha256(source) == digest else None  # a tampered copy is no longer trusted


def from_spec(spec, base_file: str | None = None, where: str = "model") -> Oscillator:
    """The oscillator a model names, running user code only where trusted.

    ``spec`` is a built-in's name or :func:`describe`'s record. ``base_file``
    is a file the user passed (``--base``): it must hash to the stored source.
    """
    if isinstance(spec, str) and spec in BUILTIN:
        return _builtin(spec)
    if isinstance(spec, dict) and isinstance(spec.get("sha256"), str) and isinstance(spec.get("name"), str):
        name, digest = spec["name"], spec["sha256"]
        if base_file is not None:
            source = _read_source(base_file)
            if sha256(source) != digest:
                raise InputError(f"--base {base_file!r} is not the oscillator {where} was fitted with (sha256 {sha256(source)[:12]}… "
                                 f"against {digest[:12]}…); pass the same file, unchanged")
            return _exec(source, base_file, digest)
        source = _trusted(digest)
        if source is None:
            raise InputError(f"{where} uses the custom base oscillator {name!r} (sha256 {digest[:12]}…), which would run code: "
                             f"pass its file with --base FILE.py, or trust it once with `cpgjax trust-base FILE.py`")
        return _exec(source, f"<trusted oscillator {name} {digest[:12]}>", digest)
    if isinstance(spec, str) and spec:
        # An older model that named its oscillator by path or module: only the user's file can say what it is.
        if base_file is None:
            raise InputError(f"{where} names its base oscillator by path {spec!r} (an older model, stored without its source); "
                             "pass that file with --base FILE.py to open it, or refit it")
        return get(base_file)
    raise InputError(f"{where} has a malformed base oscillator entry ({type(spec).__name__}); refit it with `cpgjax fit`")


__all__ = ["Oscillator", "get", "describe", "from_spec", "trust", "trust_dir", "builtin_name", "margin", "BUILTIN"]
