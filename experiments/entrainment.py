"""The Laikago leg network following an external rhythm (0.7 .. 1.4 x its own), a phase reset on an event, and a
limb held by a hand and released, measured against the network targets (docs/networks.md).

    python experiments/entrainment.py [--out DIR] [--data laikago_walk.npy] [--quick]
"""
import argparse

from cpgjax.network import scenarios


def get_config(quick: bool = False, data: str | None = None):
    cfg = scenarios.entrain_config(data=data)
    if quick:  # a shrunken run for smoke tests
        cfg = scenarios.quick(cfg)
    return cfg


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/entrainment")
    ap.add_argument("--data", default=None, help="laikago_walk.npy (default: ../shared/data/mocap beside the repo)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    print(scenarios.format_entrainment(scenarios.entrainment(get_config(a.quick, a.data), a.out)))
