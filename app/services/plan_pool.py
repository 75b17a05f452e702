"""Where a worker builds plans: below the live path's priority, so operators never starve robots' frames.

``plan_processes`` > 0 (the default): in a pool of that many planner processes, niced ``plan_nice``
steps. A process of its own shares no GIL with the frame threads, so the kernel's priority holds fully:
a plan takes only the CPU the live path leaves. The pool starts with the service (in the background:
a planner process imports the planner, ≈ 2-3 s) and is started again if a planner process dies (a plan
that was running then is tried once more). The inputs travel by pickle (the door spec, the occupancy
map, the robot's URDF name: the robot model is built in the planner process, once per URDF), the
PlanResult comes back the same way.

``plan_processes`` = 0: on ``plan_threads`` niced threads of the worker itself (app/services/priority.py;
they still share the GIL with the frame threads). The tests' in-process apps use this.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from app.services import planning as plan_svc
from app.services.priority import low_priority_pool

log = logging.getLogger(__name__)


def _init_planner_process(nice: int, service_pid: int) -> None:
    if nice:
        os.nice(nice)
    # A planner outlives no service worker, even one SIGKILLed (PR_SET_PDEATHSIG would follow the thread
    # that happened to spawn this process, and request threads come and go): it watches its parent.
    threading.Thread(target=_exit_with, args=(service_pid,), daemon=True, name="planner-watch").start()
    plan_svc.require("pipeline.planning.door_plan", "plan_door_opening")  # import the planner now, not at a plan


def _exit_with(service_pid: int) -> None:
    while os.getppid() == service_pid:
        time.sleep(1.0)
    os._exit(0)


def _warm() -> int:
    return os.getpid()


def plan_in_this_process(door, face, urdf: str, occupancy, base_start, q_start, config):
    """``run_plan`` with the robot model built (once, cached) here from its URDF name."""
    return plan_svc.run_plan(door, face, plan_svc.robot_model(urdf), occupancy, base_start, q_start, config)


class PlanPool:
    def __init__(self, processes: int, threads: int, nice: int):
        if processes < 0:
            raise ValueError(f"plan_processes: expected >= 0, got {processes}")
        self.processes, self.nice = processes, nice
        self._threads = low_priority_pool(threads, nice, "doorkit-plan")
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        if processes:
            self._process_pool().submit(_warm)  # start the planner processes now, in the background

    def _process_pool(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                # spawn, never fork: the service is threaded (uvicorn, the bus, the live pools)
                self._pool = ProcessPoolExecutor(max_workers=self.processes,
                                                 mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_init_planner_process,
                                                 initargs=(self.nice, os.getpid()))
            return self._pool

    def _discard(self, pool: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is pool:
                self._pool = None
        pool.shutdown(wait=False, cancel_futures=True)

    def planner_pids(self) -> list[int]:
        """The planner processes' ids (empty with plan_processes = 0, or before any started)."""
        with self._lock:
            pool = self._pool
        return sorted(getattr(pool, "_processes", None) or {}) if pool is not None else []

    def run_plan(self, door, face, urdf: str, occupancy, base_start, q_start, config) -> tuple[object, float]:
        """(PlanResult, planner wall seconds), as ``planning.run_plan``; ValueError from the planner as is."""
        args = (door, face, urdf, occupancy, base_start, q_start, config)
        if not self.processes:
            return self._threads.submit(plan_in_this_process, *args).result()
        for attempt in (1, 2):
            pool = self._process_pool()
            try:
                return pool.submit(plan_in_this_process, *args).result()
            except BrokenProcessPool:  # a planner process died (killed, out of memory): a fresh pool, once
                self._discard(pool)
                log.warning("a planner process died%s", "; planning again in a new one" if attempt == 1 else "")
        raise RuntimeError("the planner process died twice on this plan")

    def close(self) -> None:
        self._threads.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
