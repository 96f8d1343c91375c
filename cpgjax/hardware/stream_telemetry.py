"""What a stream reports: per-tick samples and per-run counts (``Counters`` while it
runs, ``Telemetry`` when asked), and the run's ``Result``.

Telemetry per tick: lateness (wake time - deadline), CPG compute, write time;
per run: achieved rate, overrun fraction, CPG lag, motion and ramp wall time,
stop latency (request to first ramp packet), health queries and answers, line
waits and skips (and each wait's length); with ``--feedback`` the
present-position reads answered and failed, the ticks whose CPG state became
the measured one, the largest deviation seen and each read's time.
``summary()`` is strict JSON: undefined values (percentiles of no samples)
are None.
"""
from __future__ import annotations

from array import array
from typing import NamedTuple

import numpy as np

from cpgjax.hardware.stream_config import DEGRADED_LAG, DEGRADED_SKIPPED


def _pct(a, p):
    return float(np.percentile(a, p)) if len(a) else None


class Telemetry(NamedTuple):
    ticks: int  # packets sent, motion and ramp
    overruns: int  # tick slots skipped while moving (late wake-ups)
    packets: int  # target packets written
    bytes: int
    lateness_us: np.ndarray  # per recorded tick: wake time - deadline
    compute_us: np.ndarray  # the CPG step call
    write_us: np.ndarray  # port writes of the tick
    work_us: np.ndarray  # wake to last write: everything the tick does
    backend: str
    realtime: bool = False  # the loop ran under SCHED_FIFO
    rate: float | None = None  # requested ticks per second
    motion_ticks: int = 0  # ticks sent before the stop (the others are the ramp)
    motion_s: float = 0.0  # wall time from the first tick's deadline to the stop
    ramp_s: float = 0.0  # wall time of the rest ramp
    cpg_lag_s: float = 0.0  # CPG time dropped by the catch-up cap (behind the wall clock)
    stop_latency_s: float | None = None  # stop request (signal handler) to the first ramp packet
    polls: int = 0  # health queries sent
    replies: int = 0  # health answers received and checked
    line_waits: int = 0  # ticks whose target waited for a health reply on the half-duplex line (sent once it was in)
    line_skips: int = 0  # tick slots with no target because a health reply (or a feedback read) held the line through them
    line_wait_us: np.ndarray | None = None  # per waiting tick: its deadline (or wake-up) to the reply being in
    feedback: bool = False  # the stream read the servos' present positions every tick
    feedback_reads: int = 0  # reads answered whole: one good status packet per servo
    feedback_failed: int = 0  # reads timed out or corrupt (those ticks went on with the CPG's own state)
    feedback_held_ticks: int = 0  # ticks whose CPG state became the measured one (a joint over the threshold)
    feedback_max_deviation: float | None = None  # largest |measured - commanded| seen, a fraction of its joint's range
    read_us: np.ndarray | None = None  # per recorded tick with a read: the read's write to its answers (or deadline)
    garbled: int = 0  # health answers the line garbled (counted in replies; GARBLED_IN_A_ROW in a row stop the stream)

    @property
    def slots(self) -> int:
        """Tick slots of the motion: sent, skipped by a late host (overruns) or held by the line (line_skips)."""
        return self.motion_ticks + self.overruns + self.line_skips

    @property
    def overrun_fraction(self) -> float | None:
        return self.overruns / self.slots if self.slots else None

    @property
    def achieved_rate(self) -> float | None:
        """Motion ticks per second of motion; None for less than one tick period of motion."""
        if self.motion_s <= 0 or (self.rate and self.motion_s < 1.0 / self.rate):
            return None
        return self.motion_ticks / self.motion_s

    @property
    def degraded(self) -> bool:
        f = self.overrun_fraction
        return bool((f is not None and f > DEGRADED_SKIPPED) or (self.motion_s > 0 and self.cpg_lag_s > DEGRADED_LAG * self.motion_s))

    def warning(self) -> str:
        """One line on what a degraded run did (see ``degraded``)."""
        f, a = self.overrun_fraction or 0.0, self.achieved_rate
        msg = (f"the host cannot hold {self.rate:g} Hz: {f:.0%} of the tick slots were skipped"
               + (f" (about {a:.0f} Hz reached the servos)" if a is not None else ""))
        if self.cpg_lag_s > 0:
            msg += f"; the CPG fell {self.cpg_lag_s:.3g} s behind the wall clock"
        return msg + "; lower --rate (or try --backend numpy, --realtime)"

    def summary(self) -> dict:
        """Strict-JSON-safe summary: no NaN or infinity (None where undefined)."""
        def pcts(a):
            return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": _pct(a, 100)}

        f, a = self.overrun_fraction, self.achieved_rate
        return {
            "ticks": self.ticks, "overruns": self.overruns, "packets": self.packets, "bytes": self.bytes,
            "backend": self.backend, "realtime": self.realtime,
            "rate_hz": self.rate, "motion_ticks": self.motion_ticks, "motion_s": round(self.motion_s, 6),
            "achieved_hz": None if a is None else round(a, 3), "overrun_fraction": None if f is None else round(f, 6),
            "cpg_lag_s": round(self.cpg_lag_s, 6), "degraded": self.degraded, "ramp_s": round(self.ramp_s, 6),
            "stop_latency_ms": None if self.stop_latency_s is None else round(self.stop_latency_s * 1e3, 3),
            "lateness_us": pcts(self.lateness_us), "compute_us": pcts(self.compute_us),
            "write_us": pcts(self.write_us), "work_us": pcts(self.work_us),
            "polls": self.polls, "replies": self.replies, "line_waits": self.line_waits, "line_skips": self.line_skips,
            "line_wait_us": pcts(self.line_wait_us if self.line_wait_us is not None else np.zeros(0)),
            "feedback": self.feedback, "feedback_reads": self.feedback_reads, "feedback_failed": self.feedback_failed, "garbled": self.garbled,
            "feedback_held_ticks": self.feedback_held_ticks,
            "feedback_max_deviation": None if self.feedback_max_deviation is None else round(self.feedback_max_deviation, 6),
            "read_us": pcts(self.read_us if self.read_us is not None else np.zeros(0)),
        }


class Result(NamedTuple):
    reason: str  # why it stopped, one line
    code: int  # process exit status: 0 done, 1 fault, 130 SIGINT, 143 SIGTERM
    rested: bool  # the commands reached the rest pose
    released: bool  # the release packets were written
    telemetry: Telemetry
    final: np.ndarray  # last commanded joint values [N]


class Counters:
    """The running counts and sample buffers of one stream (``telemetry()`` reads them out)."""

    def __init__(self, backend: str, rate: float, feedback: bool = False):
        self.backend, self.rate, self.feedback = backend, float(rate), bool(feedback)
        self.T = 1.0 / rate
        self.lat, self.comp, self.wr, self.work, self.waits = array("d"), array("d"), array("d"), array("d"), array("d")
        self.reads = array("d")
        self.fb_ok = self.fb_failed = self.fb_held = 0
        self.fb_max_dev: float | None = None
        self.ticks = self.overruns = self.packets = self.nbytes = 0
        self.polls = self.replies = self.line_waits = self.line_skips = 0
        self.garbled = 0
        self.motion_ticks = 0
        self.lag_steps = 0  # CPG steps the catch-up cap dropped
        self.motion_s = self.ramp_s = 0.0
        self.realtime = False  # the loop ran under SCHED_FIFO

    def record(self, late: float, compute_us: float, w0: float, w1: float, woke: float, read_s: float = 0.0) -> None:
        """One motion tick's samples: lateness, CPG compute, write time (less the feedback read's
        ``read_s`` between its writes), wake-to-last-write, and the read's time if it had one."""
        self.lat.append(late * 1e6)
        self.comp.append(compute_us)
        self.wr.append((w1 - w0 - read_s) * 1e6)
        self.work.append((w1 - woke) * 1e6)
        if read_s:
            self.reads.append(read_s * 1e6)

    def telemetry(self, stop_latency_s: float | None, samples: bool = True) -> Telemetry:
        """The counts so far. ``samples=False``: no views of the sample arrays (a view would stop
        the loop appending to them), as for the mid-run degraded check."""
        arrays = (np.frombuffer(a) for a in (self.lat, self.comp, self.wr, self.work)) if samples else (np.zeros(0),) * 4
        return Telemetry(self.ticks, self.overruns, self.packets, self.nbytes, *arrays, self.backend,
                         self.realtime, self.rate, self.motion_ticks, self.motion_s, self.ramp_s,
                         self.lag_steps * self.T, stop_latency_s, self.polls, self.replies,
                         self.line_waits, self.line_skips, np.frombuffer(self.waits) if samples else np.zeros(0),
                         self.feedback, self.fb_ok, self.fb_failed, self.fb_held, self.fb_max_dev,
                         np.frombuffer(self.reads) if samples else np.zeros(0), self.garbled)
