"""The suite's own rule for wall-clock tests (conftest._turn): under xdist a ``realtime`` test runs
while no other worker runs a test, and no worker starts one while it waits."""
from __future__ import annotations

import multiprocessing as mp
import time

from tests.conftest import _turn


def _hold(run, realtime, inside, seconds, out):
    import os

    os.environ["PYTEST_XDIST_TESTRUNUID"] = run
    with _turn(realtime):
        inside.set()
        out.put(("in", time.monotonic()))
        time.sleep(seconds)
        out.put(("out", time.monotonic()))


def _spawn(run, realtime, seconds, out):
    inside = mp.Event()
    p = mp.get_context("fork").Process(target=_hold, args=(run, realtime, inside, seconds, out))
    p.start()
    assert inside.wait(10), "the worker never got its turn"
    return p


def test_a_realtime_test_waits_for_the_running_test_and_blocks_the_next(monkeypatch):
    run = f"turns-{time.monotonic_ns()}"
    out = mp.get_context("fork").Queue()
    other = _spawn(run, False, 0.4, out)  # a plain test runs on another worker
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", run)
    with _turn(True):  # waits for it to end
        t_in = time.monotonic()
        late = mp.get_context("fork").Process(target=_hold, args=(run, False, mp.Event(), 0.0, out))
        late.start()  # a plain test asked for meanwhile waits for this one
        time.sleep(0.3)
        t_out = time.monotonic()
    other.join(5), late.join(5)
    stamps = [out.get(timeout=5) for _ in range(4)]
    other_out = stamps[1][1]
    late_in = [t for what, t in stamps[2:] if what == "in"][0]
    assert t_in >= other_out, (t_in, other_out)
    assert late_in >= t_out, (late_in, t_out)


def test_plain_tests_run_side_by_side(monkeypatch):
    run = f"turns-{time.monotonic_ns()}"
    out = mp.get_context("fork").Queue()
    other = _spawn(run, False, 0.5, out)
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", run)
    with _turn(False):
        t_in = time.monotonic()
    other.join(5)
    stamps = dict(out.get(timeout=5) for _ in range(2))
    assert t_in < stamps["out"], (t_in, stamps)
