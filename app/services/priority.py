"""Thread pools below the live path's priority: planning must never starve a robot's frames.

Linux schedules threads, and ``setpriority(PRIO_PROCESS, tid)`` with a thread's id changes that thread
only (a documented departure from POSIX, see setpriority(2)), so a pool can run its work niced inside
the service process. An unprivileged thread cannot lower its nice value again, hence pools of their own
rather than niced request threads. Python threads share the GIL: a niced thread preempted while holding
it delays the others until it runs again (a few scheduler ticks), far less than it would take from them
at full priority.
"""

from __future__ import annotations

import logging
import os
import threading
from concurrent.futures import ThreadPoolExecutor

log = logging.getLogger(__name__)


def lower_thread_priority(nice: int) -> int | None:
    """Add ``nice`` (0..19) to the calling thread's nice value; the value it ends with, or None where the
    platform has no per-thread priority."""
    if not 0 <= nice <= 19:
        raise ValueError(f"nice: expected 0..19, got {nice}")
    if not hasattr(os, "setpriority"):
        return None
    tid = threading.get_native_id()
    try:
        value = min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice)
        if nice:
            os.setpriority(os.PRIO_PROCESS, tid, value)
        return value
    except OSError as exc:  # a sandbox without the call: the pool still works, at normal priority
        log.warning("could not lower a thread's priority: %s", exc)
        return None


def low_priority_pool(max_workers: int, nice: int, name: str) -> ThreadPoolExecutor:
    """A thread pool whose threads run ``nice`` steps below the process's priority."""
    if not 0 <= nice <= 19:
        raise ValueError(f"nice: expected 0..19, got {nice}")
    return ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix=name,
                              initializer=lower_thread_priority, initargs=(nice,))
