"""cpgjax babble: Table I on real servos through a real camera (issue 20, part 1).

Fast: the pure pieces (settle detection, the log and its torn last line, the trail a log
replays to) with no rig. Slow: the real rig (pty serial bytes, the MJPEG stream through
OpenCV, real files, a real subprocess killed with SIGKILL) and each stop path."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax import cli  # noqa: E402
from cpgjax.errors import InputError  # noqa: E402
from cpgjax.imitation import babbling as bab  # noqa: E402
from cpgjax.live import record, settle  # noqa: E402
from cpgjax.live import trail as tr  # noqa: E402


# ---------------------------------------------------------------- settle detection


def _feed(s, readings):
    for t, uv in readings:
        v = s.feed(t, uv)
        if v is not None:
            return v
    return None


def test_a_swinging_marker_is_judged_once_it_settles():
    c = settle.SettleConfig(tol=0.5, window=0.5, frames=4, dead=0.3, timeout=5.0)
    t = np.arange(0, 4, 1 / 15)
    amp = 20 * np.exp(-t / 0.4)
    swing = np.stack([100 + amp * np.cos(2 * np.pi * t / 0.7), 50 + 0 * t], 1)
    v = _feed(settle.Settler(c, 0.0), zip(t, swing))
    assert v is not None and v.settled
    # Decided once a whole window agrees (a few frames at a turning point of the swing do not):
    # by then the swing is under the tolerance, and not long before.
    k = int(np.searchsorted(t, v.t))
    assert amp[k - 7] < 1.0 and amp[k - 14] > 0.5 and abs(v.uv[0] - 100) < 0.5


def test_frames_before_the_dead_time_and_missing_markers_do_not_count():
    c = settle.SettleConfig(tol=0.5, window=0.1, frames=3, dead=0.3, timeout=5.0)
    s = settle.Settler(c, 10.0)
    # Still at the old pose in the first frames (camera latency): ignored.
    assert _feed(s, [(10.0 + i / 15, (5.0, 5.0)) for i in range(4)]) is None
    # Two readings, a frame without the marker, two more: no three in a row yet.
    assert _feed(s, [(10.4, (7.0, 7.0)), (10.47, (7.0, 7.0)), (10.53, None), (10.6, (7.0, 7.0)), (10.67, (7.1, 7.0))]) is None
    v = s.feed(10.73, (7.0, 7.1))
    assert v is not None and v.settled and np.allclose(v.uv, [7.0333, 7.0333], atol=1e-3)


def test_a_marker_that_never_settles_is_judged_unsettled_at_the_timeout():
    c = settle.SettleConfig(tol=0.5, window=0.5, frames=4, dead=0.3, timeout=2.0)
    t = np.arange(0, 5, 1 / 15)
    v = _feed(settle.Settler(c, 0.0), ((ti, (100 + 5 * np.sin(9 * ti), 50.0)) for ti in t))
    assert v is not None and not v.settled and 2.0 <= v.t < 2.1
    # A covered marker restarts the timeout: the first reading after it is not taken unsettled.
    s = settle.Settler(c, 0.0)
    assert _feed(s, [(0.5 + i * 0.1, None) for i in range(30)]) is None
    assert s.feed(3.6, (100.0, 50.0)) is None


# ---------------------------------------------------------------- the log


def test_the_log_survives_a_torn_last_line_and_appends_after_it(tmp_path):
    a = record.create(str(tmp_path), {"seed": 3})
    recs = [{"kind": "trial", "i": i, "cmd": [0.1 * i, 0.2], "uv": [1.0, 2.0 + i], "t": 1.0 + i, "settled": True, "session": 1}
            for i in range(3)]
    for r in recs:
        a.append(r)
    a.close()
    log = tmp_path / record.LOG_NAME
    whole = log.read_bytes()
    log.write_bytes(whole + b'{"kind":"trial","i":3,"cmd":[0.3,')  # a kill in the middle of a write
    d = record.read(str(tmp_path))
    assert d.header["seed"] == 3 and d.records == recs and d.torn and d.good_bytes == len(whole)
    b = record.open_append(str(tmp_path), d)
    b.append({**recs[0], "i": 3})
    b.close()
    d2 = record.read(str(tmp_path))
    assert not d2.torn and [r["i"] for r in d2.records] == [0, 1, 2, 3]
    assert log.read_bytes().startswith(whole) and log.read_bytes().endswith(b"\n")


def test_a_corrupt_line_before_the_last_is_one_line_error(tmp_path):
    a = record.create(str(tmp_path), {})
    a.append({"kind": "trial", "i": 0})
    a.close()
    log = tmp_path / record.LOG_NAME
    log.write_bytes(log.read_bytes() + b"garbage\n" + record.record_line({"kind": "trial", "i": 1}))
    with pytest.raises(InputError, match="line 3 .*corrupt"):
        record.read(str(tmp_path))
    (tmp_path / record.LOG_NAME).write_bytes(b'{"not": "a log"}\n')
    with pytest.raises(InputError, match="not a cpgjax babbling log"):
        record.read(str(tmp_path))


# ---------------------------------------------------------------- the trail and resume


def _world(cmd):
    """A puppet whose marker is an affine function of the two commands (px)."""
    return np.array([400.0 + 600 * cmd[0] - 100 * cmd[1], 250.0 - 500 * cmd[1] + 80 * cmd[0]])


def _live(trials=600, seed=1):
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    path = bab.resample_closed(np.stack([440 + 15 * np.cos(th), 180 + 10 * np.sin(th)], 1), 4.0)
    return tr.make(bab.BabbleConfig(start_trials=1, trials=trials), path, np.zeros(2), np.array([0.13, 0.25]), seed)


def _babble(live, t, i, n, records):
    for _ in range(n):
        if tr.finished(live, t, i):
            break
        plan = tr.propose(live, t, i)
        seen = _world(np.asarray(plan.tried, np.float64))
        records.append({"kind": "trial", "i": i, "cmd": [float(x) for x in np.asarray(plan.tried)], "uv": seen.tolist()})
        t, _ = tr.judge(live, t, plan, i, seen)
        i += 1
    return t, i


def test_live_table_one_sweeps_a_path_and_a_replayed_log_goes_on_identically():
    live = _live()
    whole: list = []
    t_all, n_all = _babble(live, tr.start(live), 0, 10_000, whole)
    assert bool(t_all.done) and n_all < 600  # the path swept within the budget
    # Killed after 57 trials: the replay of what was logged continues exactly as the uninterrupted run.
    part = whole[:57]
    t, rows = tr.replay(live, part)
    assert len(rows) == 57
    rest: list = []
    t_res, n_res = _babble(live, t, 57, 10_000, rest)
    assert part + rest == whole and n_res == n_all and bool(t_res.done)
    # Its training pairs are those of babbling.interesting on the one-trail log, all on the path.
    t2, rows2 = tr.replay(live, whole)
    x, y = bab.interesting(tr.babble_log(live, t2, rows2), 0)
    assert len(x) >= 8 and np.allclose(np.array([_world(c) for c in y]), x)
    assert np.min(np.linalg.norm(x[:, None] - live.path[None], axis=-1), axis=1).max() < 3.0


def test_a_log_of_another_seed_or_with_a_gap_is_refused():
    live = _live()
    recs: list = []
    _babble(live, tr.start(live), 0, 20, recs)
    with pytest.raises(InputError, match="another version or seed"):
        tr.replay(_live(seed=2), recs)
    with pytest.raises(InputError, match="index 6, expected 5"):
        tr.replay(live, recs[:5] + recs[6:])
