"""``frozen_heap()``: the objects alive before a long loop left out of Python's cyclic garbage
collector while it runs.

Each step of a vector env makes one info dict per slot (20 480 at B = 1024 copies of N = 10
pairs), and the collector's full passes walk every tracked object of the process: torch, SB3,
the model and the envs included. Frozen, those are skipped; each step's dicts still go when
their step's infos are dropped. On this 2-core machine, B = 1024, N = 10, the batched shielded
step took 247-273 ms with the collector as is, 181 with the heap frozen and 153 with the
collector off (``python -m benchmarks.vector`` measures sampling under it).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

__all__ = ["frozen_heap"]


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Collect once, freeze what is alive (``gc.freeze``), run the block, unfreeze; inside
    another frozen block (or with a heap frozen by the caller) it leaves the freeze alone."""
    if gc.get_freeze_count():
        yield
        return
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
