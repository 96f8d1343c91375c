"""The Laikago leg network following an external rhythm (0.7 .. 1.4 x its own), a phase reset on an event, and a
limb held by a hand and released, measured against the network targets (docs/networks.md).

    python experiments/entrainment.py [--out DIR] [--data laikago_walk.npy] [--quick]
"""
from cpgjax.network import scenarios


def get_config(quick: bool = False, data: str | None = None):
    cfg = scenarios.entrain_config(data=data)
    if quick:  # a shrunken run for smoke tests
        cfg = scenarios.quick(cfg)
    return cfg


if __name__ == "__main__":
    scenarios.main(__doc__, "out/entrainment", get_config, scenarios.entrainment, scenarios.format_entrainment)
