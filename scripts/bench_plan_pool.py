"""A hostile plan beside a normal one, in the service's planner processes (app/services/plan_pool.py).

The hostile plan's settings are each within its range (pipeline/planning/plan_bounds.py) but at their
finest, with every strategy failing late (≈ 100 s unbounded on the office door). Prints, as one JSON line:
the normal plan's time alone (median of ``--repeats``), the time of one normal plan sent while the hostile
one runs, when the hostile one was answered and why, and the planner processes' RSS.

    PYTHONPATH=$PWD python scripts/bench_plan_pool.py --processes 2 --limit 20
    PYTHONPATH=$PWD python scripts/bench_plan_pool.py --processes 1 --limit 10   # the old single planner
"""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time
from pathlib import Path

import psutil

from app.services import planning as plan_svc
from app.services.plan_pool import PlanPool
from pipeline.io.door_spec import load_door_spec
from pipeline.io.ros_map import load_ros_map

OFFICE = Path(__file__).resolve().parents[1] / "maps" / "office"
BASE = [1.975, 4.5, 1.5708]
HOSTILE = {"swing_step_rad": 0.0087, "turn_step_rad": 0.0087, "collision_step_rad": 0.01, "collision_step_m": 0.005,
           "cartesian_step_m": 0.002, "max_joint_jump_rad": 0.05, "max_step_halvings": 5, "opening_angle_rad": 3.14,
           "stop_when_passable": False}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--processes", type=int, default=2, help="planner processes (DOORKIT_PLAN_PROCESSES)")
    parser.add_argument("--limit", type=float, default=20.0, help="plan time limit [s] (DOORKIT_PLAN_TIME_LIMIT_S)")
    parser.add_argument("--repeats", type=int, default=5, help="normal plans timed alone")
    args = parser.parse_args()

    door = load_door_spec(OFFICE / "doors" / "office-n1.json")
    occupancy = load_ros_map(OFFICE / "office.yaml")
    normal = plan_svc.make_plan_config({}, time_limit_s=args.limit)
    hostile = plan_svc.make_plan_config(HOSTILE, time_limit_s=args.limit)
    pool = PlanPool(args.processes, 1, 10, time_limit_s=args.limit)
    try:
        pool.wait_ready()
        warm = [threading.Thread(target=pool.run_plan, args=(door, "-y", "default", occupancy, BASE, None, normal))
                for _ in range(args.processes)]  # every process builds the robot model once
        for t in warm:
            t.start()
        for t in warm:
            t.join()

        def timed(config) -> tuple[float, str]:
            t0 = time.perf_counter()
            result, _ = pool.run_plan(door, "-y", "default", occupancy, BASE, None, config)
            return time.perf_counter() - t0, result.reason

        alone = statistics.median(timed(normal)[0] for _ in range(args.repeats))
        answer: dict[str, tuple[float, str]] = {}
        thread = threading.Thread(target=lambda: answer.setdefault("hostile", timed(hostile)))
        thread.start()
        deadline = time.monotonic() + 30
        while pool.free_planners() == args.processes and time.monotonic() < deadline:
            time.sleep(0.02)  # the hostile plan holds a planner process
        beside, _ = timed(normal)
        thread.join()
        hostile_s, reason = answer["hostile"]
        rss = [round(psutil.Process(pid).memory_info().rss / 2**20) for pid in pool.planner_pids()
               if psutil.pid_exists(pid)]
        print(json.dumps({"processes": args.processes, "limit_s": args.limit, "normal_alone_s": round(alone, 3),
                          "normal_beside_hostile_s": round(beside, 3), "hostile_answered_s": round(hostile_s, 2),
                          "hostile_reason": reason, "planner_rss_mb": rss,
                          "load_average_1min": round(psutil.getloadavg()[0], 1)}))
    finally:
        pool.close()


if __name__ == "__main__":
    main()
