"""Working ahead (`common.prefetch`): results in input order, at most `ahead` items in flight, an
item's error raised at its turn, imports on a background thread."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from common.prefetch import import_ahead, prefetched


def test_results_come_in_input_order_whatever_finishes_first() -> None:
    rng = np.random.default_rng(3)
    delays = rng.uniform(0, 0.004, size=60)

    def slow_square(i: int) -> int:
        time.sleep(delays[i])
        return i * i

    assert list(prefetched(slow_square, range(60), threads=3, ahead=5)) == [i * i for i in range(60)]
    assert list(prefetched(slow_square, range(10), threads=0)) == [i * i for i in range(10)]


def test_no_more_than_ahead_items_are_taken_before_their_results_are_used() -> None:
    taken = []
    lock = threading.Lock()

    def items():
        for i in range(40):
            with lock:
                taken.append(i)
            yield i

    seen = 0
    for value in prefetched(lambda i: i, items(), threads=2, ahead=4):
        seen += 1
        with lock:
            assert len(taken) - seen <= 4, (len(taken), seen)
        assert value == seen - 1
    assert seen == 40


def test_an_item_error_is_raised_at_its_turn_after_the_earlier_results() -> None:
    def fn(i: int) -> int:
        if i == 5:
            raise ValueError("frame 5 is unreadable")
        return i

    got = []
    with pytest.raises(ValueError, match="frame 5"):
        for value in prefetched(fn, range(20), threads=2, ahead=3):
            got.append(value)
    assert got == [0, 1, 2, 3, 4]


def test_import_ahead_loads_modules_and_ignores_one_that_is_missing() -> None:
    sys.modules.pop("colorsys", None)
    thread = import_ahead(["no_such_module_for_pomp", "colorsys"])
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert "colorsys" in sys.modules
