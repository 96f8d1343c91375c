"""cpgjax vs rhythmic DMPs vs an adaptive-frequency-oscillator CPG on the same loops: the same as
``cpgjax bench peers`` (see ``cpgjax/bench/peers.py``; needs ``pip install -e '.[bench]'``).

    python benchmarks/peers.py [--out DIR] [--quick] [DEMO ...]
"""
import sys

from cpgjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "peers", *sys.argv[1:]]))
