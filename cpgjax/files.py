"""The user's files: check an output before the work, write it atomically.

Every file cpgjax writes goes through :func:`atomic_path` (or its text and
.npy forms): the data lands in a temporary file beside the *target* and is renamed
over it only once complete, so a failure or a kill never leaves a half-written
file and never destroys the old one. A symlinked output is written through to
the file it points at (the link stays a link); an existing file keeps its
permission bits, a new one gets the process umask (as ``open`` would).

:func:`check_output` runs before any long work starts, so a bad ``--out``
costs nothing: empty, a folder, a missing or unwritable folder, an unwritable
file, or one of the command's own inputs is refused in one line.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import zipfile

import numpy as np
from typing import Iterable, Iterator

from cpgjax.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def resolve(path: str) -> str:
    """The file a write to ``path`` would change (symlinks followed, absolute)."""
    return os.path.realpath(os.path.abspath(os.path.expanduser(path)))


def check_output(path: str | None, what: str, inputs: Iterable[str | None] = (), suffixes: tuple[str, ...] = ()) -> str:
    """Refuse, in one line, an output path that cannot or must not be written.

    ``inputs`` are the files the command reads: writing over one of them would
    lose the user's data. ``suffixes`` (e.g. ``(".npz",)``), when given, are the
    endings the output must have. Returns the resolved target.
    """
    if path is None or not str(path).strip():
        raise InputError(f"the {what} path is empty; give a file name")
    path = str(path)
    target = resolve(path)
    if suffixes and not path.lower().endswith(tuple(s.lower() for s in suffixes)):
        raise InputError(f"cannot write {what} {path!r}: the name must end in {' or '.join(suffixes)}")
    if os.path.isdir(target):
        raise InputError(f"cannot write {what} {path!r}: it is a folder; give a file name")
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {what} {path!r}: folder {os.path.dirname(os.path.abspath(path))!r} does not exist")
    try:  # the real test (root passes os.access everywhere, /proc takes no new files): make and drop a file there
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".cpgjax-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"cannot write {what} {path!r}: folder {folder!r} takes no new files ({e.strerror})") from None
    if os.path.exists(target) and not os.path.isfile(target):
        raise InputError(f"cannot write {what} {path!r}: it exists and is not a regular file")
    if os.path.exists(target) and not os.access(target, os.W_OK):
        raise InputError(f"cannot write {what} {path!r}: the file is not writable")
    for src in inputs:
        if src and os.path.exists(src) and resolve(src) == target:
            raise InputError(f"--out {path!r} is the input {src!r}: writing it would destroy the input; give another file name")
    return target


def check_out_dir(out: str, inputs: Iterable[str | None], outputs: Iterable[str], keep: str | None = None) -> None:
    """An output folder (made later if missing) none of whose ``outputs`` (file names, or prefixes ending in '*')
    is one of the ``inputs``: writing it would destroy that input. ``keep`` names an output that may be an input
    (it is then left as it is)."""
    if out is None or not str(out).strip():
        raise InputError("--out is empty; give a folder for the outputs")
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out!r} is a file: give a folder for the outputs")
    folder = resolve(out)
    if not os.path.isdir(folder) and not os.path.isdir(os.path.dirname(folder)):
        raise InputError(f"--out {out!r}: folder {os.path.dirname(folder)!r} does not exist")
    names = tuple(outputs)
    for src in inputs:
        if not src or not os.path.exists(src):
            continue
        target = resolve(src)
        base = os.path.basename(target)
        hit = any(base == n or (n.endswith("*") and base.startswith(n[:-1])) for n in names)
        if os.path.dirname(target) == folder and hit and base != keep:
            raise InputError(f"--out {out!r} would overwrite the input {src!r} (an output has that name); choose another folder")


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """Yield a temporary path (same folder and ending as the target); on success rename it over the target.

    The caller writes the whole file to the yielded path (by name, so OpenCV,
    matplotlib and NumPy can all use it). On any exception the temporary file
    is removed and the target is left as it was.
    """
    target = resolve(path)
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {path!r}: folder {os.path.dirname(os.path.abspath(path))!r} does not exist")
    try:
        mode = os.stat(target).st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".cpgjax-", suffix=os.path.splitext(target)[1] or ".tmp")
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "wb", encoding: str | None = None):
    """``open`` for writing, atomically (see :func:`atomic_path`); flushed and fsynced before the rename."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', not {mode!r}")
    with atomic_path(path) as tmp:
        with open(tmp, mode, encoding=encoding if "b" not in mode else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def read_npz(path: str, what: str, writer: str, hint: str = "", refit: str = "") -> dict:
    """Every array of a cpgjax ``.npz`` archive (no pickles), or one line: missing, a folder, not an archive
    (``hint`` added), corrupt. ``what``: "model", "network"; ``writer``: the command that writes one."""
    if not os.path.exists(path):
        raise InputError(f"{what} file {path!r} does not exist")
    if os.path.isdir(path):
        raise InputError(f"{what} {path!r} is a folder; give the .npz file `{writer}` wrote")
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path!r} is not a cpgjax {what} file{hint}: a {what} is the .npz archive `{writer} --out` writes")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise InputError(f"{what} file {path!r} is corrupt ({type(e).__name__}); {refit}") from None


def read_text(path: str, what: str, hint: str = "") -> str:
    """A user's UTF-8 text file, or one line saying why it cannot be read (missing, a folder, not UTF-8)."""
    if not os.path.exists(path):
        raise InputError(f"{what} {path!r} does not exist" + (f"; {hint}" if hint else ""))
    if os.path.isdir(path):
        raise InputError(f"{what} {path!r} is a folder; give the file")
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise InputError(f"cannot read {what} {path!r} ({e.strerror})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise InputError(f"{what} {path!r} is not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); save it as UTF-8") from None


def _finite_or_none(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_none(x) for x in v]
    return v


def strict_json(obj, **kwargs) -> str:
    """JSON any parser reads (no NaN/Infinity tokens): a non-finite number becomes null."""
    return json.dumps(_finite_or_none(obj), allow_nan=False, **kwargs)


def write_text(path: str, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)


def save_npy(path: str, array) -> None:
    with atomic_open(path, "wb") as f:
        np.save(f, array, allow_pickle=False)
