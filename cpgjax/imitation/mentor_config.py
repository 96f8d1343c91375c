"""The scripted mentor's settings: the path it draws, how it is placed in the imitator's reach, and how
the puppeteer plays the hand-held control (``imitation.mentor``)."""
from __future__ import annotations

from typing import NamedTuple


class MentorConfig(NamedTuple):
    shape: str = "heart"  # a 2-D shape of cpgjax.shapes, or a .npy/.csv file of [M, 2] points of one loop
    period: float = 4.0  # s per loop
    loops: float = 4.5  # loops filmed (after the lead-in)
    lead_in: float = 4.0  # s the puppeteer spends taking up the strings and reaching the path (not filmed)
    size: float = 0.0  # px, longer side of the drawn path; 0: as large as the reachable region allows x fill
    fill: float = 0.75  # fraction of the largest path that fits the region with the margin
    max_size: float = 90.0  # px cap on the automatic size
    margin: float = 8.0  # px the path keeps from the border of the reachable region
    centre: tuple = ()  # (u, v) px; empty: where the largest path fits
    horizon: int = 12 # frames the puppeteer looks ahead
    damping: float = 0.05  # Gauss-Newton damping (relative to the normal matrix's scale)
    max_speed: float = 0.25  # m/s of the bar (and 2.5 rad/s of its roll)
    bar_start: tuple = (0.16, -0.04, 1.0, 0.0, 0.0)  # (x, y, z, roll, yaw) where the lead-in starts: strings slack
    use_depth: bool = True  # the puppeteer also moves the bar toward / away from the camera ...
    use_yaw: bool = True  # ... and turns it about the vertical
    probe: int = 10  # settles per edge of the servo box when probing the reachable region
    lag: float = 0.0  # two limbs: fraction of a period the right palm runs behind the left (0: mirrored, in step)


def default_config(**overrides) -> MentorConfig:
    return MentorConfig()._replace(**overrides)
