"""Through a pull door left standing open: the swing takes the leaf to 90°, the hand lets go, and
the base drives round the leaf's free edge and through the doorway beside it (issue 27: pull
doors).

A pull door opens towards the robot: at the swing's end the hand holds the handle on the leaf's
room-side face, which then faces away from the doorway, and the base stands behind the leaf on
its hinge side. The arm cannot keep that handle from the doorway side of the leaf (measured: no
collision-free IK reaches it with the base anywhere beside the leaf's doorway face), so nothing
holds the leaf while the base goes round its edge. That works where nothing closes the leaf: a
door without a closer (about a third of the doors the trials draw) stays where it was let go, held
by its hinges' friction. Where a closer pulls the leaf back, the executor feels it at the swing's
end (the hand yields a little towards closed and reads the wrist force) and stops after letting
go rather than drive into a closing leaf (``ExecutorConfig.pull_pass_closer_force_n``); handing such a leaf over to the base
(the arm pushing it open from the doorway side while the base moves in) is not planned yet.

The phases after the swing (``pass_through.PASS_PHASES``, less ``hold_open``):
- ``release``: the fingers open and the hand backs off the handle along its approach;
- ``retreat``: the arm to the pass tuck (``RobotModel.pass_tuck_q``);
- ``pass``: the base drives back past the reach of the leaf's edge, across behind it side-on (its
  half width towards the edge, the least room the rooms give behind a leaf; else facing through),
  turns to face through the doorway (or, where the room behind the leaf leaves no turn, stays
  side-on and strafes through, its length across the doorway) and drives along a lane in the
  middle of the doorway's free width past the wall's far face; every step is collision-checked
  with the leaf where it was let go.

Frames: D is the door (conventions.md): the hinge at D's origin, the closed leaf along +x; on a pull
door the leaf opens towards the robot's side of the wall.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.se3 import invert
from pipeline.planning.pass_through import PassLane, _base_line, _retreat, _start_side, lane_pose_W
from pipeline.planning.plan_samples import Refusal, Sample, wrap

__all__ = ["plan_pull_pass", "PULL_PASS_MIN_ANGLE_RAD", "PULL_PASS_STRATEGY"]

# the pass needs the leaf this far open at the swing's end [rad]
PULL_PASS_MIN_ANGLE_RAD = float(np.deg2rad(85.0))
# what the plan's reason says of this pass
PULL_PASS_STRATEGY = "then through the doorway round the leaf's edge, the pull door left open"
# the footprint's clearance from the reach of the leaf's edge while the base crosses behind it,
# tried in turn where the room behind the leaf is short (the checker's margin comes on top) [m]
_CROSS_CLEAR_M = (0.08, 0.05, 0.035)


def plan_pull_pass(p, samples: list[Sample], release_poses: list, angle: float) -> list[Sample]:
    """release, retreat and pass after a pull door's swing (module doc): their samples, or Refusal
    with the reason. ``p``: the door planner (door_plan._Planner: its IK, collision checks and
    settings); ``samples``: the plan so far, ending with the swing; release_poses: the hand's
    back-off [(X_WE, leaf angle, turn)]; angle: the leaf's angle at the swing's end [rad]."""
    c, robot, door = p.config, p.robot, p.door
    if angle < PULL_PASS_MIN_ANGLE_RAD:
        raise Refusal(f"pass: the swing reached {np.rad2deg(angle):.0f}°, a pull door's pass needs the leaf at "
                      f"{np.rad2deg(PULL_PASS_MIN_ANGLE_RAD):.0f}° or more")
    side = _start_side(door, samples[0].base)
    if (1.0 if door.swing == "ccw" else -1.0) != side:
        raise Refusal("pass: the leaf opens away from the robot: a push door, not a pull door's pass")
    length, width = robot.base.footprint_m
    # the doorway the maps draw (the leaf + 2.5 cm a side), less the open leaf's thickness at 90°
    free_lo, free_hi = door.thickness / 2.0, door.width + 0.025
    if free_hi - free_lo < width + 2.0 * (c.collision_margin_m + 0.01):
        raise Refusal(f"pass: the base ({width:.2f} m wide) does not fit beside the open leaf "
                      f"({free_hi - free_lo:.2f} m free)")
    through = float(np.arctan2(-side, 0.0))  # facing through the doorway
    x_lane = float((free_lo + free_hi) / 2.0)
    out = p.cartesian(samples, release_poses, "release", allow_base=False)
    out += _retreat(p, samples + out, angle)
    start = out[-1].base
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    x_start = float((X_DW @ np.array([start[0], start[1], 0.0, 1.0]))[0])
    half_diagonal = 0.5 * float(np.hypot(length, width))
    # behind the leaf on its hinge side first (the far flank clear of the leaf's room face)
    x_behind = min(x_start, -(door.thickness / 2.0 + c.collision_margin_m + half_diagonal))
    # (heading round the edge, the footprint's depth from its centre towards the edge, heading
    # through the doorway, the footprint's depth along it): round the edge side-on (its half width
    # towards the edge: the least room behind the leaf), then turned to face through; side-on all
    # the way where the room behind the leaf leaves no turn (a mecanum base strafes through, its
    # length across the doorway); facing through all the way
    ways = [(0.0, width / 2.0, through, length / 2.0), (0.0, width / 2.0, 0.0, width / 2.0),
            (through, half_diagonal, through, length / 2.0)]
    failure = Refusal("pass: no way round the open pull door's edge")
    for (cross, depth, final, final_depth), clear in ((w, k) for w in ways for k in _CROSS_CLEAR_M):
        if final != through and length > free_hi - free_lo - 2.0 * (c.collision_margin_m + 0.01):
            continue  # side-on, the base is too long for the doorway
        y_cross = side * (door.width + depth + clear)
        y_goal = -side * (c.pass_wall_depth_m / 2.0 + final_depth + c.pass_beyond_m)
        stops = [lane_pose_W(door, PassLane(x_behind, cross, (), 0.0), y_cross),
                 lane_pose_W(door, PassLane(x_lane, cross, (), 0.0), y_cross),
                 lane_pose_W(door, PassLane(x_lane, final, (), 0.0), y_cross),
                 lane_pose_W(door, PassLane(x_lane, final, (), 0.0), y_goal)]
        try:
            return out + _drive(p, out[-1], stops, angle)
        except Refusal as r:
            failure = r
    raise failure


def _drive(p, start: Sample, stops: list[np.ndarray], angle: float) -> list[Sample]:
    """The tucked base through ``stops`` [(3,)] on straight lines from ``start``, turning on the way,
    in 5 cm steps, each collision-checked with the leaf at ``angle`` [rad]; Refusal on a collision."""
    c, robot = p.config, p.robot
    out, prev = [], start
    for stop in stops:
        n = max(1, int(np.ceil(max(np.linalg.norm(stop[:2] - prev.base[:2]) / 0.05,
                                   abs(wrap(float(stop[2] - prev.base[2]))) / 0.1))))
        for base in _base_line(prev.base, stop, n):
            nxt = Sample("pass", base, robot.pass_tuck_q.copy(), angle, 0.0)
            hit = p.check_segment(prev, nxt, step_m=max(c.collision_step_m, 0.05))
            if hit:
                raise Refusal(f"pass: collision ({hit}) driving round the open pull door's edge and through",
                              part=hit)
            out.append(nxt)
            prev = nxt
    return out
