"""``doorkit bench-plan``: plan randomised doors (every swing x face x handle type, random size,
handle placement, door heading, robot start, some with a cabinet in the way) and report the
success rate and build time beside a naive baseline on the same cases.

Baseline (same phases, same checks) = the planner with no warm start (every waypoint's IK starts
from the ready posture, as a per-waypoint IK from scratch would) and collision checks at 5x finer
resolution (0.01 rad / 0.005 m between waypoints instead of 0.05 rad / 0.03 m).
Every plan the planner returns is re-checked independently (``validate_plan``: limits, speeds,
collisions densely along T); ``invalid_returned`` counts the ones that fail.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=200, help="number of random cases")
    parser.add_argument("--seed", type=int, default=0, help="first case seed")
    parser.add_argument("--baseline-n", type=int, default=None, help="cases for the baseline (default: all)")
    parser.add_argument("--no-validate", action="store_true", help="skip the independent re-check of plans")
    parser.add_argument("--json", action="store_true", help="print JSON")


def _summary(times: list[float], cpu: list[float], oks: list[bool]) -> dict:
    t = np.asarray(times) if times else np.zeros(1)
    c = np.asarray(cpu) if cpu else np.zeros(1)
    ok_t = t[np.asarray(oks, dtype=bool)] if any(oks) else np.zeros(1)
    return {"n": len(oks), "success_rate": float(np.mean(oks)) if oks else 0.0,
            "median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)), "mean_ms": float(np.mean(t)),
            "median_ms_successful": float(np.median(ok_t)),
            # process CPU time: what the planner itself costs when other jobs share the cores
            "cpu_median_ms": float(np.median(c)), "cpu_p95_ms": float(np.percentile(c, 95))}


def run(args: argparse.Namespace) -> int:
    from pipeline.planning.door_plan import PlanConfig, plan_door_opening
    from pipeline.planning.validate import validate_plan
    from pipeline.planning.scenarios import make_case
    from pipeline.robot.model import load_default_robot

    if args.n < 1:
        raise ValueError("--n: must be at least 1")
    robot = load_default_robot()
    fast = PlanConfig()
    naive = PlanConfig(warm_start=False, collision_step_rad=0.01, collision_step_m=0.005)
    n_base = args.n if args.baseline_n is None else max(0, min(args.baseline_n, args.n))
    ours_t, ours_ok, base_t, base_ok, ours_cpu, base_cpu = [], [], [], [], [], []
    per_combo: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    refusals: dict[str, int] = defaultdict(int)
    invalid, validated, invalid_seeds = 0, 0, []
    feasible = []
    for i in range(args.n):
        case = make_case(args.seed + i)
        t0, c0 = time.perf_counter(), time.process_time()
        res = plan_door_opening(case.door, case.face, robot, case.occupancy, case.base_start_xytheta, config=fast)
        ours_t.append((time.perf_counter() - t0) * 1e3)
        ours_cpu.append((time.process_time() - c0) * 1e3)
        ours_ok.append(res.ok)
        per_combo[case.label][0] += 1
        per_combo[case.label][1] += int(res.ok)
        if not res.ok:
            refusals[res.reason.split(":")[0].split(" at ")[0][:60]] += 1
        elif not args.no_validate:
            validated += 1
            if validate_plan(res, case.door, robot, case.occupancy, fast):
                invalid += 1
                invalid_seeds.append(args.seed + i)
        b_ok = False
        if i < n_base:
            t0, c0 = time.perf_counter(), time.process_time()
            b = plan_door_opening(case.door, case.face, robot, case.occupancy, case.base_start_xytheta, config=naive)
            base_t.append((time.perf_counter() - t0) * 1e3)
            base_cpu.append((time.process_time() - c0) * 1e3)
            base_ok.append(b.ok)
            b_ok = b.ok
        feasible.append(res.ok or b_ok)
    out = {
        "cases": args.n,
        "planner": {**_summary(ours_t, ours_cpu, ours_ok), "invalid_returned": invalid, "validated": validated,
                    "invalid_seeds": invalid_seeds,
                    "per_combination": {k: {"n": v[0], "ok": v[1]} for k, v in sorted(per_combo.items())},
                    "refusals": dict(sorted(refusals.items(), key=lambda kv: -kv[1]))},
        "baseline": {**_summary(base_t, base_cpu, base_ok),
                     "what": "no IK warm start (ready-posture seed per waypoint) + 5x finer collision checks"},
        # feasible: solved by either method (a lower bound on the truly feasible cases)
        "feasible_lower_bound": int(np.sum(feasible)),
        "success_on_feasible": float(np.sum(ours_ok) / max(1, np.sum(feasible))),
        "speedup_median": float(np.median(base_t) / np.median(ours_t)) if base_t else None,
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        p, b = out["planner"], out["baseline"]
        print(f"planner : {p['success_rate']:.1%} ok of {p['n']}, median {p['median_ms']:.0f} ms "
              f"(cpu {p['cpu_median_ms']:.0f}), p95 {p['p95_ms']:.0f} ms, invalid returned "
              f"{p['invalid_returned']}/{p['validated']}")
        print(f"baseline: {b['success_rate']:.1%} ok of {b['n']}, median {b['median_ms']:.0f} ms "
              f"(cpu {b['cpu_median_ms']:.0f}), p95 {b['p95_ms']:.0f} ms ({b['what']})")
        print(f"success on feasible (solved by either): {out['success_on_feasible']:.1%}")
        for k, v in p["per_combination"].items():
            print(f"  {k:22s} {v['ok']}/{v['n']}")
    return 0
