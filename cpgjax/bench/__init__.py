"""Benchmarks against peer methods, on the same inputs and by the same measures.

``cpgjax bench peers`` (``bench.peers``): cpgjax (Hopf and Van der Pol bases) against rhythmic DMPs
(``pydmps``, ``bench.dmp``) and an adaptive-frequency-oscillator CPG (our reference implementation of
Righetti & Ijspeert 2006, ``bench.afo``), judged by ``bench.metrics``; ``pip install -e '.[bench]'``.
"""
