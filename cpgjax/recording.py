"""Recordings: read a demo file (.npy or .csv) into validated joint samples [T, D] and its sample rate.

``read`` loads a file, finds a time column (by its header name, or a first
column that is strictly increasing: a periodic joint never is over several
loops), removes it and returns the sample rate it implies; ``validate``
refuses what no CPG can be fitted to (too few samples, NaN rows, a constant
signal, loops float32 cannot resolve next to their offset), each in one line.
"""
from __future__ import annotations

import csv
import io
import os
import re
from typing import NamedTuple

import numpy as np

from cpgjax.errors import InputError

# The model integrates joint states in float32, 24 significant bits: a joint value v is stored to within
# |v| 2^-24 = 6e-8 |v|. Where the loops span s = 1e-4 |v|, each stored state is off by up to 6e-4 s, and over
# a 200-step loop the rounding random-walks ~sqrt(200) x 3e-4 s = 0.4 % of s: the size of the fit's own shape
# error (0.3 % of the size on a clean demo), so below 1e-4 the float32 model no longer follows the demo's loop.
# Measured (bean demo, 2.3 x 1.6 in size): + 1e5 (loops 1.6e-5 of the offset) still fits (same period, 100 %
# recovery, 0.36 % shape gap); + 3e5 (5e-6) and beyond fail outright (learned period 50 % off, 3 % recovery).
# 1e-4 keeps a 6x margin for thinner loops and more joints.
_MIN_RELATIVE_SPAN = 1e-4
_GRID_TOL = 0.1  # time stamps within 0.1 step of a uniform grid are taken as uniform (see _split_time)
_MAX_GAP_STEPS = 4  # a time step over 4.5 nominal steps (4+ samples missing) is a gap, not jitter


class Recording(NamedTuple):
    data: np.ndarray  # [T, D] validated float64 joint samples: time column removed, uniform time steps
    rate: float | None  # samples per second implied by a time column; None without one (or a bare sample index)
    source: str  # the time column and any resampling, for messages: "column 't'", "column 't', resampled to ..."; ""


def read(path: str) -> Recording:
    """Read a demo ``.npy`` or ``.csv`` [T, D] (D >= 2 joints, plus an optional time column) and validate it.

    A time column is one whose header name says so (t, time, timestamp, seconds, ...; "ms" names and
    "(ms)" units are milliseconds; frame/index/sample are a bare sample index, rate None), or an unnamed
    first column that is strictly increasing (taken as seconds; integers stepping by 1 as a sample index).
    It is removed. Uniform stamps (each within 0.1 step of a uniform grid, which timestamp rounding
    always is) give rate = 1 / their mean step; dropped samples or irregular stamps are resampled to
    uniform steps by linear interpolation (``source`` says so); a gap of 4+ missing samples, or a named
    time column that does not increase, is refused.
    """
    if not os.path.exists(path):
        raise InputError(f"demo file {path!r} does not exist")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npy", ".csv"):
        raise InputError(f"demo file {path!r} has extension {ext or '(none)'!r}; give a .npy or .csv file of shape [T, D]")
    names = lines = None
    try:
        if ext == ".npy":
            arr = _load_npy(path)
        else:
            arr, names, lines = _load_csv(path)
    except InputError:
        raise
    except Exception as e:  # unreadable, truncated, object array, ...
        raise InputError(f"cannot read demo file {path!r}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'unreadable'}") from None
    data, rate, source = _split_time(np.asarray(arr), names, lines, path)
    return Recording(validate(data, name=path), rate, source)


def load(path: str) -> np.ndarray:
    """Read a demo ``.npy`` or ``.csv`` and validate it: ``read(path).data`` (the time column removed)."""
    return read(path).data


def _load_npy(path):
    with open(path, "rb") as f:
        magic = f.read(6)
    if not magic:
        raise InputError(f"demo file {path!r} is empty")
    if magic[:2] == b"PK":
        raise InputError(f"demo file {path!r} is an .npz archive, not a .npy array; save the demo array alone with numpy.save")
    if magic != b"\x93NUMPY":
        raise InputError(f"demo file {path!r} is not a valid .npy array (no .npy header; write it with numpy.save)")
    return np.load(path, allow_pickle=False)


def _number(field: str, decimal_comma: bool) -> float:
    f = field.strip()
    if len(f) >= 2 and f[0] == f[-1] and f[0] in "\"'":
        f = f[1:-1].strip()
    if decimal_comma:
        f = f.replace(",", ".")
    return float(f)


def _delimiter(line: str):
    for d in (";", ",", "\t"):
        if d in line:
            return d
    return None  # whitespace


def _fields(line: str, delim):
    if delim is None:
        return line.split()
    if '"' in line:
        return next(csv.reader([line], delimiter=delim))
    return line.split(delim)


def _is_number(field: str) -> bool:
    try:
        _number(field, True)
        return True
    except ValueError:
        return False


def _content(line: str) -> bool:
    return bool(line.strip()) and not line.lstrip().startswith("#")


def _load_csv(path):
    """-> (array [T, D] (or [T] for one column), column names or None, row -> its file line number).

    Separators: ``;`` (then ``,`` inside a field is a decimal comma: ``1,5;2,25`` is 1.5 and 2.25), ``,``,
    tab or spaces, chosen from the first data row. Blank lines and ``#`` comments are skipped; a first row
    with no numbers at all is the header (so is a ``# a,b`` comment right above the data, numpy.savetxt's);
    a first row that is partly numeric is an error, as is any later non-numeric field. Rows are parsed by
    numpy.loadtxt; where it fails, line by line for a message with the file's own line number."""
    with open(path, "rb") as f:
        raw = f.read()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise InputError(f"demo file {path!r} is not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); "
                         "save it as a UTF-8 (or plain ASCII) CSV") from None
    lines = text.splitlines()
    found = (i for i, ln in enumerate(lines) if _content(ln))
    first_i = next(found, None)
    if first_i is None:
        raise InputError(f"demo file {path!r} is empty")
    names = None
    first = lines[first_i].split("#")[0]
    f0 = _fields(first, _delimiter(first))
    numeric = [_is_number(v) for v in f0]
    pandas_index = len(f0) > 1 and not f0[0].strip() and [v.strip() for v in f0[1:]] == [str(k) for k in range(len(f0) - 1)]
    if not any(numeric) or pandas_index:
        names = [v.strip().strip("\"'") for v in f0]
        data_i = next(found, None)
        if data_i is None:
            raise InputError(f"demo file {path!r} has a header (line {first_i + 1}) but no data rows")
    elif not all(numeric):
        bad = f0[numeric.index(False)]
        raise InputError(f"demo file {path!r} line {first_i + 1} mixes numbers and text ({bad.strip()[:20]!r} is not a number): "
                         f"a header row has no numbers, a data row only numbers: {lines[first_i][:60]!r}")
    else:  # numpy.savetxt(header=...) writes the names as a comment right above the data
        data_i = first_i
        if first_i > 0 and lines[first_i - 1].lstrip().startswith("#"):
            cand = lines[first_i - 1].lstrip()[1:].strip()
            cf = _fields(cand, _delimiter(cand))
            if len(cf) == len(f0) and not any(_is_number(v) for v in cf):
                names = [v.strip().strip("\"'") for v in cf]
    delim = _delimiter(lines[data_i].split("#")[0])
    decimal_comma = delim == ";"
    rows_at = None

    def line_of(k):  # the file line of data row k (computed only for a message)
        nonlocal rows_at
        if rows_at is None:
            rows_at = [i + 1 for i in range(data_i, len(lines)) if _content(lines[i])]
        return rows_at[k]

    body = "\n".join(lines[data_i:])
    try:
        arr = np.loadtxt(io.StringIO(body.replace(",", ".") if decimal_comma else body), delimiter=delim,
                         comments="#", quotechar='"', ndmin=2, dtype=np.float64)
    except ValueError:
        arr = _parse_rows(path, lines, data_i, delim, decimal_comma)  # names the bad line (or parses it after all)
    if names is not None and len(names) != arr.shape[1]:
        raise InputError(f"demo file {path!r}: the header names {len(names)} columns but the rows have {arr.shape[1]}")
    return (arr[:, 0] if arr.shape[1] == 1 else arr), names, line_of


def _parse_rows(path, lines, data_i, delim, decimal_comma):
    rows, at = [], []
    for i in range(data_i, len(lines)):
        ln = lines[i].split("#")[0]
        if not ln.strip():
            continue
        fields = _fields(ln, delim)
        try:
            rows.append([_number(v, decimal_comma) for v in fields])
        except ValueError:
            what = "a decimal-comma number" if decimal_comma else "a number"
            bad = next(v for v in fields if not _is_number(v))
            raise InputError(f"demo file {path!r} line {i + 1}: {bad.strip()[:20]!r} is not {what}: {lines[i][:60]!r}") from None
        at.append(i + 1)
        if len(rows[-1]) != len(rows[0]):
            raise InputError(f"demo file {path!r} line {i + 1} has {len(rows[-1])} fields, line {at[0]} has {len(rows[0])}; "
                             "every row needs the same D columns")
    return np.array(rows, np.float64)


_TIME_NAMES = {"t", "time", "times", "timestamp", "timestamps", "seconds", "sec", "secs", "elapsed",
               "time_s", "t_s", "time_sec", "t_sec", "timestamp_s", "elapsed_s"}
_MS_NAMES = {"ms", "t_ms", "time_ms", "timestamp_ms", "elapsed_ms", "milliseconds", "millis"}
# Not "n", "i", "step": joints may be called that (north-east-down "n,e,d").
_INDEX_NAMES = {"frame", "frames", "index", "idx", "sample", "samples", "frame_index", "sample_index", "frame_number"}


def _column_kind(name: str):
    """'s' or 'ms' (a time column, in seconds or milliseconds), 'index' (a sample counter) or None, by header name."""
    n = name.strip().lower()
    unit = None
    m = re.fullmatch(r"(.*?)[\s_]*[(\[]\s*(s|sec|ms)\s*[)\]]", n)  # "time (s)", "t [ms]"
    if m:
        n, unit = m.group(1), m.group(2)
    n = re.sub(r"[\s\-]+", "_", n)
    if n in _MS_NAMES or (unit == "ms" and n in _TIME_NAMES | {""}):
        return "ms"
    if n in _TIME_NAMES or (unit is not None and n == ""):
        return "s"
    return "index" if n in _INDEX_NAMES else None


def _split_time(arr, names, lines, path):
    """-> (joint data, rate or None, source): the time column found, checked, removed; irregular stamps resampled.

    Uniform means every stamp within ``_GRID_TOL`` = 0.1 step of a uniform grid (through the first and last
    stamps). Timestamp rounding is within that (1 ms stamps at up to 200 Hz), though it shows as up to 12 % step
    "jitter" at 120 Hz: the per-step jitter is the wrong test (a 1 % bound would resample perfectly uniform data).
    Leaving a 0.1-step timing error costs at most 0.5 % of a loop at 20 samples a period (zero-mean, and the
    loops average it out); beyond it, or where samples are missing, linear interpolation onto uniform steps is
    closer to the truth (its error is ~0.6 % of the size at 20 samples a period, 0.03 % at 100). A gap of 4+
    missing samples would be bridged by a straight chord, so it is refused."""
    if arr.ndim != 2 or arr.shape[1] < 2 or arr.dtype.kind not in "fiu" or arr.shape[0] < 3:
        return arr, None, ""
    cols = [(j, k, f"column {nm!r}") for j, nm in enumerate(names or []) if (k := _column_kind(nm))]
    if not cols:
        c0 = arr[:, 0].astype(float)
        if np.all(np.diff(c0) > 0):
            counter = bool(np.all(c0 == np.round(c0)) and np.median(np.diff(c0)) == 1)
            first = f"column {names[0]!r}" if names and names[0] else "the first column"
            what = "counting up by 1: a sample index, no rate" if counter else "strictly increasing, read as seconds"
            cols = [(0, "index" if counter else "s", f"{first} ({what})")]
    if not cols:
        return arr, None, ""

    def where(i):
        return f"line {lines(i)}" if lines else f"row {i}"

    j, kind, label = next((c for c in cols if c[1] != "index"), cols[0])
    tc = arr[:, j].astype(float)
    dt = np.diff(tc)
    notup = np.flatnonzero(~(dt > 0))
    if notup.size:  # only a named column gets here
        i = int(notup[0])
        raise InputError(f"{path}: {label} is a time column by its name but does not increase: {where(i + 1)} ({tc[i + 1]:.6g}) "
                         f"comes after {where(i)} ({tc[i]:.6g}); sort the rows, drop repeated samples or rename the column")
    drop = {c[0] for c in cols}
    data = arr[:, [k for k in range(arr.shape[1]) if k not in drop]].astype(np.float64)
    dropped = ", ".join(c[2] for c in cols)
    if data.shape[1] < 2:
        raise InputError(f"{path}: {dropped} is time, which leaves D = {data.shape[1]} joint column; a limit cycle needs D >= 2 joints")
    unit = {"s": " s", "ms": " ms", "index": " samples"}[kind]
    # Steps of about k median steps are k - 1 dropped samples, unless so many steps are long that the stamps
    # are just irregular: then the grid is their mean step.
    k = np.maximum(1.0, np.rint(dt / float(np.median(dt))))
    if np.mean(k > 1) > 0.1:
        k = np.ones_like(dt)
    step = float((tc[-1] - tc[0]) / k.sum())
    gap = np.flatnonzero(dt > (_MAX_GAP_STEPS + 0.5) * step)
    if gap.size:
        i = int(gap[0])
        raise InputError(f"{path}: {label} jumps by {dt[i]:.4g}{unit} from {where(i)} to {where(i + 1)}, "
                         f"{dt[i] / step - 1:.0f} samples missing at the {step:.4g}{unit} step; split the recording there (or fill the gap)")
    grid = tc[0] + np.concatenate([[0.0], np.cumsum(k)]) * step
    dev = float(np.max(np.abs(tc - grid)) / step)
    note = ""
    if (k.max() > 1 or dev > _GRID_TOL) and np.all(np.isfinite(data)):  # non-finite rows: validate names them
        why = f"{int(k.sum() - len(dt))} samples missing" if k.max() > 1 else f"stamps up to {dev:.2f} step off a uniform grid"
        tu = tc[0] + np.arange(int(k.sum()) + 1) * step
        data = np.stack([np.interp(tu, tc, data[:, c]) for c in range(data.shape[1])], axis=1)
        note = f", resampled to uniform {step:.4g}{unit} steps ({why})"
    rate = None if kind == "index" else 1.0 / (step * (1e-3 if kind == "ms" else 1.0))
    index = " (a sample index: no rate)" if kind == "index" and "sample index" not in dropped else ""
    return data, rate, f"{dropped}{index}{note}"


def validate(data: np.ndarray, name: str = "demo") -> np.ndarray:
    if data.dtype.kind not in "fiu":
        raise InputError(f"{name}: data of type {data.dtype} is not numeric; give a float array [T, D]")
    if data.ndim == 1:
        raise InputError(f"{name}: data is 1-D (shape {data.shape}); give [T, D] with one column per joint, D >= 2")
    if data.ndim != 2:
        raise InputError(f"{name}: data has shape {data.shape}; give one demo as [T, D] (e.g. save arr[0] of a [demo, T, D] stack)")
    if data.shape[1] < 2:
        raise InputError(f"{name}: data has D = {data.shape[1]} column; a limit cycle needs D >= 2 joints")
    if data.shape[0] < 16:
        raise InputError(f"{name}: only {data.shape[0]} samples; record several periods at a rate that gives 20+ samples a period")
    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        more = f" and {len(rows) - 3} more" if len(rows) > 3 else ""
        raise InputError(f"{name}: NaN or inf in rows {', '.join(map(str, rows[:3]))}{more}; drop or interpolate those samples")
    data = data.astype(np.float64)
    span = data.max(0) - data.min(0)
    if not span.max() > 0:  # relative to nothing: 1e-12-scale data that moves is not constant
        raise InputError(f"{name}: the signal is constant; a demo must move periodically")
    big = np.abs(data).max()
    if big > 1e30 or span.max() < 1e-30:  # (tested: 1e-20 and 1e20 scales fit as well as 1)
        raise InputError(f"{name}: the joint values (up to {big:.3g}, moving over {span.max():.3g}) are outside what float32 "
                         "computes with; rescale the data (e.g. to radians or metres)")
    # float32 joint states (see _MIN_RELATIVE_SPAN); a joint that barely moves is judged by the scale the fit gives
    # it (5 % of the largest), as its small motion matters only that much.
    moving = np.maximum(span, 0.05 * span.max())
    mag = np.abs(data).max(0)
    rel = moving / np.maximum(mag, 1e-300)
    j = int(np.argmin(rel))
    if rel[j] < _MIN_RELATIVE_SPAN:
        off = float(np.median(data[:, j]))
        raise InputError(f"{name}: joint {j} moves over {span[j]:.3g} around {off:.10g}: loops {rel[j]:.1e} of the value are "
                         f"below what the float32 model resolves ({_MIN_RELATIVE_SPAN:g}); subtract the offset "
                         "(e.g. data - data.mean(0)) and fit again")
    return data
