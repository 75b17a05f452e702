"""Planner processes (app/services/plan_pool.py): the same plan as in the worker's own threads, built
niced, a killed planner process replaced without losing the plan, the planner's ValueError passed on."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import psutil
import pytest

from app.services import planning as plan_svc
from app.services.plan_pool import PlanPool
from pipeline.io.door_spec import parse_door_spec
from pipeline.io.ros_map import load_ros_map

OFFICE = Path(__file__).resolve().parents[2] / "maps" / "office"
BASE = [1.975, 4.5, 1.5708]


@pytest.fixture(scope="module")
def office():
    door = parse_door_spec(json.loads((OFFICE / "doors" / "office-n1.json").read_text()))
    return door, load_ros_map(OFFICE / "office.yaml"), plan_svc.make_plan_config({})


@pytest.fixture(scope="module")
def processes():
    pool = PlanPool(processes=1, threads=1, nice=5)
    yield pool
    pool.close()


def _plan_json(result) -> str:
    """The plan without how long its stages took."""
    return json.dumps({k: v for k, v in result.to_json().items() if k != "timing_ms"}, sort_keys=True)


def test_a_planner_process_gives_the_threads_plan_niced(office, processes):
    door, occupancy, config = office
    threads = PlanPool(processes=0, threads=1, nice=5)
    try:
        in_thread, _ = threads.run_plan(door, "-y", "default", occupancy, BASE, None, config)
    finally:
        threads.close()
    in_process, seconds = processes.run_plan(door, "-y", "default", occupancy, BASE, None, config)
    assert in_process.ok and seconds > 0
    assert _plan_json(in_process) == _plan_json(in_thread)  # byte-identical waypoints
    (pid,) = processes.planner_pids()
    assert pid != os.getpid()
    assert psutil.Process(pid).nice() == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 5)


def test_the_planners_value_error_comes_back_as_is(office, processes):
    door, occupancy, config = office
    with pytest.raises(ValueError, match="base_xytheta: expected 3 finite numbers"):
        processes.run_plan(door, "-y", "default", occupancy, [1.0, float("nan"), 0.0], None, config)


def test_a_killed_planner_process_is_replaced_and_the_plan_still_built(office, processes):
    door, occupancy, config = office
    processes.run_plan(door, "-y", "default", occupancy, BASE, None, config)
    (pid,) = processes.planner_pids()
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    result, _ = processes.run_plan(door, "-y", "default", occupancy, BASE, None, config)
    assert result.ok
    assert processes.planner_pids() and processes.planner_pids()[0] != pid


def test_a_planner_process_does_not_outlive_its_worker_killed(tmp_path):
    """A service worker SIGKILLed (nothing of it runs to clean up): its planner process sees its parent
    gone and exits within seconds, so no orphan keeps a core or memory."""
    import subprocess
    import sys

    script = ("import sys, time\n"
              "from app.services.plan_pool import PlanPool\n"
              "pool = PlanPool(processes=1, threads=1, nice=5)\n"
              "print(pool.wait_ready(60)[0], flush=True)\n"
              "time.sleep(120)\n")
    worker = subprocess.Popen([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[2],
                              stdout=subprocess.PIPE, text=True)
    try:
        planner = int(worker.stdout.readline())
        assert psutil.pid_exists(planner)
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=10)
        deadline = time.monotonic() + 10
        while psutil.pid_exists(planner) and time.monotonic() < deadline:
            try:
                if psutil.Process(planner).status() == psutil.STATUS_ZOMBIE:
                    break
            except psutil.NoSuchProcess:
                break
            time.sleep(0.1)
        gone = not psutil.pid_exists(planner) or psutil.Process(planner).status() == psutil.STATUS_ZOMBIE
        assert gone, "the planner process outlived its worker"
    finally:
        if worker.poll() is None:
            worker.kill()


# legal settings (each within its range) at their finest, every strategy failing late: ≈ 100 s unbounded
SLOW = {"swing_step_rad": 0.0087, "turn_step_rad": 0.0087, "collision_step_rad": 0.01, "collision_step_m": 0.005,
        "cartesian_step_m": 0.002, "max_joint_jump_rad": 0.05, "max_step_halvings": 5, "opening_angle_rad": 3.14,
        "stop_when_passable": False}


def test_a_plan_stuck_past_its_limit_is_killed_and_one_beside_it_is_answered(office):
    """A planner that never looks at the clock (the config carries no limit of its own): the pool kills its
    process at the pool's limit plus the grace, refuses the plan with the reason and starts a fresh process;
    a normal plan sent while it is stuck is built in the other process and answered first."""
    import threading

    door, occupancy, config = office
    pool = PlanPool(processes=2, threads=1, nice=5, time_limit_s=6.0, kill_grace_s=1.0)
    try:
        before = set(pool.wait_ready())
        done: list[str] = []
        answers: dict[str, tuple] = {}

        def plan(name, cfg):
            answers[name] = pool.run_plan(door, "-y", "default", occupancy, BASE, None, cfg)
            done.append(name)

        stuck = threading.Thread(target=plan, args=("stuck", plan_svc.make_plan_config(SLOW)))
        stuck.start()
        deadline = time.monotonic() + 30
        while pool.free_planners() > 1 and time.monotonic() < deadline:  # the stuck plan has its process
            time.sleep(0.02)
        plan("normal", config)
        assert done == ["normal"], "the normal plan waited for the stuck one"
        assert answers["normal"][0].ok
        stuck.join(timeout=120)
        assert done == ["normal", "stuck"]
        result, seconds = answers["stuck"]
        assert not result.ok and result.reason.startswith("time limit: planning stopped after 6 s")
        assert "planner process was stopped" in result.reason and seconds >= 6.0
        deadline = time.monotonic() + 60  # its process replaced: two planners again, one of them new
        while not (len(pool.planner_pids()) == 2 and set(pool.planner_pids()) != before) and time.monotonic() < deadline:
            time.sleep(0.05)
        after = set(pool.planner_pids())
        assert len(after) == 2 and len(after & before) == 1
        assert pool.run_plan(door, "-y", "default", occupancy, BASE, None, config)[0].ok  # the pool still plans
    finally:
        pool.close()


def test_a_plan_with_a_limit_of_its_own_is_stopped_by_the_planner_itself(office, processes):
    """PlanConfig.time_limit_s (as the service sets it): the planner stops there, well before the pool's
    kill, and its process stays (same pid)."""
    door, occupancy, _ = office
    pids = processes.planner_pids()
    result, _ = processes.run_plan(door, "-y", "default", occupancy, BASE, None,
                                   plan_svc.make_plan_config(SLOW, time_limit_s=1.0))
    assert not result.ok and result.reason.startswith("time limit: planning stopped after 1 s")
    assert "process was stopped" not in result.reason
    assert processes.planner_pids() == pids


def test_a_live_replan_in_a_planner_process_is_the_one_built_here(office, processes):
    """The mid-trajectory replan (``run_replan`` on a stored plan's JSON) goes to a planner process too, so a
    replan running to its limit holds up no other robot's; it is the replan built in this process."""
    import numpy as np

    from pipeline.geometry.se3 import make_transform

    door, occupancy, config = office
    plan, _ = processes.run_plan(door, "-y", "default", occupancy, BASE, None, config)
    assert plan.ok
    X_WH_planned = door.X_WD @ door.handle_on("-y").X_DH
    X_WH_new = make_transform(None, [0.04, 0.0, 0.01]) @ X_WH_planned  # 4 cm along the wall: past xi
    args = (plan.to_json(), 0.5, X_WH_planned, X_WH_new, door, "-y")
    here, _ = plan_svc.run_replan(*args, plan_svc.robot_model("default"), occupancy, config, 0.02, 0.1)
    there, seconds = processes.run_replan(*args, "default", occupancy, config, 0.02, 0.1)
    assert there.ok and seconds > 0
    assert _plan_json(there) == _plan_json(here)
    assert not np.allclose(there.waypoints[-1].M, plan.waypoints[-1].M)  # planned for the moved handle
    kept, _ = processes.run_replan(plan.to_json(), 0.5, X_WH_planned, X_WH_planned, door, "-y", "default",
                                   occupancy, config, 0.02, 0.1)
    assert kept is None  # within xi: the plan stays
