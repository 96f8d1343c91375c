"""The babbling log: one JSON object per line in ``DIR/babble.jsonl``, appended
as each pair is measured (written, flushed and fsynced before the next move), so
a crash or ``kill -9`` loses at most the pair whose move was under way.

Line 1 is the header (what the run babbles: the path, the rule's settings, the
seed, the joints' limits); every further line is one record:
``{"kind": "trial"|"reproject", "i": index, "cmd": [k], "uv": [u, v], "t": unix
time, "settled": bool, "session": n}``. Reading stops at a torn last line (no
newline, or not JSON: the write a kill cut short); ``open_append`` cuts that
tail off before writing on, so the next record starts on a line of its own. A
bad line before the last one is a corrupt log (one-line error).
"""
from __future__ import annotations

import json
import os
from typing import NamedTuple

from cpgjax.errors import InputError

LOG_NAME = "babble.jsonl"
FORMAT = "cpgjax babble log"
VERSION = 1


class LogData(NamedTuple):
    header: dict
    records: list  # of dicts, in file order
    good_bytes: int  # length of the file up to the end of the last whole line
    torn: bool  # a torn last line was left out


def header_line(header: dict) -> bytes:
    return (json.dumps({"format": FORMAT, "version": VERSION, **header}, allow_nan=False) + "\n").encode()


def record_line(record: dict) -> bytes:
    return (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()


def parse(data: bytes, name: str = LOG_NAME) -> LogData:
    """The header and records of a log's bytes (pure)."""
    lines = data.split(b"\n")
    whole, tail = lines[:-1], lines[-1]  # the text after the last newline: a torn write (or nothing)
    torn = bool(tail.strip())
    objs, good = [], 0
    for n, line in enumerate(whole):
        try:
            obj = json.loads(line)
            if not isinstance(obj, dict):
                raise ValueError
        except ValueError:
            raise InputError(f"{name} line {n + 1} is not a log record: the log is corrupt (edit that line out, or babble anew)") from None
        objs.append(obj)
        good += len(line) + 1
    if not objs or objs[0].get("format") != FORMAT:
        raise InputError(f"{name} is not a cpgjax babbling log (no header line)")
    if objs[0].get("version") != VERSION:
        raise InputError(f"{name} is a babbling log of version {objs[0].get('version')!r}; this cpgjax reads version {VERSION}")
    return LogData(objs[0], objs[1:], good, torn)


def read(folder: str) -> LogData:
    path = os.path.join(folder, LOG_NAME)
    if not os.path.isfile(path):
        raise InputError(f"--resume {folder!r}: no {LOG_NAME} there (give the folder a babbling run wrote)")
    with open(path, "rb") as f:
        return parse(f.read(), path)


class Appender:
    """Appends records to the log, each on disk (fsync) before ``append`` returns."""

    def __init__(self, path: str, fd: int):
        self.path, self.fd = path, fd

    def append(self, record: dict) -> None:
        self._write(record_line(record))

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def create(folder: str, header: dict) -> Appender:
    """A new log with its header (the folder must not hold one)."""
    path = os.path.join(folder, LOG_NAME)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    a = Appender(path, fd)
    a._write(header_line(header))
    return a


def open_append(folder: str, data: LogData) -> Appender:
    """The log of ``data`` opened for appending, its torn tail (if any) cut off first."""
    path = os.path.join(folder, LOG_NAME)
    fd = os.open(path, os.O_WRONLY)
    os.ftruncate(fd, data.good_bytes)
    os.lseek(fd, 0, os.SEEK_END)
    os.fsync(fd)
    return Appender(path, fd)
