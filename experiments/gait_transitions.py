"""Four Laikago leg CPGs coupled as a quadruped: every gait preset locked, walk -> trot -> bound, frequency and
amplitude changes, measured against the network targets (docs/networks.md).

    python experiments/gait_transitions.py [--out DIR] [--data laikago_walk.npy] [--quick]
"""
from cpgjax.network import scenarios


def get_config(quick: bool = False, data: str | None = None):
    cfg = scenarios.gait_config(data=data)
    if quick:  # a shrunken run for smoke tests
        cfg = scenarios.quick(cfg)
    return cfg


if __name__ == "__main__":
    scenarios.main(__doc__, "out/gaits", get_config, scenarios.gait_transitions, scenarios.format_gaits)
