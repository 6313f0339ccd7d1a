"""train.heap.frozen_heap: what was alive is frozen for the block, and unfrozen after it."""

from __future__ import annotations

import gc

from train.heap import frozen_heap


def test_frozen_heap_freezes_for_the_block_only() -> None:
    assert gc.get_freeze_count() == 0
    with frozen_heap():
        assert gc.get_freeze_count() > 0
        garbage = []
        garbage.append(garbage)  # a cycle made inside is still collected
        del garbage
        assert gc.collect() >= 1
        frozen = gc.get_freeze_count()
        with frozen_heap():  # nested: the outer freeze stays as it is
            assert gc.get_freeze_count() == frozen
        assert gc.get_freeze_count() == frozen
    assert gc.get_freeze_count() == 0
