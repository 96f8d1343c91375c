"""The conditions the stream's loop runs under: no garbage collection, no NumPy
float warnings, and SCHED_FIFO when asked for and allowed."""
from __future__ import annotations

import contextlib
import gc
import os

import numpy as np


def enter_realtime(priority: int):
    """SCHED_FIFO for this thread, so a busy machine cannot delay the wake-ups
    (needs CAP_SYS_NICE). Returns the policy to restore, or None if not entered."""
    if not priority or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        prev = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return prev
    except (OSError, PermissionError):
        return None


def leave_realtime(prev) -> None:
    if prev is not None:
        try:
            os.sched_setscheduler(0, prev[0], prev[1])
        except OSError:
            pass


@contextlib.contextmanager
def loop_conditions(realtime: int):
    """While the loop runs: no garbage collection (a collection pause in the loop is lateness;
    the loop allocates little), no NumPy float warnings (an overflowing CPG is caught: not
    finite -> Fault), and SCHED_FIFO at priority ``realtime`` if given and allowed.
    Yields whether SCHED_FIFO was entered."""
    gc_was = gc.isenabled()
    gc.disable()
    np_err = np.seterr(all="ignore")
    prev_sched = enter_realtime(realtime)
    try:
        yield prev_sched is not None
    finally:
        if gc_was:
            gc.enable()
        np.seterr(**np_err)
        leave_realtime(prev_sched)
