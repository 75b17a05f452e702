"""Timing a plan's untimed samples: segment durations within the joint, base and hand speed
limits, then stretched to the acceleration limits with stops between the phases
(:func:`pipeline.planning.timing.limit_acceleration`)."""

from __future__ import annotations

import numpy as np

from pipeline.planning.plan_samples import Sample, wrap
from pipeline.planning.timing import AccelerationLimits, limit_acceleration
from pipeline.robot.model import RobotModel

__all__ = ["phase_stops", "trajectory_coordinates", "acceleration_limits", "time_parametrise"]


def phase_stops(phases: list[str]) -> np.ndarray:
    """(N,) bool: the last waypoint of each phase, where the robot comes to rest (the gripper
    closes or opens, the handle is released); the trajectory's ends are stops too."""
    stops = np.zeros(len(phases), dtype=bool)
    stops[:-1] = [a != b for a, b in zip(phases[:-1], phases[1:])]
    if len(phases):
        stops[[0, -1]] = True
    return stops


def trajectory_coordinates(base_xytheta: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, 3 + n_arm) coordinates [x, y, yaw unwrapped, q...] of N waypoints, for acceleration checks."""
    base = np.asarray(base_xytheta, dtype=np.float64).copy()
    base[:, 2] = np.unwrap(base[:, 2])
    return np.hstack([base, np.asarray(q, dtype=np.float64)])


def acceleration_limits(robot: RobotModel, fraction: float = 1.0) -> AccelerationLimits:
    """Per-coordinate limits for ``trajectory_coordinates``: the base's planar limit split over x and
    y (so the planar norm stays within it), its turn limit, and the joints'; times ``fraction``."""
    a_lin = robot.base.max_linear_accel_mps2 / np.sqrt(2.0)
    return AccelerationLimits(tuple(float(a) * fraction for a in
                                    (a_lin, a_lin, robot.base.max_angular_accel_radps2, *robot.a_max)))


def time_parametrise(samples: list[Sample], robot: RobotModel, config) -> list[float]:
    """Times [s] of the samples (``config``: the PlanConfig's speed_fraction, accel_fraction,
    max_hand_speed_mps, min_segment_s): segment durations within the joint, base and hand speed limits
    (straight interpolation), then stretched to the acceleration limits with stops between the
    phases (``timing.limit_acceleration``).
    """
    durations = []
    v_joint = robot.v_max * config.speed_fraction
    v_lin = robot.base.max_linear_speed_mps * config.speed_fraction
    v_ang = robot.base.max_angular_speed_radps * config.speed_fraction
    prev_hand = robot.ee_pose(samples[0].base, samples[0].q)[:3, 3]
    for a, b in zip(samples[:-1], samples[1:]):
        dt = max(np.max(np.abs(b.q - a.q) / v_joint), np.linalg.norm(b.base[:2] - a.base[:2]) / v_lin,
                 abs(wrap(b.base[2] - a.base[2])) / v_ang, config.min_segment_s)
        hand = robot.ee_pose(b.base, b.q)[:3, 3]
        if b.cartesian:
            dt = max(dt, float(np.linalg.norm(hand - prev_hand)) / config.max_hand_speed_mps)
        prev_hand = hand
        durations.append(float(dt))
    if config.accel_fraction > 0 and durations:
        coords = trajectory_coordinates(np.array([s.base for s in samples]), np.array([s.q for s in samples]))
        durations = limit_acceleration(coords, np.asarray(durations), acceleration_limits(robot, config.accel_fraction),
                                       rest=phase_stops([s.phase for s in samples])).tolist()
    return [0.0, *np.cumsum(durations).tolist()]
