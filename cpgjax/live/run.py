"""One babbling session on a real rig: Table I over serial and camera, then the
inverse model and its reprojection on the rig (``Session.run``).

Each trial: ``trail.propose`` gives the command; the servos slew to it; the
picture is watched until it settles (``settle``); the pair is appended to the
log; ``trail.judge`` moves the trail on. A resumed session first replays the
log's trials (``trail.replay``), so it continues with trial n where the log
holds n. Once the last goal is met, the inverse MLP is trained on the
interesting pairs (``babbling.interesting``, ``fit_inverse``) and saved as
``inverse.npz`` (``inverse.save_inverse``, what ``cpgjax imitate`` loads); then
it is commanded at every path point, each reading logged as a ``reproject``
record, and the seen error is reported in % of the path's size.

Every stop ends the same way: the servos ramp to rest under the calibration's
slew limit (not when the port is gone), are released, and the session returns an
``Outcome``: exit status and one line. SIGINT/SIGTERM: 130/143; camera lost,
marker lost for ``marker_timeout`` s, port lost, a device fault, an unswept path
within the budget: 1.
"""
from __future__ import annotations

import json
import os
import sys
import time
from typing import NamedTuple

import numpy as np

from cpgjax import files
from cpgjax.imitation import babbling as bab
from cpgjax.imitation import inverse as inv_io
from cpgjax.hardware.stream_port import Fault, PortDead
from cpgjax.hardware.stream_start import Stopped
from cpgjax.hardware.stream_stop import Stop, signal_code
from cpgjax.live import record, settle
from cpgjax.live import trail as tr

REPORT_NAME = "report.json"
INVERSE_NAME = "inverse.npz"


class Settings(NamedTuple):
    settle: settle.SettleConfig = settle.SettleConfig()
    marker_timeout: float = 5.0  # s without the marker before the run stops (a 2 s hand over it is waited out)
    inverse_width: int = 32
    inverse_steps: int = 3000
    progress_every: float = 10.0  # s between progress lines (0: none)


class Outcome(NamedTuple):
    code: int  # exit status
    line: str  # what happened, one line
    report: dict


class Halt(Exception):
    """End the session: ``code``, why; ``ramp`` False when the port is gone."""

    def __init__(self, why: str, code: int = 1, ramp: bool = True):
        super().__init__(why)
        self.why, self.code, self.ramp = why, code, ramp


def _say(line: str) -> None:
    print(f"cpgjax babble: {line}", file=sys.stderr, flush=True)


class Session:
    def __init__(self, out_dir: str, live: tr.Live, servos, camera, appender: record.Appender, stop: Stop,
                 records: list, session: int, settings: Settings, preview=None, say=_say, replayed=None):
        self.out, self.live, self.servos, self.camera, self.log = out_dir, live, servos, camera, appender
        self.stop, self.s, self.preview, self.say = stop, settings, preview, say
        self.session = session
        self.trials = [r for r in records if r.get("kind") == "trial"]
        self.reproj = [r for r in records if r.get("kind") == "reproject"]
        self.seq = 0
        self.t_start = time.monotonic()
        self.n_new = 0
        self.t_say = time.monotonic()
        self.unsettled = 0
        self.trail = None  # the trail so far (the report says how far babbling got, also after a stop)
        self.replayed = replayed  # (trail, rows) of the logged trials, if the caller replayed them already

    # ------------------------------------------------------------ seeing

    def _check(self) -> None:
        if self.stop.reason is not None:
            raise Stopped()

    def observe(self, t_move: float) -> settle.Verdict:
        """The marker once the picture has settled after a move that ended at ``t_move``."""
        s = settle.Settler(self.s.settle, t_move)
        t_seen = time.monotonic()
        while True:
            self._check()
            self.servos.hold()
            f = self.camera.next(self.seq, 0.03)
            if f is None:
                if self.camera.lost is not None:
                    raise Halt(f"camera lost: {self.camera.lost}")
            else:
                self.seq = f.seq
                if f.uv is not None:
                    t_seen = f.t
                v = s.feed(f.t, f.uv)
                if v is not None:
                    return v
            if time.monotonic() - t_seen > self.s.marker_timeout:
                raise Halt(f"marker not seen for {self.s.marker_timeout:g} s (covered, out of the picture, or --marker-rgb "
                           "does not match it)")

    def measure(self, cmd) -> settle.Verdict:
        self.servos.check()
        self.servos.move(cmd)
        return self.observe(time.monotonic())

    def _append(self, kind: str, i: int, cmd, v: settle.Verdict) -> dict:
        r = {"kind": kind, "i": i, "cmd": [float(x) for x in np.asarray(cmd)], "uv": [float(x) for x in v.uv],
             "t": time.time(), "settled": bool(v.settled), "session": self.session}
        self.log.append(r)
        self.n_new += 1
        self.unsettled += not v.settled
        return r

    # ------------------------------------------------------------ babbling

    def babble(self):
        """Table I until the last goal is met or the budget is spent: (trail, rows)."""
        live = self.live
        t, rows = self.replayed if self.replayed is not None else tr.replay(live, self.trials, record.LOG_NAME)
        rows = list(rows)
        self.trail = t
        if self.preview is not None:
            self.preview.trail.extend(r["uv"] for r, row in zip(self.trials, rows) if row[4])
        i = len(self.trials)
        if i:
            self.say(f"resuming at trial {i} ({'path swept' if bool(t.done) else f'{int(t.j)} goals met'})")
        while not tr.finished(live, t, i):
            plan = tr.propose(live, t, i)
            if self.preview is not None:
                self.preview.goal = np.asarray(plan.goal)
            v = self.measure(np.asarray(plan.tried, np.float64))
            self.trials.append(self._append("trial", i, plan.tried, v))
            t, row = tr.judge(live, t, plan, i, v.uv)
            self.trail = t
            rows.append(row)
            if self.preview is not None and row[4]:
                self.preview.trail.append(v.uv.tolist())
            i += 1
            self._progress(t, i)
        return t, rows

    def _progress(self, t, i: int) -> None:
        now = time.monotonic()
        if not self.s.progress_every or now - self.t_say < self.s.progress_every:
            return
        self.t_say = now
        n_goals = int(t.n_app) + len(self.live.path)
        rate = (now - self.t_start) / max(self.n_new, 1)
        self.say(f"trial {i}/{self.live.config.start_trials + self.live.config.trials}: {int(t.j)} of {n_goals} goals met "
                 f"({int(t.n_app)} on the way to the path), {rate:.2f} s a trial")

    # ------------------------------------------------------------ the inverse model

    def fit(self, t, rows) -> bab.InverseModel:
        log = tr.babble_log(self.live, t, rows)
        inverse = bab.fit_inverse(log, puppet_index=0, width=self.s.inverse_width, steps=self.s.inverse_steps)
        inv_io.save_inverse(os.path.join(self.out, INVERSE_NAME), inverse)
        return inverse

    def reproject(self, inverse) -> np.ndarray:
        """The marker seen at each path point's predicted command [P, 2] (the log's readings first)."""
        path = self.live.path.astype(np.float64)
        cmds = np.clip(bab.predict(inverse, path), self.live.low, self.live.high)
        seen = [r["uv"] for r in self.reproj]
        if seen:
            self.say(f"resuming the reprojection at point {len(seen)} of {len(path)}")
        for j in range(len(seen), len(path)):
            if self.preview is not None:
                self.preview.goal = path[j]
            v = self.measure(cmds[j])
            self.reproj.append(self._append("reproject", j, cmds[j], v))
            seen.append(v.uv.tolist())
        return np.asarray(seen, np.float64)

    # ------------------------------------------------------------ the session

    def run(self) -> Outcome:
        report: dict = {"session": self.session}
        try:
            self.servos.start()
            t, rows = self.babble()
            if not bool(t.done):
                raise Halt(f"the path was not swept within {self.live.config.trials} trials ({int(t.j)} of "
                           f"{int(t.n_app) + len(self.live.path)} goals met): --resume {self.out} --trials N with a larger N goes on")
            self.say(f"path swept in {int(t.used)} trials; training the inverse model on the interesting pairs")
            inverse = self.fit(t, rows)
            seen = self.reproject(inverse)
            report.update(self._reproject_report(seen))
            rested = self.servos.rest()
            released = self.servos.release()
            code, line = 0, (f"done: path swept in {int(t.used)} trials, reprojection {report['reprojection_pct']:.2f} % of the "
                             f"path's size (mean {report['reprojection_px']:.2f} px); {self._ended(rested, released)}")
        except (Halt, Stopped, PortDead, Fault, Exception, KeyboardInterrupt) as e:
            code, line = self._stopped(e)
        if self.trail is not None:
            report.update(self._babble_report(self.trail))
        report.update(self._session_report(code, line))
        self._write_report(report)
        return Outcome(code, line, report)

    def _stopped(self, e: BaseException):
        if isinstance(e, Stopped) or (isinstance(e, KeyboardInterrupt) and self.stop.reason):
            why, code, ramp = f"stopped by {self.stop.reason}", signal_code(self.stop.reason) or 130, True
        elif isinstance(e, KeyboardInterrupt):
            why, code, ramp = "interrupted", 130, True
        elif isinstance(e, Halt):
            why, code, ramp = e.why, e.code, e.ramp
        elif isinstance(e, PortDead):
            why, code, ramp = f"serial port lost ({e})", 1, False
        elif isinstance(e, Fault):
            why, code, ramp = f"device fault: {e}", 1, True
        else:
            why, code, ramp = f"{type(e).__name__}: {e}", 1, True
        if not ramp:
            how = "servos left to the device-side timeout"
        else:
            try:
                rested = self.servos.rest()
                released = self.servos.release() if rested is not None else False
                how = self._ended(rested, released)
            except Exception as e2:  # noqa: BLE001 - the stop path must end in one line, whatever the port does
                how = f"could not ramp to rest ({type(e2).__name__})"
        n = len(self.trials) + len(self.reproj)
        return code, f"{why}; {how}; {n} pairs in {os.path.join(self.out, record.LOG_NAME)} (--resume {self.out} goes on)"

    def _ended(self, rested, released) -> str:
        if rested is None:
            return "serial port lost while ramping to rest; servos left to the device-side timeout"
        what = "ramped to rest and " if rested else "did not reach rest, "
        return what + (f"released {len(self.servos.cal.servos)} servo(s)" if released else "could NOT release the servos")

    def _babble_report(self, t) -> dict:
        return {"swept": bool(t.done), "trials_used": int(t.used), "trials_logged": len(self.trials), "goals_met": int(t.j),
                "goals": int(t.n_app) + len(self.live.path), "approach_goals": int(t.n_app),
                "start_marker": [float(x) for x in np.asarray(t.m0)]}

    def _reproject_report(self, seen) -> dict:
        path = self.live.path.astype(np.float64)
        err = np.linalg.norm(seen - path, axis=1)
        size = bab.path_size(path)
        return {"path_size_px": size, "reprojection_px": float(err.mean()), "reprojection_max_px": float(err.max()),
                "reprojection_pct": float(100 * err.mean() / size), "reprojection_points": len(path)}

    def _session_report(self, code: int, line: str) -> dict:
        return {"exit_status": code, "result": line, "session_wall_s": time.monotonic() - self.t_start,
                "pairs_this_session": self.n_new, "unsettled_this_session": self.unsettled,
                "babbling_wall_s": _babbling_wall(self.trials)}

    def _write_report(self, report: dict) -> None:
        try:
            name = REPORT_NAME if self.session == 1 else f"report-{self.session}.json"
            with files.atomic_open(os.path.join(self.out, name), "w", encoding="utf-8") as f:
                f.write(json.dumps(report, indent=1, allow_nan=False) + "\n")
        except (OSError, ValueError) as e:
            self.say(f"warning: report not written ({e})")


def _babbling_wall(trials: list) -> float:
    """Wall seconds the logged trials took, summed over the sessions (a resume's gap left out)."""
    total = 0.0
    by: dict = {}
    for r in trials:
        by.setdefault(r.get("session", 1), []).append(r["t"])
    for ts in by.values():
        total += max(ts) - min(ts)
    return float(total)
