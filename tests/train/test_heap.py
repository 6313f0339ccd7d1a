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
        # The count is not constant: a frozen object freed by its reference count leaves it.
        # A second freeze would add these new objects; a nested block must neither add nor
        # unfreeze.
        new = [[] for _ in range(1000)]
        frozen = gc.get_freeze_count()
        with frozen_heap():  # nested: the outer freeze stays as it is
            assert 0 < gc.get_freeze_count() <= frozen
        assert 0 < gc.get_freeze_count() <= frozen
        del new
    assert gc.get_freeze_count() == 0
