"""Progress bars on stderr for the imitation stages (tqdm, drawn only when enabled)."""
from __future__ import annotations

import sys
from contextlib import contextmanager

from tqdm import tqdm


def bar(desc: str, total: int | None, enabled: bool = True):
    return tqdm(total=total, desc=desc, disable=not enabled, file=sys.stderr, leave=True, dynamic_ncols=True)


@contextmanager
def step(desc: str, enabled: bool = True):
    """A one-step bar around a stage that cannot report progress of its own."""
    b = bar(desc, 1, enabled)
    try:
        yield
        b.update(1)
    finally:
        b.close()
