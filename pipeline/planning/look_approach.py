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
from pipeline.planning.door_plan import (PlanConfig, PlanResult, _choose_face, _Planner, _Refusal, _Sample,
                                         _waypoints, hand_pose_W)
from pipeline.planning.world import PlanningWorld
from pipeline.robot.model import RobotModel

__all__ = ["plan_look_approach", "plan_stand_still", "is_approach_only"]


def is_approach_only(plan: PlanResult) -> bool:
    """True for a plan that ends before touching the door (nothing to grasp in it)."""
    return plan.ok and bool(plan.waypoints) and all(w.phase == "approach" for w in plan.waypoints)


def plan_stand_still(robot: RobotModel, base_xytheta: np.ndarray, q: np.ndarray,
                     config: PlanConfig = PlanConfig(), face: str | None = None) -> PlanResult:
    """An approach-only plan that stays where the robot is, arm and base (3,) [m, m, rad],
    (n_arm,) [rad]: for a robot put in front of a door it has no map entry for, which looks from
    there before anything can be planned (pipeline.execution.nomap); ``face``: the handle's side
    of the door it will look at, once it has one (None before)."""
    base, q0 = robot.check_inputs(base_xytheta, q)
    samples = [_Sample("approach", base.copy(), q0.copy()), _Sample("approach", base.copy(), q0.copy())]
    return PlanResult(ok=True, reason="approach only: stand where put, to look", waypoints=_waypoints(samples, robot, config),
                      cartesian_fraction=1.0, strategy="stand still", face=face)


def plan_look_approach(door: DoorSpec, face: str | None, robot: RobotModel, occupancy: OccupancyMap | None,
                       base_start_xytheta: np.ndarray, q_start: np.ndarray | None = None,
                       config: PlanConfig = PlanConfig(),
                       standoffs_m: tuple[float, ...] = (0.25, 0.45, 0.10),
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
    p = _Planner(door, handle, robot, PlanningWorld(door, occupancy, base_start[:2], c.world), c)
    X_grasp = hand_pose_W(door, handle, robot.X_HE, 0.0)
    try:
        head = p.tuck(base_start, q0)
    except _Refusal as r:
        return PlanResult(ok=False, reason=r.reason, colliding_part=r.part, face=handle.face, handle_type=handle.type)
    why, why_room = "", "no placement tried"  # a placement that was free says more than one that was not
    for back in standoffs_m:
        for lateral in laterals_m:
            try:
                driven, how = p.drive(head[-1], p.grasp_base(X_grasp, back, lateral))
            except _Refusal as r:
                if "no room" in r.reason:
                    why_room = r.reason
                else:
                    why = r.reason
                continue
            samples = head + driven
            if len(samples) < 2:  # already there: one waypoint to stand still on
                samples.append(_Sample("approach", samples[-1].base.copy(), samples[-1].q.copy()))
            return PlanResult(ok=True, reason=f"approach only: to {back:.2f} m behind the grasp placement "
                                              f"({lateral:+.2f} m lateral) to look at the {handle.type} ({how})",
                              waypoints=_waypoints(samples, robot, c), face=handle.face, handle_type=handle.type,
                              cartesian_fraction=1.0, strategy="look approach")
    return PlanResult(ok=False, reason=f"approach only: {why or why_room}", face=handle.face, handle_type=handle.type)
