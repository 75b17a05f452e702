"""An approach-only plan: drive to a standoff in front of the handle to look at it.

When the a-priori map is too far off for a full plan (a grasp that would hit the latch jamb on
the mapped door, say), a robot with a camera does what the paper's loop implies: it goes to
where it can see the handle, perceives, and plans the opening on what it saw. This builds the
first half of that: the arm to the driving posture and the base, on a collision-free path,
to a placement ``standoff`` behind where the grasp would put it. The plan has only
``approach`` waypoints; whoever executes it must replace it after looking (see
pipeline.execution.trial).
"""

from __future__ import annotations

import numpy as np

from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.base_path import FootprintChecker, plan_base_path
from pipeline.planning.door_plan import (PlanConfig, PlanResult, Waypoint, _choose_face, _Planner, _Refusal,
                                         _Sample, _time_parametrise, hand_pose_W)
from pipeline.planning.world import PlanningWorld
from pipeline.robot.model import RobotModel, planar_to_transform

__all__ = ["plan_look_approach", "is_approach_only"]


def is_approach_only(plan: PlanResult) -> bool:
    """True for a plan that ends before touching the door (nothing to grasp in it)."""
    return plan.ok and bool(plan.waypoints) and all(w.phase == "approach" for w in plan.waypoints)


def plan_look_approach(door: DoorSpec, face: str | None, robot: RobotModel, occupancy: OccupancyMap | None,
                       base_start_xytheta: np.ndarray, q_start: np.ndarray | None = None,
                       config: PlanConfig = PlanConfig(),
                       standoffs_m: tuple[float, ...] = (0.25, 0.45),
                       laterals_m: tuple[float, ...] = (0.0, 0.15, -0.15)) -> PlanResult:
    """Approach waypoints from ``base_start_xytheta`` (3,) [m, m, rad] and ``q_start`` (n_arm,)
    [rad] to a base placement facing the handle on ``face``, ``standoffs_m`` [m] further back
    than the grasp placement and ``laterals_m`` [m] to its right, tried in order; the arm ends in
    the driving posture. ``ok`` False with the reason when no placement is free and reachable.
    """
    base_start, q0 = robot.check_inputs(base_start_xytheta, robot.tuck_q if q_start is None else q_start)
    if not robot.within_limits(q0):
        raise ValueError("q_start: outside the arm's joint limits")
    if not standoffs_m or any(s < 0 for s in standoffs_m):
        raise ValueError(f"standoffs_m: need non-negative distances, got {standoffs_m!r}")
    c = config
    try:
        handle = _choose_face(door, face, base_start)
    except _Refusal as r:
        return PlanResult(ok=False, reason=r.reason, face=face)
    world = PlanningWorld(door, occupancy, base_start[:2], c.world)
    p = _Planner(door, handle, robot, world, c)
    X_grasp = hand_pose_W(door, handle, robot.X_HE, 0.0)
    tuck_reach = max(0.0, float(robot.ee_pose(np.zeros(3), robot.tuck_q)[0, 3]) + 0.03
                     - robot.base.footprint_m[0] / 2.0)
    footprint = FootprintChecker(world, robot.base.footprint_m[0], robot.base.footprint_m[1], c.base_clearance_m,
                                 front_extra_m=tuck_reach)
    start = _Sample("approach", base_start.copy(), q0.copy())
    head = [start]
    if np.max(np.abs(q0 - robot.tuck_q)) > 1e-6:
        try:
            head += p.joint_move(start, robot.tuck_q, "approach", 0.0, 0.0)
        except _Refusal as r:
            return PlanResult(ok=False, reason=r.reason, colliding_part=r.part, face=handle.face,
                              handle_type=handle.type)
    why, why_room = "", "no placement tried"  # a placement that was free says more than one that was not
    for back in standoffs_m:
        for lateral in laterals_m:
            goal = p.grasp_base(X_grasp, back, lateral)
            path, how = plan_base_path(footprint, base_start, goal, time_limit_s=c.approach_time_limit_s,
                                       step_m=0.25, step_rad=0.3, seed=c.seed)
            if path is None:
                if "no room" in how:
                    why_room = how
                else:
                    why = how
                continue
            samples = list(head)
            hit = None
            for b in path[1:]:
                s = _Sample("approach", b, robot.tuck_q.copy())
                hit = p.check_segment(samples[-1], s, step_m=max(c.collision_step_m, 0.1))
                if hit:
                    break
                samples.append(s)
            if hit:
                why = f"approach: collision ({hit}) on the base path"
                continue
            if len(samples) < 2:  # already there: one waypoint to stand still on
                samples.append(_Sample("approach", samples[-1].base.copy(), samples[-1].q.copy()))
            times = _time_parametrise(samples, robot, c)
            waypoints = tuple(Waypoint(t=t, phase="approach", base_xytheta=s.base.copy(),
                                       M=planar_to_transform(s.base), a=s.q.copy(), X_WE=robot.ee_pose(s.base, s.q))
                              for t, s in zip(times, samples))
            return PlanResult(ok=True, reason=f"approach only: to {back:.2f} m behind the grasp placement "
                                              f"({lateral:+.2f} m lateral) to look at the {handle.type} ({how})",
                              waypoints=waypoints, face=handle.face, handle_type=handle.type,
                              cartesian_fraction=1.0, strategy="look approach")
    return PlanResult(ok=False, reason=f"approach only: {why or why_room}", face=handle.face, handle_type=handle.type)
