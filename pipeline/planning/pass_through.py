"""Through the door once it is open: the geometry of the pass and its plan phases.

How the robot gets through a push door with a closer on it: first, where it can, the base opens
it (:func:`plan_body_push`: the hand keeps the handle turned while the base's front presses the
closed leaf open, as a person leans into a heavy door, so a closer the hand could not overcome
is pushed by the wheels' traction); else after the hand's swing, two ways (``door_plan`` tries the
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
get through with the leaf held it must hand the leaf over round its free edge (to the base's other
side or a second grasp), which these ways do not do (both refuse it with that reason);
:mod:`pipeline.planning.pull_pass` passes a pull door left standing open instead.

The lanes assume the doorway the maps draw (the leaf + 2.5 cm a side); the collision checker,
not the lane, decides what is clear.

Frames: D is the door (conventions.md); ``side`` is +1 when the robot starts on D's +y side.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.geometry.footprint import footprint_corners_W
from pipeline.geometry.se3 import interpolate_pose, invert
from pipeline.io.door_spec import DoorSpec
from pipeline.planning.plan_samples import Refusal, Sample, line, wrap

__all__ = ["PassLane", "pass_lane_D", "lane_pose_W", "plan_pass", "plan_base_push", "plan_body_push", "body_push_stands", "pushed_angle_rad",
           "PASS_PHASES", "PULL_DOOR_REASON", "BODY_PUSH_STRATEGY"]

# the plan's phases after the swing when it passes (door_plan.PHASES has them in order)
PASS_PHASES = ("hold_open", "release", "retreat", "pass")
# how far from its limits the arm keeps every joint while the base pushes the leaf [rad]
JOINT_MARGIN_RAD = float(np.deg2rad(6.0))
# the base's heading off square to the wall while it pushes, tried in turn [rad]
# where the hand cannot let go once the leaf is at the plan's release angle, it tries this much further [rad]
BODY_PUSH_RELEASE_LATER_RAD = float(np.deg2rad(6.0))
BODY_PUSH_YAWS_RAD = tuple(float(np.deg2rad(a)) for a in (-25.0, 25.0, -40.0, 40.0, 0.0))
BODY_PUSH_STRATEGY = "the base pushes the leaf open from closed, the hand keeping the handle turned"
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
        nxt = Sample("pass", base, robot.pass_tuck_q.copy(), leaf_angle(base, prev), 0.0)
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
    """The arm to its pass tuck (``RobotModel.pass_tuck_q``: folded behind the base's front edge,
    so a leaf the base pushes or carries rests on the base, not on the hand): a straight joint move, or where that sweeps through the leaf, the
    hand on a straight line to the tuck's hand pose first (arm only, the base still)."""
    robot, last = p.robot, samples[-1]
    try:
        return p.joint_move(last, robot.pass_tuck_q, "retreat", angle, 0.0)
    except Refusal as first:
        X0 = robot.ee_pose(last.base, last.q)
        X1 = robot.ee_pose(last.base, robot.pass_tuck_q)
        n = max(2, int(np.ceil(np.linalg.norm(X1[:3, 3] - X0[:3, 3]) / 0.04)))
        try:
            out = p.cartesian(samples, [(interpolate_pose(X0, X1, s), angle, 0.0) for s in line(n)], "retreat",
                              allow_base=False)
            return out + p.joint_move(out[-1], robot.pass_tuck_q, "retreat", angle, 0.0)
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


def body_push_stands(p, start_xytheta: np.ndarray) -> list[tuple[PassLane, np.ndarray]]:
    """Where the base may stand to push a push door open from closed (module doc): (lane, stand
    pose (3,) in W) for each heading and lane tried, in order. The lane runs along the latch jamb
    (where the leaf needs the least force), the base turned off square to the wall by one of
    ``BODY_PUSH_YAWS_RAD`` (square, the hand on the handle just ahead of the base's front folds the
    arm onto its joint stops) and placed so that its corner that meets the leaf first does so
    10, 20 or 30 cm from the latch edge; the stand is as near the closed leaf as the collision margin lets
    the base come. The grasp is made from there, so the base barely moves while the hand holds the
    handle turned."""
    robot, door = p.robot, p.door
    side = _start_side(door, start_xytheta)
    margin = _body_push_margin(p)
    out = []
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    for yaw_offset in BODY_PUSH_YAWS_RAD:
        heading = float(np.arctan2(-side, 0.0) + yaw_offset)
        # the corner that meets the leaf first, across the lane from its centre [m]: put it near the
        # latch edge, where the closer's moment needs the least force
        corners_D = footprint_corners_W(lane_pose_W(door, PassLane(0.0, heading, (), 0.0), side * 1.0),
                                        robot.base.footprint_m) @ X_DW[:2, :2].T + X_DW[:2, 3]
        lead_dx = float(corners_D[int(np.argmin(side * corners_D[:, 1])), 0])
        for lead_from_latch in (0.10, 0.20, 0.30):
            lane = PassLane(x_centre_m=float(door.width - lead_from_latch - lead_dx), heading_D_rad=heading,
                            hold_y_m=(), goal_y_m=0.0)
            ys = side * np.arange(1.0, 0.0, -0.01)
            clear = np.array([pushed_angle_rad(door, lane_pose_W(door, lane, float(y)), robot.base.footprint_m, 0.0,
                                               margin) <= 0.0 for y in ys])
            if not clear[0]:
                continue
            y_stand = float(ys[-1] if clear.all() else ys[int(np.argmin(clear)) - 1])
            out.append((replace(lane, goal_y_m=y_stand), lane_pose_W(door, lane, y_stand)))
    return out


def _body_push_margin(p) -> float:
    """The planned leaf stays this far ahead of the base's footprint [m] (the checker's margin and
    the leaf's half thickness; the real leaf rests on the base)."""
    return p.config.collision_margin_m + p.door.thickness / 2.0 + 0.003


def plan_body_push(p, samples: list[Sample], lane: PassLane, turn: float, hand_at, release_rad: float) -> list[Sample]:
    """A push door opened by the base (module doc), from the plan so far: grasped from the lane's
    stand (:func:`body_push_stands`; ``lane.goal_y_m`` holds the stand's place along it) and
    ending with the handle turned (or the bar pressed) on the closed leaf. In ``unlatch`` the
    base presses on along the lane until the leaf has opened by the plan's unlatch angle, the hand
    keeping the handle; in ``swing`` it pushes the leaf on, the hand still on the handle (the bolt
    cannot drop back into the strike), until the hand can let go: once the base itself (not its
    margin) has pushed the leaf to ``release_rad`` [rad], or 6° later; then ``release`` (the hand straight out of the doorway), ``retreat``
    and ``pass``, the base pushing the leaf on to the far side. The planned leaf's angle at each
    sample is where the base's footprint, grown by the margin, pushes it (:func:`pushed_angle_rad`).
    ``hand_at(angle)``: the hand's pose (4, 4) on the handle, held as turned (``turn`` [rad]) or
    pressed, with the leaf at ``angle`` [rad]. Refusal with the
    reason (the arm cannot keep the handle, a collision, a joint at its stop)."""
    c, robot, door = p.config, p.robot, p.door
    side = _start_side(door, samples[0].base)
    length, width = robot.base.footprint_m
    margin = _body_push_margin(p)
    travel = -side
    if np.linalg.norm(samples[-1].base[:2] - lane_pose_W(door, lane, lane.goal_y_m)[:2]) > 0.05:
        raise Refusal("body push: the grasp was not made from the lane's stand")
    # along the lane in 2 cm steps from the stand until the leaf is at release_rad (at most 1.2 m on)
    ys = lane.goal_y_m + travel * np.arange(0.02, 1.2, 0.02)
    bases, angles, touching, phi = [], [], [], 0.0
    for y in ys:
        base = lane_pose_W(door, lane, float(y))
        phi = max(phi, pushed_angle_rad(door, base, robot.base.footprint_m, 0.0, margin))
        bases.append(base)
        angles.append(phi)
        # where the leaf is once the base itself touches it (the planned one is the margin ahead)
        touching.append(max([0.0] + touching[-1:] + [pushed_angle_rad(door, base, robot.base.footprint_m, 0.0, 0.0)]))
        if touching[-1] >= release_rad + BODY_PUSH_RELEASE_LATER_RAD:
            break
    else:
        raise Refusal(f"body push: the base on its lane pushes the leaf only to {np.rad2deg(phi):.0f}°")
    out: list[Sample] = []
    # the hand backs off straight out of the doorway (away from the latch jamb, which a back-off
    # along the turned leaf's normal runs into), twice as far, or towards the hinge too
    X_WD = np.asarray(door.X_WD, dtype=float)
    out_of_doorway = side * X_WD[:3, 1]
    towards_hinge = out_of_doorway - 0.5 * X_WD[:3, 0]
    backoffs = [(out_of_doorway, c.retreat_distance_m), (out_of_doorway, 2.0 * c.retreat_distance_m),
                (towards_hinge / np.linalg.norm(towards_hinge), 1.5 * c.retreat_distance_m)]
    # the push in steps, the hand letting go at the first of these angles it can back off from
    # (further on, the latch jamb may stand in the hand's way; sooner, the wrist may be cramped)
    failure = None
    done = 0
    for let_go in (release_rad, release_rad + BODY_PUSH_RELEASE_LATER_RAD):  # in order: the push only goes on
        upto = next(k for k, a in enumerate(touching) if a >= let_go - 1e-9) + 1
        for k in range(done, upto):
            # the unlatch ends once the leaf itself has opened by the unlatch angle
            phase = "unlatch" if touching[k] <= c.unlatch_angle_rad else "swing"
            # the hand rides on the handle where the base itself has put the leaf; the checker
            # sees the leaf the margin further on
            out += p.cartesian(samples + out, [(hand_at(touching[k]), angles[k], turn)], phase,
                               allow_base=False, base_nominals=[bases[k]])
        done = upto
        phi = float(angles[upto - 1])
        X_held = hand_at(float(touching[upto - 1]))
        tail = None
        for u, dist in backoffs:  # the fingers open first, so the hand may leave in any direction
            m = max(1, int(np.ceil(dist / c.cartesian_step_m)))
            poses = []
            for s_ in line(m):
                X = X_held.copy()
                X[:3, 3] += u * dist * s_
                poses.append((X, phi, turn))
            try:
                tail = p.cartesian(samples + out, poses, "release", allow_base=False)
                tail += _retreat(p, samples + out + tail, phi)
                break
            except Refusal as r:
                failure = r
        if tail is not None:
            break
    else:
        raise failure
    out += tail
    # a cramped arm (the hand on the handle just ahead of the base's front) must not be at a
    # joint's stop: the executor stops the robot there
    q = np.array([smp.q for smp in samples + out if smp.phase in ("pre_grasp", "grasp", "turn", "unlatch", "swing",
                                                                    "release")])
    near = (q < robot.q_lower + JOINT_MARGIN_RAD) | (q > robot.q_upper - JOINT_MARGIN_RAD)
    if near.any():
        j = int(np.flatnonzero(near.any(axis=0))[0])
        raise Refusal(f"body push: joint {j + 1} within {np.rad2deg(JOINT_MARGIN_RAD):.0f}° of its limit from the "
                      "pre-grasp to the release")
    clearance = c.collision_margin_m + door.thickness / 2.0 + 0.01
    # through the doorway square to the wall, on the lane along the latch jamb of the base's own pass
    through = PassLane(x_centre_m=float(door.width + 0.025 - 0.09 - width / 2.0),
                       heading_D_rad=float(np.arctan2(-side, 0.0)), hold_y_m=(), goal_y_m=0.0)
    goal_y = _goal_y(door, side, length, through.x_centre_m - width / 2.0, c.pass_wall_depth_m / 2.0, c.pass_beyond_m)

    def pushed(base: np.ndarray, prev: Sample) -> float:  # never closing while the base drives on
        a = pushed_angle_rad(door, base, robot.base.footprint_m, 0.0, clearance)
        if a > np.deg2rad(95.0):
            raise Refusal(f"body push: the base would push the leaf to {np.rad2deg(a):.0f}°, past its stop")
        return max(a, prev.door)

    return out + _drive_through(p, out[-1], lane_pose_W(door, through, goal_y), 0.05, pushed,
                                "pushing through the doorway")
