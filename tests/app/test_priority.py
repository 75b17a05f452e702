"""Niced thread pools (app/services/priority.py) and which event subscribers need large arrays."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from app.services import events
from app.services.priority import low_priority_pool, lower_thread_priority


def _my_nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def test_pool_threads_are_niced_and_the_caller_is_not():
    base = _my_nice()
    pool = low_priority_pool(2, 7, "test-low")
    try:
        values = {pool.submit(_my_nice).result() for _ in range(8)}
        names = {pool.submit(lambda: threading.current_thread().name).result() for _ in range(4)}
    finally:
        pool.shutdown()
    assert values == {min(19, base + 7)}
    assert all(n.startswith("test-low") for n in names)
    assert _my_nice() == base  # per thread: the rest of the process keeps its priority


def test_priority_bounds_are_checked():
    with pytest.raises(ValueError, match="nice"):
        low_priority_pool(1, 25, "x")
    with pytest.raises(ValueError, match="nice"):
        lower_thread_priority(-1)
    # nice 0 leaves the thread as it is
    pool = low_priority_pool(1, 0, "zero")
    try:
        assert pool.submit(_my_nice).result() == _my_nice()
    finally:
        pool.shutdown()


def test_wants_arrays_only_for_subscribers_that_use_them():
    before = events.wants_arrays()
    got = []
    summarising = events.subscribe(lambda kind, p: got.append(events.jsonable(p)), summarises_arrays=True)
    try:
        if not before:  # nothing else in this process draws: a summarising fan-out needs no arrays
            assert events.wants_arrays() is False
        drawing = events.subscribe(lambda kind, p: None)
        assert events.wants_arrays() is True
        drawing()
        assert events.wants_arrays() is before
        events.publish("live.frame", {"points_W": np.zeros((100, 3))})
        assert got[-1]["points_W"] == {"shape": [100, 3], "dtype": "float64"}
    finally:
        summarising()
    assert events.wants_arrays() is before
