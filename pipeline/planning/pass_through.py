"""Through the door once it is open: the geometry of the pass and its plan phases.

How the robot gets through a push door with a closer on it, two ways (``door_plan`` tries the
one ``PlanConfig.pass_hold_open`` names first, then the other):
- the base pushes (:func:`plan_base_push`, first by default): the swing opens the leaf as far as
  the gap lets the base through; in ``hold_open`` the hand keeps the handle while the base drives
  onto a lane along the latch jamb until its front corner stands a few centimetres off the leaf;
  the hand lets go (``release``), the arm tucks (``retreat``) and the leaf comes to rest on the
  base; in ``pass`` the base drives on through, pushing the leaf open as a shoulder does;
- the hand holds (:func:`plan_pass`): the swing takes the leaf to 90°; in ``hold_open`` the hand
  keeps the handle where it is while the base drives into the doorway, facing through it, its
  hinge-side flank a few centimetres off the held leaf; release and retreat as above, the closer
  bringing the leaf onto the base's side, which holds it as a hip does; ``pass`` drives on.
Either way the pass ends with the whole footprint beyond the wall and clear of the leaf's sweep,
and the leaf closes behind the robot.

A pull door opens towards the robot, which then stands on the leaf's hinge side behind it: to
get through it must hand the leaf over round its free edge (to the base's other side or a second
grasp), which this planner does not do yet; both ways refuse it with that reason.

The lanes assume the doorway the maps draw (the leaf + 2.5 cm a side); the collision checker,
not the lane, decides what is clear.

Frames: D is the door (conventions.md); ``side`` is +1 when the robot starts on D's +y side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.footprint import footprint_corners_W
from pipeline.geometry.se3 import interpolate_pose, invert
from pipeline.io.door_spec import DoorSpec
from pipeline.planning.plan_samples import Refusal, Sample, line, wrap

__all__ = ["PassLane", "pass_lane_D", "lane_pose_W", "plan_pass", "plan_base_push", "pushed_angle_rad", "PASS_PHASES",
           "PULL_DOOR_REASON"]

# the plan's phases after the swing when it passes (door_plan.PHASES has them in order)
PASS_PHASES = ("hold_open", "release", "retreat", "pass")
PULL_DOOR_REASON = ("pass: a pull door opens onto the robot's side and leaves it behind the leaf; handing the leaf "
                    "over round its edge is not planned yet")


@dataclass(frozen=True)
class PassLane:
    """Where the base drives through, in D: x_centre_m [m] the lane's centre line (the base's
    centre), heading_D_rad [rad] the base's heading in D (facing through), hold_y_m (k,) [m]
    centre positions along D's y where the hand may still hold the handle while the hinge-side
    flank reaches the leaf (tried in order), goal_y_m [m] where the pass ends (footprint beyond
    the wall's far face and outside the leaf's sweep)."""

    x_centre_m: float
    heading_D_rad: float
    hold_y_m: tuple[float, ...]
    goal_y_m: float


def pass_lane_D(door: DoorSpec, push: bool, side: float, footprint_m: tuple[float, float], wall_thickness_m: float,
                flank_gap_m: float, beyond_m: float, handle_y_D_m: float) -> PassLane:
    """The lane for a pass through ``door`` opened to 90° (module doc).

    push: the leaf opens away from the robot; side: +1 / -1 (module doc); footprint_m: (length,
    width) [m]; wall_thickness_m [m]; flank_gap_m [m]: the base's hinge-side flank stands this far
    off the open leaf's face when the hand lets go; beyond_m [m]: margin past the wall's far face
    and past the leaf's sweep at the end; handle_y_D_m [m]: the held handle's y in D.
    Raises ValueError for a pull door (not planned; module doc) or a doorway the base cannot fit."""
    if side not in (1.0, -1.0):
        raise ValueError(f"side: +1 or -1, got {side}")
    if not push:
        raise ValueError(PULL_DOOR_REASON)
    length, width = (float(v) for v in footprint_m)
    x_flank = door.thickness / 2.0 + flank_gap_m  # the open leaf's face at 90° lies at x = t/2
    x_centre = x_flank + width / 2.0
    jamb = door.width + 0.025  # the scenarios' doorway: the leaf + 2.5 cm each side
    if x_centre + width / 2.0 > jamb - 0.01:
        raise ValueError(f"pass: the base ({width:.2f} m wide) does not fit between the open leaf and the latch jamb "
                         f"({jamb - x_flank:.2f} m)")
    travel = -side  # through the wall along D's y
    heading = float(np.arctan2(travel, 0.0))  # facing through: x_M along D's ±y
    wall_face = wall_thickness_m / 2.0
    # the hand can hold the handle while the arm's shoulder (0.15 m ahead of the centre) is
    # about level with it, or a little before or past it
    hold = tuple(float(handle_y_D_m - travel * (0.15 + d)) for d in (0.0, -0.1, 0.1, -0.2, 0.2))
    hold = tuple(y for y in hold if travel * y > -0.1)  # never hold from before the doorway
    goal = _goal_y(door, side, length, x_flank, wall_face, beyond_m)
    return PassLane(x_centre_m=float(x_centre), heading_D_rad=heading, hold_y_m=hold, goal_y_m=goal)


def lane_pose_W(door: DoorSpec, lane: PassLane, y_D: float) -> np.ndarray:
    """Base pose (3,) [m, m, rad] in W at ``y_D`` [m] along the lane."""
    X_WD = np.asarray(door.X_WD, dtype=float)
    p = X_WD @ np.array([lane.x_centre_m, y_D, 0.0, 1.0])
    yaw_WD = float(np.arctan2(X_WD[1, 0], X_WD[0, 0]))
    yaw = (yaw_WD + lane.heading_D_rad + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([p[0], p[1], yaw])


def plan_pass(p, samples: list[Sample], release_poses: list, angle: float, push: bool) -> list[Sample]:
    """hold_open, release, retreat and pass after the swing (module doc): their samples, or
    Refusal with the reason. ``p``: the door planner (door_plan._Planner: its IK, collision
    checks and settings); ``samples``: the plan so far, ending with the swing; release_poses:
    the hand's back-off [(X_WE, leaf angle, turn)]; angle: the leaf's angle at the swing's end
    [rad]; push: the leaf opens away from the robot."""
    c, robot, door = p.config, p.robot, p.door
    last = samples[-1]
    X_WE = robot.ee_pose(last.base, last.q)
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    side = _start_side(door, samples[0].base)
    try:
        lane = pass_lane_D(door, push, side, robot.base.footprint_m, c.pass_wall_depth_m,
                           c.pass_flank_gap_m, c.pass_beyond_m, float((X_DW @ X_WE)[1, 3]))
    except ValueError as e:
        raise Refusal(str(e)) from None
    if angle < np.deg2rad(85.0):
        raise Refusal(f"pass: the swing reached {np.rad2deg(angle):.0f}°, the pass needs the leaf at 85°-90°")
    failure = Refusal("pass: no base pose in the doorway from which the hand holds the leaf")
    # the hand's back-off as the plain plan has it, and twice as far (a tuck from closer to the
    # leaf may sweep the fingers through it)
    attempts = [(y, r) for y in lane.hold_y_m for r in (release_poses, _further(release_poses, 2.0))]
    for y_hold, backoff in attempts:
        goal = lane_pose_W(door, lane, y_hold)
        dist = float(np.linalg.norm(goal[:2] - last.base[:2])) + 0.3 * abs(wrap(goal[2] - last.base[2]))
        n = max(2, int(np.ceil(dist / 0.04)))
        nominals = _base_line(last.base, goal, n)
        try:
            out = p.cartesian(samples, [(X_WE, angle, last.turn)] * n, "hold_open", allow_base=False,
                              base_nominals=nominals)
            out += p.cartesian(samples + out, backoff, "release", allow_base=False)
            out += _retreat(p, samples + out, angle)
            return out + _drive_through(p, out[-1], lane_pose_W(door, lane, lane.goal_y_m), 0.1,
                                        lambda base, prev: angle, "driving through the doorway")
        except Refusal as r:
            failure = r
    raise failure


def pushed_angle_rad(door: DoorSpec, base_xytheta: np.ndarray, footprint_m: tuple[float, float], angle_rad: float,
                     margin_m: float) -> float:
    """The leaf's angle [rad] once the base at ``base_xytheta`` (3,) has pushed it open from
    ``angle_rad``: the largest angle, seen from the hinge, of a footprint corner (the rectangle
    grown by ``margin_m`` [m]) that lies within the leaf's reach on its swing side, or
    ``angle_rad`` when none does (the leaf is not in the way)."""
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    corners = footprint_corners_W(base_xytheta, footprint_m, grow_m=margin_m) @ X_DW[:2, :2].T + X_DW[:2, 3]
    sgn = 1.0 if door.swing == "ccw" else -1.0
    r = np.linalg.norm(corners, axis=1)
    alpha = np.arctan2(sgn * corners[:, 1], corners[:, 0])
    touching = (r < door.width + margin_m) & (sgn * corners[:, 1] > 0.0) & (alpha > angle_rad)
    return float(max(angle_rad, float(alpha[touching].max()) if touching.any() else angle_rad))


def plan_base_push(p, samples: list[Sample], release_poses: list, angle: float, push: bool) -> list[Sample]:
    """The pass where the arm does not hold the leaf wide open: in ``hold_open`` the hand keeps
    the handle where the swing left it while the base drives into the doorway, facing through
    it along the latch jamb, until its front corner stands a few centimetres off the leaf; the
    hand lets go and the arm tucks (the closer rests the leaf on the base); in ``pass`` the base
    drives on through, its front and side pushing the leaf open as a person's shoulder does (the
    leaf's angle at each sample is where the base has pushed it: :func:`pushed_angle_rad`), to
    the far side clear of the sweep. Refusal with the reason when a collision or the geometry
    rules it out. Arguments as :func:`plan_pass`."""
    side = _start_side(p.door, samples[0].base)
    if not push:
        raise Refusal(PULL_DOOR_REASON)
    failure = Refusal("pass: no lane through the doorway")
    # lanes along the latch jamb, where the leaf needs opening least, its frame and the margin
    # clear by these [m], tried in turn
    for jamb_clearance in (0.09, 0.14, 0.20, 0.06):
        try:
            return _base_push_lane(p, samples, release_poses, angle, side, jamb_clearance)
        except Refusal as r:
            failure = r
    raise failure


def _base_push_lane(p, samples: list[Sample], release_poses: list, angle: float, side: float,
                    jamb_clearance: float) -> list[Sample]:
    c, robot, door = p.config, p.robot, p.door
    last = samples[-1]
    length, width = robot.base.footprint_m
    jamb = door.width + 0.025
    x_centre = jamb - jamb_clearance - width / 2.0
    lane = PassLane(x_centre_m=float(x_centre), heading_D_rad=float(np.arctan2(-side, 0.0)), hold_y_m=(),
                    goal_y_m=0.0)
    wall_face = c.pass_wall_depth_m / 2.0
    goal_y = _goal_y(door, side, length, x_centre - width / 2.0, wall_face, c.pass_beyond_m)
    clearance = c.collision_margin_m + door.thickness / 2.0 + 0.01  # the leaf's face, the checker's margin

    def leaf_at(y: float) -> float:  # the block pose as close to the leaf as the checker's margin lets it
        return pushed_angle_rad(door, lane_pose_W(door, lane, y), robot.base.footprint_m, angle,
                                c.collision_margin_m + door.thickness / 2.0 + 0.003)

    # where the base blocks the leaf: as far into the doorway as it goes without pushing it
    ys = side * (wall_face + length / 2.0 + 0.10) - side * np.arange(0.0, 2.0, 0.02)
    pushing = np.array([leaf_at(float(y)) > angle + 1e-9 for y in ys])
    if pushing[0]:
        raise Refusal("pass: the open leaf leaves the base no place in front of the doorway")
    y_block = float(ys[int(np.argmax(pushing)) - 1 if pushing.any() else -1])
    # onto the lane in front of the wall first, then along it: the base clears the jambs
    entry_y = side * (wall_face + length / 2.0 + 0.05)
    block = lane_pose_W(door, lane, y_block)
    entry = lane_pose_W(door, lane, entry_y)
    block_kept = block.copy()
    block_kept[2] = last.base[2]
    # straight to where it blocks (towards the hand: the stretched arm folds); else onto the lane
    # in front of the wall first, then along it (clear of the latch jamb); else keeping the
    # swing's heading (a wrist near its singularity flips when the base turns under it)
    routes = [[block]] + ([[entry, block]] if side * (entry_y - y_block) > 0.0 else []) + [[block_kept]]
    X_WE = robot.ee_pose(last.base, last.q)
    failure = None
    for stops in routes:
        nominals, prev_pose = [], last.base
        for pose in stops:
            nominals += _base_line(prev_pose, pose, max(2, int(np.ceil(np.linalg.norm(pose[:2] - prev_pose[:2]) / 0.04))))
            prev_pose = pose
        try:
            # arm-only IK from each nominal base pose, the base moved off it (whole-body) only where
            # the arm alone cannot keep the hand on the handle
            out = p.cartesian(samples, [(X_WE, angle, last.turn)] * len(nominals), "hold_open", allow_base=True,
                              base_nominals=nominals)
            break
        except Refusal as r:
            failure = r
    else:
        raise failure
    # the hand backs off twice as far as in a plain release: the leaf comes a few centimetres
    # after it onto the base, the handle with it
    out += p.cartesian(samples + out, _further(release_poses, 2.0), "release", allow_base=False)
    out += _retreat(p, samples + out, angle)

    def pushed(base: np.ndarray, prev: Sample) -> float:  # never closing while the base drives on
        phi = pushed_angle_rad(door, base, robot.base.footprint_m, angle, clearance)
        if phi > np.deg2rad(95.0):
            raise Refusal(f"pass: the base would push the leaf to {np.rad2deg(phi):.0f}°, past its stop")
        return max(phi, prev.door)

    return out + _drive_through(p, out[-1], lane_pose_W(door, lane, goal_y), 0.05, pushed,
                                "pushing through the doorway")


def _goal_y(door: DoorSpec, side: float, length_m: float, x_flank_m: float, wall_face_m: float,
            beyond_m: float) -> float:
    """D's y [m] of the base's centre where the pass ends: the rear corners ``beyond_m`` past the
    wall's far face and outside the leaf's sweep (radius its width) for a flank at ``x_flank_m``."""
    past_wall = wall_face_m + length_m / 2.0 + beyond_m
    sweep = float(np.sqrt(max((door.width + beyond_m) ** 2 - x_flank_m ** 2, 0.0))) + length_m / 2.0
    return float(-side * max(past_wall, sweep))


def _base_line(a: np.ndarray, b: np.ndarray, n: int) -> list[np.ndarray]:
    """n base poses (3,) on the straight line from ``a`` (excluded) to ``b``, turning the short way."""
    d = np.array([b[0] - a[0], b[1] - a[1], wrap(b[2] - a[2])])
    return [a + s * d for s in line(n)]


def _drive_through(p, start: Sample, goal: np.ndarray, step_m: float, leaf_angle, what: str) -> list[Sample]:
    """The tucked base on a straight line from ``start`` to ``goal`` (3,), heading ``goal``'s, in
    ``step_m`` [m] steps, each collision-checked with the leaf at ``leaf_angle(base, previous
    sample)`` [rad]; Refusal naming ``what`` on a collision."""
    c, robot = p.config, p.robot
    out, prev = [], start
    for s in line(max(1, int(np.ceil(np.linalg.norm(goal[:2] - start.base[:2]) / step_m)))):
        base = start.base + s * (goal - start.base)
        base[2] = goal[2]
        nxt = Sample("pass", base, robot.tuck_q.copy(), leaf_angle(base, prev), 0.0)
        hit = p.check_segment(prev, nxt, step_m=max(c.collision_step_m, 0.05))
        if hit:
            raise Refusal(f"pass: collision ({hit}) {what} at leaf {np.rad2deg(nxt.door):.0f}°", part=hit)
        out.append(nxt)
        prev = nxt
    return out


def _start_side(door: DoorSpec, base_xytheta: np.ndarray) -> float:
    """+1 when the base (3,) stands on D's +y side of the wall, else -1."""
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    return 1.0 if float(X_DW[1, :2] @ np.asarray(base_xytheta, dtype=float)[:2] + X_DW[1, 3]) >= 0.0 else -1.0


def _retreat(p, samples: list[Sample], angle: float) -> list[Sample]:
    """The arm to its tuck: a straight joint move, or where that sweeps through the leaf, the
    hand on a straight line to the tuck's hand pose first (arm only, the base still)."""
    robot, last = p.robot, samples[-1]
    try:
        return p.joint_move(last, robot.tuck_q, "retreat", angle, 0.0)
    except Refusal as first:
        X0 = robot.ee_pose(last.base, last.q)
        X1 = robot.ee_pose(last.base, robot.tuck_q)
        n = max(2, int(np.ceil(np.linalg.norm(X1[:3, 3] - X0[:3, 3]) / 0.04)))
        try:
            out = p.cartesian(samples, [(interpolate_pose(X0, X1, s), angle, 0.0) for s in line(n)], "retreat",
                              allow_base=False)
            return out + p.joint_move(out[-1], robot.tuck_q, "retreat", angle, 0.0)
        except Refusal:
            raise first from None


def _further(release_poses: list, factor: float) -> list:
    """The hand's back-off [(X_WE, leaf angle, turn)] carried on along its line to ``factor``
    times its length, in as many steps again per length."""
    start, end = release_poses[0][0][:3, 3], release_poses[-1][0][:3, 3]
    n = len(release_poses)
    step = (end - start) / max(n - 1, 1)
    X_end, angle, turn = release_poses[-1]
    extra = []
    for k in range(1, int(round((factor - 1.0) * n)) + 1):
        X = np.array(X_end, dtype=float, copy=True)
        X[:3, 3] += step * k
        extra.append((X, angle, turn))
    return list(release_poses) + extra
