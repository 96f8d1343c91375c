"""The rig's serial side: an emulated Maestro whose servo positions set the
simulated puppet's spools, and the calibration that says how.

Channel i drives servo i of the marionette (``puppet.SERVOS`` order: lelbow,
lhand, relbow, rhand, lknee, lfoot, rknee, rfoot); channels 8..23 exist (a
Mini Maestro 24) but drive nothing. A channel's pulse width p (µs, the
Maestro's quarter-µs position / 4) maps linearly onto the spool's reeled
string length over the whole actuator range [0, L] (L = 0.25 m):

    length = (p - pulse_range[0]) / (pulse_range[1] - pulse_range[0]) * L

clamped to [0, L]. A channel sending no pulses (target 0: never set, or
released) holds its spool at the env's idle length (``EnvConfig.hold``), as
the simulated demo holds servos an experiment does not move.

The written ``servos.toml`` is the inverse of that map in the format
``cpgjax.hardware.calibration`` reads: joint k (the CPG's k-th output, in m
reeled) plays the k-th listed servo on its channel, joint_range = [0, L],
pulse_range as above, limits = the env's active range for that servo, rest =
the idle length, max_speed = the env's servo speed (m/s). So a CPG fitted on
spool commands (``cpgjax imitate``) streams onto the rig unchanged.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax.hardware.emulator_maestro import MaestroEmulator
from cpgjax.marionette import env as menv

HEADER = "# cpgjax rig calibration"  # the first line of every file the rig writes (and may rewrite)
KEEP_HISTORY = 1000  # target packets the emulator remembers (it runs for hours)


class ServoMap(NamedTuple):
    pulse_lo: float  # µs at length 0
    pulse_hi: float  # µs at length ``length_hi``
    length_hi: float  # m: the spools' full reel (actuator ctrlrange top)
    off_length: float  # m: where a channel with no pulses holds its spool
    nservo: int  # servos on channels 0..nservo-1


def servo_map(pulse_range, mj_model, env_config: menv.EnvConfig) -> ServoMap:
    lo, hi = (float(x) for x in mj_model.actuator_ctrlrange[0])
    if lo != 0.0:
        raise ValueError("the rig's map assumes spool ranges that start at 0 m")
    return ServoMap(float(pulse_range[0]), float(pulse_range[1]), hi, float(env_config.hold), int(mj_model.nu))


def spool_lengths(smap: ServoMap, positions_qus) -> np.ndarray:
    """Maestro positions (quarter-µs, channel order, >= nservo of them) -> spool lengths [nservo], m."""
    q = np.asarray(positions_qus[: smap.nservo], np.float64)
    u = (q / 4.0 - smap.pulse_lo) / (smap.pulse_hi - smap.pulse_lo)
    length = np.clip(u, 0.0, 1.0) * smap.length_hi
    return np.where(q > 0, length, smap.off_length)


def pulse_of(smap: ServoMap, length) -> np.ndarray:
    """Inverse of ``spool_lengths`` for pulsing channels: spool length (m) -> µs."""
    u = np.asarray(length, np.float64) / smap.length_hi
    return smap.pulse_lo + u * (smap.pulse_hi - smap.pulse_lo)


def calibration_text(smap: ServoMap, servos, env_config: menv.EnvConfig, active_range) -> str:
    """``servos.toml`` for the listed servos (joint k plays ``servos[k]``);
    ``active_range`` maps a servo index to its (low, high) limits in m."""
    lines = [
        HEADER + " (written by `cpgjax rig`; rewritten on each start). Stream onto the rig with:",
        "#   cpgjax stream MODEL --device maestro:PTY --calibration THIS_FILE",
        "# Joint values are spool lengths in m reeled (what `cpgjax imitate` fits); channel i drives servo i of",
        "# the marionette (lelbow, lhand, relbow, rhand, lknee, lfoot, rknee, rfoot).",
        "",
        "[controller]",
        'kind = "maestro"',
        'model = "mini"',
        'protocol = "compact"',
        "crc = false",
        "reply_timeout = 0.25",
    ]
    for k, s in enumerate(servos):
        lo, hi = active_range(s)
        rest = min(max(env_config.hold, lo), hi)
        lines += [
            "",
            "[[servo]]",
            f"joint = {k}",
            f"channel = {int(s)}",
            f"joint_range = [0.0, {smap.length_hi:.6g}]",
            f"pulse_range = [{smap.pulse_lo:.6g}, {smap.pulse_hi:.6g}]",
            "sign = 1",
            "offset = 0.0",
            f"limits = [{lo:.6g}, {hi:.6g}]",
            f"rest = {rest:.6g}",
            f"max_speed = {env_config.servo_speed:.6g}",
        ]
    return "\n".join(lines) + "\n"


class RigMaestro(MaestroEmulator):
    """The Maestro emulator, remembering only its last ``KEEP_HISTORY`` target packets, with the
    time of the last one (for the serial-to-motion latency) and a consistent copy of its positions."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.last_target_time = None  # time.monotonic() the last target packet was read
        self._moved_time = None  # the same, once the servo positions have taken that packet

    def handle(self, chunk, now):
        before = self.target_packets
        reply = super().handle(chunk, now)
        if self.target_packets != before:
            self.last_target_time = now
        if len(self.history) > 2 * KEEP_HISTORY:
            del self.history[:-KEEP_HISTORY]
            del self.times[:-KEEP_HISTORY]
        return reply

    def timers(self, now):
        super().timers(now)
        self._moved_time = self.last_target_time

    def snapshot(self) -> tuple[list, float | None]:
        """(positions in quarter-µs per channel, read time of the last target packet they follow), read together."""
        with self.lock:
            return list(self.positions), self._moved_time
