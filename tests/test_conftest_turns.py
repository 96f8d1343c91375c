"""The suite's own rule for wall-clock tests (conftest._turn): under xdist a ``realtime`` test runs
while no other worker runs a test, and no worker starts one while it waits."""
from __future__ import annotations

import glob
import multiprocessing as mp
import os
import subprocess
import sys
import time

import pytest

from tests.conftest import _locks, _turn, alone

CTX = mp.get_context("spawn")  # a fresh interpreter: no fork of the worker's JAX threads


def _hold(run, realtime, inside, seconds, out, ready=None):
    import os

    os.environ["PYTEST_XDIST_TESTRUNUID"] = run
    if ready is not None:
        ready.set()  # about to ask for its turn
    with _turn(realtime):
        inside.set()
        out.put(("in", time.monotonic()))
        time.sleep(seconds)
        out.put(("out", time.monotonic()))


@pytest.fixture
def run():
    """A run id of its own; its lock files go afterwards."""
    rid = f"turns-{time.monotonic_ns()}"
    yield rid
    for suffix in (".gate", ".room"):
        if os.path.exists(_locks(rid) + suffix):
            os.unlink(_locks(rid) + suffix)


def _spawn(run, realtime, seconds, out):
    inside = CTX.Event()
    p = CTX.Process(target=_hold, args=(run, realtime, inside, seconds, out))
    p.start()
    assert inside.wait(10), "the worker never got its turn"
    return p


def test_a_realtime_test_waits_for_the_running_test_and_blocks_the_next(monkeypatch, run):
    out = CTX.Queue()
    other = _spawn(run, False, 0.4, out)  # a plain test runs on another worker
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", run)
    with _turn(True):  # waits for it to end
        t_in = time.monotonic()
        ev, ready = CTX.Event(), CTX.Event()  # kept referenced until the child has them
        late = CTX.Process(target=_hold, args=(run, False, ev, 0.0, out, ready))
        late.start()
        assert ready.wait(10)  # a plain test asked for meanwhile waits for this one
        time.sleep(0.3)
        t_out = time.monotonic()
    other.join(5), late.join(5)
    stamps = [out.get(timeout=5) for _ in range(4)]
    other_out = stamps[1][1]
    late_in = [t for what, t in stamps[2:] if what == "in"][0]
    assert t_in >= other_out, (t_in, other_out)
    assert late_in >= t_out, (late_in, t_out)


def test_plain_tests_run_side_by_side(monkeypatch, run):
    out = CTX.Queue()
    other = _spawn(run, False, 0.5, out)
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", run)
    with _turn(False):
        t_in = time.monotonic()
    other.join(5)
    stamps = dict(out.get(timeout=5) for _ in range(2))
    assert t_in < stamps["out"], (t_in, stamps)


def test_a_block_alone_inside_a_plain_test_waits_for_the_other_worker_and_rejoins(monkeypatch, run):
    out = CTX.Queue()
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", run)
    with _turn(False):  # this worker's plain test ...
        other = _spawn(run, False, 0.4, out)  # ... beside the other worker's
        with alone():  # its wall-clock part waits for the other test to end
            t_in = time.monotonic()
        # after the block the test is back in the room: another worker's realtime test waits for its end
        ev, ready = CTX.Event(), CTX.Event()  # kept referenced until the child has them
        late = CTX.Process(target=_hold, args=(run, True, ev, 0.0, out, ready))
        late.start()
        assert ready.wait(10)
        time.sleep(0.3)
        t_end = time.monotonic()
    other.join(5), late.join(5)
    stamps = [out.get(timeout=5) for _ in range(4)]
    assert t_in >= stamps[1][1], (t_in, stamps)
    assert stamps[2][0] == "in" and stamps[2][1] >= t_end, (t_end, stamps)


def test_an_xdist_run_leaves_no_lock_files(tmp_path):
    """The controller removes the run's gate and room once its workers are down (they were left in
    $TMPDIR after every run before)."""
    env = dict(os.environ, TMPDIR=str(tmp_path))
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "2", "-p", "no:cacheprovider",
                        f"{__file__}::test_plain_tests_run_side_by_side", f"{__file__}::test_a_realtime_test_waits_for_the_running_test_and_blocks_the_next"],
                       capture_output=True, text=True, env=env, cwd=os.path.dirname(os.path.dirname(__file__)), timeout=240)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "2 passed" in p.stdout
    assert not glob.glob(str(tmp_path / "cpgjax-tests-*")), os.listdir(tmp_path)
