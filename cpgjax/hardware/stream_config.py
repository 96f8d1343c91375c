"""The stream's settings (``StreamConfig``) and the loop's fixed tunings."""
from __future__ import annotations

from typing import NamedTuple

# Highest --rate accepted. Servos cannot use more: hobby servos take one pulse
# every 3-20 ms (the Maestro's pulse period), DYNAMIXEL X servos run their
# position loop at about 1 kHz; and 0.5 ms is about the shortest tick a Python
# loop on a stock (non-PREEMPT_RT) kernel keeps, its per-tick work being tens
# of µs and its wake-up jitter up to ~100 µs. Above it, ticks would be skipped
# anyway, so it is refused rather than degraded.
MAX_RATE = 2000.0
# Longest sleep between two looks at the stop request (and the CPG catch-up's
# compute cap per tick): a signal takes effect within about this plus one tick.
STOP_CHECK_S = 0.005
CATCHUP_BUDGET_S = 0.005
# Degraded: over this fraction of the tick slots skipped, or the CPG this
# fraction of the motion time behind the wall clock. The warning waits for
# WARN_AFTER_S of motion (a start-up stall is not a rate the host cannot hold).
DEGRADED_SKIPPED = 0.10
DEGRADED_LAG = 0.01
WARN_AFTER_S = 1.0
# While a tick waits for a health reply on the half-duplex line, the port is read this often.
LINE_POLL_S = 0.0002


class StreamConfig(NamedTuple):
    rate: float = 100.0  # Hz
    duration: float | None = None  # s of wall time in motion, None = until stopped
    speed: float = 1.0  # initial speed factor (omega multiplier)
    amplitude: float = 1.0  # initial amplitude factor (scale multiplier)
    tau: float = 0.5  # s, time constant of the speed/amplitude filter
    method: str = "euler"  # CPG integration: "euler" (seed eq. 8) or "rk4"
    backend: str = "auto"  # host step: "auto", "numpy" or "jax"
    poll_period: float = 0.1  # s between health queries (0 = never)
    spin: float = 0.0003  # s busy-waited before each deadline (sleep granularity)
    rest_tolerance: float = 1e-3  # fraction of each joint range counted as "at rest"
    max_ramp: float = 10.0  # s of wall time: the rest ramp gives up after this
    warmup_ticks: int = 0  # ticks whose telemetry is not recorded (caches, first writes)
    realtime: int = 0  # SCHED_FIFO priority for the loop (1..99; 0 = normal scheduling)
    feedback: bool = False  # read the servos' present positions every tick and close the loop (DYNAMIXEL; ``stream_feedback``)
    feedback_threshold: float = 0.05  # |measured - commanded| over this fraction of a joint's calibrated range: the CPG takes the measured state
