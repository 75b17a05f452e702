"""Where a worker builds plans: below the live path's priority, so operators never starve robots' frames,
and each within its time limit, so one stuck plan never holds up the others.

``plan_processes`` > 0 (the default, 2): a pool of that many planner processes, niced ``plan_nice`` steps.
A process of its own shares no GIL with the frame threads, so the kernel's priority holds fully: a plan
takes only the CPU the live path leaves. Each planner process takes one plan at a time over its own pipe;
a plan waits for the first free one (in arrival order). The processes start with the service (in the
background: a planner process imports the planner, ≈ 2-3 s). The inputs travel by pickle (the door spec,
the occupancy map, the robot's URDF name: the robot model is built in the planner process, once per URDF),
the PlanResult comes back the same way.

The time limit (``plan_time_limit_s``, carried in ``PlanConfig.time_limit_s``): the planner itself stops
at it and refuses the plan with the reason. Should it not answer ``kill_grace_s`` after that (stuck where
it does not look at the clock), its process is killed, the plan is refused with the same reason, and a
fresh process takes its place (in the background; the other planner processes go on meanwhile). A planner
process that dies otherwise (killed, out of memory) is replaced too, and the plan running then is tried
once more in another.

``plan_processes`` = 0: on ``plan_threads`` niced threads of the worker itself (app/services/priority.py;
they still share the GIL with the frame threads, and a plan past its limit is stopped only by the planner's
own clock). The tests' in-process apps use this.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import threading
import time

from app.services import planning as plan_svc
from app.services.priority import low_priority_pool

log = logging.getLogger(__name__)

# how long a fresh planner process may take to import the planner [s] (a loaded machine: tens of seconds)
START_TIMEOUT_S = 180.0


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


def plan_in_this_process(door, face, urdf: str, occupancy, base_start, q_start, config):
    """``run_plan`` with the robot model built (once, cached) here from its URDF name."""
    return plan_svc.run_plan(door, face, plan_svc.robot_model(urdf), occupancy, base_start, q_start, config)


def replan_in_this_process(plan_json, t_now, X_WH_planned, X_WH_new, door, face, urdf: str, occupancy, config,
                           xi_m, w_m_per_rad):
    """``planning.run_replan`` with the robot model built here from its URDF name."""
    return plan_svc.run_replan(plan_json, t_now, X_WH_planned, X_WH_new, door, face, plan_svc.robot_model(urdf),
                               occupancy, config, xi_m, w_m_per_rad)


def _planner_main(conn, nice: int, service_pid: int) -> None:
    """A planner process: ready, then one plan per message until its pipe closes."""
    _init_planner_process(nice, service_pid)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            task, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            answer = ("ok", task(*args))
        except Exception as exc:  # the caller raises it (a ValueError names the bad input)
            answer = ("error", exc)
        try:
            conn.send(answer)
        except Exception as exc:  # an exception that does not pickle: its text
            conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))


class _PlannerDied(Exception):
    pass


class _PlannerProcess:
    """One planner process and the service's end of its pipe."""

    def __init__(self, nice: int):
        ctx = multiprocessing.get_context("spawn")  # spawn, never fork: the service is threaded
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_planner_main, args=(child, nice, os.getpid()), daemon=True,
                                   name="doorkit-planner")
        self.process.start()
        child.close()  # only the planner holds its end: its death reads as EOF here
        self.ready = False

    def wait_ready(self, timeout_s: float) -> None:
        if self.ready:
            return
        try:
            if not self.conn.poll(timeout_s):
                raise _PlannerDied(f"did not start within {timeout_s:g} s")
            kind, _ = self.conn.recv()
        except (EOFError, OSError) as exc:
            raise _PlannerDied(f"exited while starting ({exc or type(exc).__name__})") from None
        self.ready = kind == "ready"

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=10)
        self.conn.close()


class PlanPool:
    def __init__(self, processes: int, threads: int, nice: int, time_limit_s: float | None = None,
                 kill_grace_s: float = 2.0):
        """``time_limit_s`` [s]: the limit for plans whose config carries none (``PlanConfig.time_limit_s``
        wins); a planner process is killed ``kill_grace_s`` [s] past the limit."""
        if processes < 0:
            raise ValueError(f"plan_processes: expected >= 0, got {processes}")
        self.processes, self.nice = processes, nice
        self.time_limit_s, self.kill_grace_s = time_limit_s, kill_grace_s
        self._threads = low_priority_pool(threads, nice, "doorkit-plan")
        self._lock = threading.Lock()
        self._closed = False
        self._idle: queue.Queue[_PlannerProcess] = queue.Queue()  # free planners, started or starting
        self._planners: list[_PlannerProcess] = []
        for _ in range(processes):  # start them now; they import the planner in the background
            self._idle.put(self._start())

    def _start(self) -> _PlannerProcess:
        planner = _PlannerProcess(self.nice)
        with self._lock:
            self._planners.append(planner)
        return planner

    def _replace(self, planner: _PlannerProcess) -> None:
        """Kill ``planner`` and put a fresh one in its place."""
        with self._lock:
            if planner in self._planners:
                self._planners.remove(planner)
        planner.kill()
        while not self._closed:
            try:
                self._idle.put(self._start())
                return
            except OSError as exc:  # out of processes or memory for now: the pool must not shrink for good
                log.error("cannot start a planner process (%s); trying again in 5 s", exc)
                time.sleep(5.0)

    def _take(self) -> _PlannerProcess:
        while True:
            if self._closed:
                raise RuntimeError("the planner pool is closed (the service is stopping)")
            try:
                return self._idle.get(timeout=1.0)
            except queue.Empty:
                continue

    def planner_pids(self) -> list[int]:
        """The planner processes' ids (empty with plan_processes = 0)."""
        with self._lock:
            return sorted(p.process.pid for p in self._planners if p.process.pid is not None)

    def free_planners(self) -> int:
        """Planner processes not building a plan now (started or starting)."""
        return self._idle.qsize()

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> list[int]:
        """The planner processes' ids once every free one has imported the planner."""
        taken = [self._take() for _ in range(self.processes)]
        try:
            for planner in taken:
                planner.wait_ready(timeout_s)
        except _PlannerDied as exc:
            raise RuntimeError(f"a planner process {exc}") from None
        finally:
            for planner in taken:
                self._idle.put(planner)
        return self.planner_pids()

    def run_plan(self, door, face, urdf: str, occupancy, base_start, q_start, config) -> tuple[object, float]:
        """(PlanResult, planner wall seconds), as ``planning.run_plan``; ValueError from the planner as is."""
        return self._run(plan_in_this_process, (door, face, urdf, occupancy, base_start, q_start, config), config,
                         face)

    def run_replan(self, plan_json: dict, t_now: float, X_WH_planned, X_WH_new, door, face: str, urdf: str,
                   occupancy, config, xi_m: float, w_m_per_rad: float) -> tuple[object, float]:
        """(PlanResult | None, wall seconds), as ``planning.run_replan``, on a stored plan's ``to_json()``."""
        return self._run(replan_in_this_process, (plan_json, t_now, X_WH_planned, X_WH_new, door, face, urdf,
                                                  occupancy, config, xi_m, w_m_per_rad), config, face)

    def _run(self, task, args: tuple, config, face) -> tuple[object, float]:
        if not self.processes:
            return self._threads.submit(task, *args).result()
        limit = getattr(config, "time_limit_s", None) or self.time_limit_s
        for attempt in (1, 2):
            planner = self._take()
            try:
                return self._run_on(planner, (task, args), limit, face)
            except _PlannerDied as exc:  # killed, out of memory: a fresh process, and this plan once more
                self._replace(planner)
                log.warning("a planner process died (%s)%s", exc, "; planning again in another" if attempt == 1 else "")
        raise RuntimeError("the planner process died twice on this plan")

    def _run_on(self, planner: _PlannerProcess, message: tuple, limit: float | None, face) -> tuple[object, float]:
        planner.wait_ready(START_TIMEOUT_S)
        try:
            planner.conn.send(message)
        except (BrokenPipeError, ConnectionError, EOFError) as exc:
            raise _PlannerDied(f"its pipe is closed ({exc})") from None
        except Exception:  # the inputs did not pickle: nothing was sent, the planner is still free
            self._idle.put(planner)
            raise
        t0 = time.perf_counter()
        wait_s = None if limit is None else limit + self.kill_grace_s
        try:
            answered = planner.conn.poll(wait_s)
            if answered:
                kind, value = planner.conn.recv()
        except (EOFError, OSError) as exc:
            raise _PlannerDied(f"exited mid-plan ({exc or type(exc).__name__})") from None
        if not answered:  # stuck past its limit: the process goes, the plan is refused, a fresh one starts
            log.warning("a plan ran %.1f s, past its %g s limit: its planner process (pid %s) is killed and "
                        "replaced", time.perf_counter() - t0, limit, planner.process.pid)
            threading.Thread(target=self._replace, args=(planner,), daemon=True, name="planner-replace").start()
            return self._stopped_plan(limit, face), time.perf_counter() - t0
        self._idle.put(planner)
        if kind == "error":
            raise value
        return value

    @staticmethod
    def _stopped_plan(limit: float, face):
        PlanResult = plan_svc.require("pipeline.planning.door_plan", "PlanResult")
        reason = plan_svc.require("pipeline.planning.door_plan", "time_limit_reason")(limit)
        return PlanResult(ok=False, reason=f"{reason}; the planner process was stopped", face=face)

    def close(self) -> None:
        self._closed = True
        self._threads.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            planners, self._planners = self._planners, []
        for planner in planners:
            planner.kill()
