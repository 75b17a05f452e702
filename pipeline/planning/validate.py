"""An independent check of a returned plan: limits, speeds, accelerations and dense collisions
along T (the planner's own checks are at its waypoints and between them; this one at its own,
finer spacing)."""

from __future__ import annotations

import numpy as np

from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.door_plan import PlanConfig, PlanResult, _phase_stops, _wrap, trajectory_coordinates
from pipeline.planning.timing import waypoint_accelerations
from pipeline.planning.world import CollisionChecker, PlanningWorld
from pipeline.robot.model import RobotModel

__all__ = ["validate_plan"]


def validate_plan(plan: PlanResult, door: DoorSpec, robot: RobotModel, occupancy: OccupancyMap | None,
                  config: PlanConfig = PlanConfig(), step_rad: float = 0.02, step_m: float = 0.01) -> list[str]:
    """Problems found in ``plan`` (empty when it is sound): joint limits, joint and base speeds
    between waypoints, accelerations at the waypoints (``config.accel_fraction`` of the robot's
    limits, stops between phases; the planar base acceleration by its norm), collisions sampled
    densely (``step_rad`` [rad], ``step_m`` [m]) along T."""
    problems: list[str] = []
    wps = plan.waypoints
    if not wps:
        return ["no waypoints"]
    world = PlanningWorld(door, occupancy, wps[0].base_xytheta[:2], config.world)
    checker = CollisionChecker(robot, world)
    tol = 1e-6
    for i, w in enumerate(wps):
        if not robot.within_limits(w.a):
            problems.append(f"waypoint {i}: joint limit")
    durations = np.diff([w.t for w in wps])
    if config.accel_fraction > 0 and len(wps) > 1 and np.all(durations > 0):
        coords = trajectory_coordinates(np.array([w.base_xytheta for w in wps]), np.array([w.a for w in wps]))
        acc = waypoint_accelerations(coords, durations, _phase_stops([w.phase for w in wps]))
        f = config.accel_fraction * (1.0 + 1e-6)
        over_base = np.linalg.norm(acc[:, :2], axis=1) > robot.base.max_linear_accel_mps2 * f
        over_turn = acc[:, 2] > robot.base.max_angular_accel_radps2 * f
        over_arm = np.any(np.abs(acc[:, 3:]) > robot.a_max * f, axis=1)
        for what, over in (("base acceleration", over_base), ("base angular acceleration", over_turn),
                           ("joint acceleration", over_arm)):
            for i in np.flatnonzero(over)[:5]:
                problems.append(f"waypoint {i}: {what} above the limit")
    for i, (a, b) in enumerate(zip(wps[:-1], wps[1:])):
        dt = b.t - a.t
        if dt <= 0:
            problems.append(f"segment {i}: time does not increase")
            continue
        if np.any(np.abs(b.a - a.a) / dt > robot.v_max + tol):
            problems.append(f"segment {i}: joint speed above the limit")
        if np.linalg.norm(b.base_xytheta[:2] - a.base_xytheta[:2]) / dt > robot.base.max_linear_speed_mps + tol:
            problems.append(f"segment {i}: base speed above the limit")
        if abs(_wrap(b.base_xytheta[2] - a.base_xytheta[2])) / dt > robot.base.max_angular_speed_radps + tol:
            problems.append(f"segment {i}: base turn rate above the limit")
        dq = float(np.max(np.abs(b.a - a.a)))
        dth = abs(_wrap(b.base_xytheta[2] - a.base_xytheta[2]))
        dd = abs(b.door_angle_rad - a.door_angle_rad)
        n = int(max(1, np.ceil(max(dq, dth, dd) / step_rad),
                    np.ceil(np.linalg.norm(b.base_xytheta[:2] - a.base_xytheta[:2]) / step_m)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:] if i else np.linspace(0.0, 1.0, n + 1):
            base = a.base_xytheta + s * np.array([*(b.base_xytheta[:2] - a.base_xytheta[:2]),
                                                  _wrap(b.base_xytheta[2] - a.base_xytheta[2])])
            hit = checker.first_collision(base, a.a + s * (b.a - a.a),
                                          a.door_angle_rad + s * (b.door_angle_rad - a.door_angle_rad))
            if hit:
                problems.append(f"segment {i} ({b.phase}): collision {hit}")
                break
    return problems
