"""The door-opening trajectory T = {(M_i, a_i)}: base pose and arm joints over time.

Phases (each waypoint is tagged): ``approach`` (arm to the driving posture, base drives to the
handle: straight or OMPL around obstacles), ``pre_grasp`` (arm moves in joint space to a hand
pose ``pre_grasp_distance`` in front of the handle), ``grasp`` (straight line onto the handle),
``turn`` (lever: about its spindle ~40°; knob: about its axis ~85°; bars: none), ``unlatch``
(push bar: depress; all: open the leaf a few degrees with the arm alone, then let the handle
return), ``swing`` (the hand follows the hinge arc X_WE(φ) = X_WD · Rz(±φ) · X_DH · X_HE while
the base moves with it), ``release`` (the hand backs off), ``retreat`` (arm back to the driving
posture).

Every waypoint is solved by the Jacobian-inverse IK (pipeline.robot.kinematics), warm-started
from the previous one. The base's motion during the swing follows one of a few strategies:
its heading turns with the leaf by a fraction κ (1: rigid with the hand, 0: fixed heading) and
its position keeps the hand where it was at the grasp; the whole-body IK then absorbs what the
arm alone cannot, while a null-space term pushes elbow, wrist and base away from walls. On
push doors the released handle may pivot in a loose pinch so the hand clears the latch jamb.
The first strategy whose every waypoint is reachable, within limits and free of collisions
(self, walls, leaf at the waypoint's angle, densely between waypoints) wins.
A plan is refused, with a reason, if the Cartesian part cannot be followed (a waypoint off by
more than the IK tolerance, or a branch flip, ends the strategy, so a returned plan always has
Cartesian fraction 1 ≥ 0.99), a limit is broken or anything collides.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from pipeline.geometry.se3 import interpolate_pose, invert, make_transform, rotation_about_axis, rot_z
from pipeline.io.door_spec import DoorSpec, HandleSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.base_path import FootprintChecker, plan_base_path
from pipeline.planning.pull_pass import PULL_PASS_STRATEGY, plan_pull_pass
from pipeline.planning.pass_through import (BODY_PUSH_STRATEGY, PULL_DOOR_REASON, body_push_stands, lane_pose_W,
                                            plan_base_push, plan_body_push, plan_pass)
from pipeline.planning.plan_samples import OutOfTime as _OutOfTime
from pipeline.planning.plan_samples import Refusal as _Refusal
from pipeline.planning.plan_samples import Sample as _Sample
from pipeline.planning.plan_samples import line as _line
from pipeline.planning.plan_samples import wrap as _wrap
from pipeline.planning.plan_bounds import MAX_APPROACH_M, check_base_start
from pipeline.planning.plan_types import PlanConfig, PlanResult, Waypoint
from pipeline.planning.plan_timing import acceleration_limits, trajectory_coordinates
from pipeline.planning.plan_timing import phase_stops as _phase_stops
from pipeline.planning.plan_timing import time_parametrise as _time_parametrise
from pipeline.planning.wall_repulsion import WallRepulsion
from pipeline.planning.world import CollisionChecker, PlanningWorld
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel, planar_to_transform

__all__ = [
    "PlanConfig",
    "Waypoint",
    "PlanResult",
    "plan_door_opening",
    "hand_pose_W",
    "handle_pose_D",
    "passable_angle_rad",
    "PHASES",
    "MAX_APPROACH_M",
]

PHASES = ("approach", "pre_grasp", "grasp", "turn", "unlatch", "swing", "hold_open", "release", "retreat", "pass")


def handle_pose_D(handle: HandleSpec, turn_rad: float = 0.0, depress_m: float = 0.0) -> np.ndarray:
    """X_DH (4, 4) of a handle turned by ``turn_rad`` (lever: about its spindle, free end down;
    knob: about its axis) and pushed ``depress_m`` toward the door (push bar)."""
    X_DH = np.asarray(handle.X_DH, dtype=float)
    x_H, y_H, z_H, p_H = X_DH[:3, 0], X_DH[:3, 1], X_DH[:3, 2], X_DH[:3, 3]
    if turn_rad and handle.type in ("lever", "knob"):
        if handle.type == "lever":
            pivot = p_H - x_H * (handle.length or 0.0) / 2.0
            # the tip moves along ω × x_H = ±y_H; choose the sign that takes it down
            sign = 1.0 if y_H[2] <= 0.0 else -1.0
        else:
            pivot, sign = p_H, 1.0
        R = rotation_about_axis(z_H, sign * turn_rad)
        X_turn = make_transform(R, pivot - R @ pivot)
        X_DH = X_turn @ X_DH
    if depress_m:
        X_DH = X_DH @ make_transform(None, [0.0, 0.0, -depress_m])
    return X_DH


def hand_pose_W(door: DoorSpec, handle: HandleSpec, X_HE: np.ndarray, door_angle_rad: float,
                turn_rad: float = 0.0, depress_m: float = 0.0, back_off_m: float = 0.0) -> np.ndarray:
    """X_WE = X_WD · Rz(±φ) · X_DH(β) · X_HE, optionally backed off along E's −z by back_off_m."""
    sign = 1.0 if door.swing == "ccw" else -1.0
    X = door.X_WD @ make_transform(rot_z(sign * door_angle_rad)) @ handle_pose_D(handle, turn_rad, depress_m) @ X_HE
    if back_off_m:
        X = X @ make_transform(None, [0.0, 0.0, -back_off_m])
    return X


def _handle_protrusion(handle: HandleSpec | None) -> float:
    if handle is None:
        return 0.0
    return float((handle.standoff or 0.0) + (handle.radius or 0.0))


def passable_angle_rad(door: DoorSpec, passage_width_m: float) -> float | None:
    """Smallest leaf angle [rad] whose gap to the latch jamb is ``passage_width_m`` wide, or None
    if even a fully open leaf leaves less. The gap is w · sin φ less the leaf's half thickness and
    the handle that faces the gap."""
    opening_face = "-y" if door.swing == "ccw" else "+y"  # this face turns toward the passage
    need = passage_width_m + door.thickness / 2.0 + _handle_protrusion(door.handle_on(opening_face))
    if need >= door.width:
        return None
    return float(np.arcsin(need / door.width))


# ---------------------------------------------------------------------------------------------
# planner internals
# ---------------------------------------------------------------------------------------------

def _planar(X: np.ndarray) -> np.ndarray:
    return np.array([X[0, 3], X[1, 3], np.arctan2(X[1, 0], X[0, 0])])


class _Planner:
    def __init__(self, door: DoorSpec, handle: HandleSpec, robot: RobotModel, world: PlanningWorld,
                 config: PlanConfig, t0: float | None = None):
        self.door, self.handle, self.robot, self.world, self.config = door, handle, robot, world, config
        limit = config.time_limit_s
        self.deadline = np.inf if limit is None else (time.perf_counter() if t0 is None else t0) + limit
        self.collide = CollisionChecker(robot, world, margin_m=config.collision_margin_m)
        self.ik_arm = IKConfig(max_iters=60, damping=config.ik_damping, tol_pos_m=config.ik_tol_pos_m * 0.2,
                               tol_rot_rad=config.ik_tol_rot_rad * 0.2, move_base=False)
        self.ik_body = IKConfig(max_iters=80, damping=config.ik_damping, tol_pos_m=config.ik_tol_pos_m * 0.2,
                                tol_rot_rad=config.ik_tol_rot_rad * 0.2, move_base=True, base_weight=2.0)
        self.avoid = (WallRepulsion(robot, world, config.wall_avoidance_gain, config.wall_influence_m)
                      if config.wall_avoidance_gain > 0 else None)
        X_ME = robot.ee_pose(np.zeros(3), robot.posture_q)
        self.X_ME_ready = X_ME
        self.seed_q = robot.posture_q.copy()  # IK seed without warm start
        self.footprint = driving_footprint(world, robot, config)
        self.ready_offset_M = X_ME[:2, 3].copy()
        self.ready_yaw_M = float(np.arctan2(X_ME[1, 2], X_ME[0, 2]))  # heading of the approach axis

    def check_time(self) -> None:
        """_OutOfTime once the plan's wall-clock budget is spent (asked between IK solves and collision checks)."""
        if time.perf_counter() > self.deadline:
            raise _OutOfTime()

    def time_left_s(self) -> float:
        return float(self.deadline - time.perf_counter())

    # -- IK ---------------------------------------------------------------------------------
    def reach(self, X_WE: np.ndarray, base: np.ndarray, q: np.ndarray, allow_base: bool,
              base_nominal: np.ndarray | None = None, avoid: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        secondary = self.avoid if avoid else None
        res = solve_ik(self.robot, X_WE, base, q, self.ik_arm, q_posture=q, secondary=secondary)
        if not res.success and allow_base:
            res = solve_ik(self.robot, X_WE, base, res.q if res.pos_error_m < 0.05 else q, self.ik_body,
                           q_posture=self.robot.posture_q,
                           base_posture_xytheta=base if base_nominal is None else base_nominal,
                           secondary=secondary)
        if not res.success:
            return None
        if res.pos_error_m > self.config.ik_tol_pos_m or res.rot_error_rad > self.config.ik_tol_rot_rad:
            return None
        return res.base_xytheta, res.q

    def grasp_base(self, X_WE: np.ndarray, back_m: float, lateral_m: float) -> np.ndarray:
        """Base pose facing the handle that puts the hand where the ready posture has it, with the
        base ``back_m`` [m] further back and ``lateral_m`` [m] to its right."""
        a = X_WE[:3, 2]
        yaw = float(np.arctan2(a[1], a[0])) - self.ready_yaw_M
        R = rot_z(yaw)[:2, :2]
        p = X_WE[:2, 3] - R @ (self.ready_offset_M + np.array([back_m, lateral_m]))
        return np.array([p[0], p[1], _wrap(yaw)])

    # -- segments ---------------------------------------------------------------------------
    def check_segment(self, a: _Sample, b: _Sample, step_m: float | None = None) -> str | None:
        """Collision along the straight joint/base/door interpolation from a to b (b included)."""
        c = self.config
        dq = np.max(np.abs(b.q - a.q)) if len(a.q) else 0.0
        db = float(np.linalg.norm(b.base[:2] - a.base[:2]))
        dth = abs(_wrap(b.base[2] - a.base[2]))
        dd = abs(b.door - a.door)
        n = int(max(1, np.ceil(max(dq, dth, dd) / c.collision_step_rad),
                    np.ceil(db / (step_m or c.collision_step_m))))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            self.check_time()
            base = np.array([a.base[0] + s * (b.base[0] - a.base[0]), a.base[1] + s * (b.base[1] - a.base[1]),
                             a.base[2] + s * _wrap(b.base[2] - a.base[2])])
            hit = self.collide.first_collision(base, a.q + s * (b.q - a.q), a.door + s * (b.door - a.door))
            if hit:
                return hit
        return None

    def cartesian(self, samples: list[_Sample], poses: list[tuple[np.ndarray, float, float]], phase: str,
                  allow_base: bool, base_nominals: list[np.ndarray] | None = None,
                  body_first: bool = False, enough: int | None = None) -> list[_Sample]:
        """Follow hand poses [(X_WE, door angle, turn)] from the last sample; raises _Refusal,
        unless ``enough`` poses were followed before it (then those are returned)."""
        out: list[_Sample] = []
        followed = [0]  # poses reached (a halved step adds more samples than poses)
        try:
            self._follow(samples[-1], poses, phase, allow_base, base_nominals, body_first, out, followed)
        except _Refusal:
            if enough is None or followed[0] < enough:
                raise
        return out

    def _follow(self, prev: _Sample, poses, phase, allow_base, base_nominals, body_first, out: list,
                followed: list[int]) -> None:
        for k, (X_WE, door_angle, turn) in enumerate(poses):
            self.check_time()
            base_start = prev.base if base_nominals is None else base_nominals[k]
            steps = self._steps(prev, X_WE, door_angle, turn, base_start, phase, allow_base, body_first, 0)
            if steps is None:
                raise _Refusal(f"{phase}: the hand cannot follow the handle at waypoint {k + 1}/{len(poses)} "
                               f"(door {np.rad2deg(door_angle):.0f}°)", fraction=k / len(poses))
            if not steps:
                raise _Refusal(f"{phase}: the arm would flip configuration at waypoint {k + 1}/{len(poses)}",
                               fraction=k / len(poses))
            for s in steps:
                hit = self.check_segment(prev, s)
                if hit:
                    raise _Refusal(f"{phase}: collision ({hit}) at door {np.rad2deg(s.door):.0f}°", part=hit)
                out.append(s)
                prev = s
            followed[0] = k + 1

    def _steps(self, prev: _Sample, X_WE: np.ndarray, door_angle: float, turn: float, base_start: np.ndarray,
               phase: str, allow_base: bool, body_first: bool, depth: int) -> list[_Sample] | None:
        """Samples from ``prev`` to the hand pose ``X_WE``: one, or where the joints would jump
        more than ``max_joint_jump_rad`` on the way, the step halved (up to ``max_step_halvings``
        times; a coarse step across a near-singular stretch jumps, a real change of IK branch
        jumps however fine the steps). None: unreachable; []: the arm flips."""
        self.check_time()
        q_seed = prev.q if self.config.warm_start else self.seed_q
        if body_first:  # whole-body IK at once, keeping the base near its nominal pose
            res = solve_ik(self.robot, X_WE, base_start, q_seed, self.ik_body, q_posture=prev.q,
                           base_posture_xytheta=base_start, secondary=self.avoid)
            sol = (res.base_xytheta, res.q) if res.success else self.reach(
                X_WE, base_start, q_seed, allow_base, base_nominal=base_start, avoid=True)
        else:
            sol = self.reach(X_WE, base_start, q_seed, allow_base, base_nominal=base_start,
                             avoid=phase in ("unlatch", "swing"))
        if sol is None:
            return None
        base, q = sol
        if np.max(np.abs(q - prev.q)) <= self.config.max_joint_jump_rad:
            return [_Sample(phase, base, q, door_angle, turn, cartesian=True)]
        if depth >= self.config.max_step_halvings:
            return []
        X_mid = interpolate_pose(self.robot.ee_pose(prev.base, prev.q), X_WE, 0.5)
        base_mid = np.array([(prev.base[0] + base_start[0]) / 2.0, (prev.base[1] + base_start[1]) / 2.0,
                             prev.base[2] + _wrap(base_start[2] - prev.base[2]) / 2.0])
        first = self._steps(prev, X_mid, (prev.door + door_angle) / 2.0, (prev.turn + turn) / 2.0, base_mid,
                            phase, allow_base, body_first, depth + 1)
        if not first:
            return first
        second = self._steps(first[-1], X_WE, door_angle, turn, base_start, phase, allow_base, body_first, depth + 1)
        return second if not second else first + second

    def tuck(self, base_start: np.ndarray, q0: np.ndarray) -> list[_Sample]:
        """The start, then the arm to the driving posture unless it is there already."""
        start = _Sample("approach", base_start.copy(), q0.copy())
        if np.max(np.abs(q0 - self.robot.tuck_q)) <= 1e-6:
            return [start]
        return [start, *self.joint_move(start, self.robot.tuck_q, "approach", 0.0, 0.0)]

    def drive(self, last: _Sample, goal_xytheta: np.ndarray) -> tuple[list[_Sample], str]:
        """The tucked robot's base path from ``last`` to ``goal_xytheta`` (3,): its samples after
        ``last``, each segment collision-checked, and how it was found; _Refusal when there is none."""
        c = self.config
        self.check_time()
        budget_s = min(c.approach_time_limit_s, max(0.01, self.time_left_s()))  # OMPL's search within the plan's
        path, how = plan_base_path(self.footprint, last.base, goal_xytheta, time_limit_s=budget_s,
                                   step_m=0.25, step_rad=0.3, seed=c.seed)
        self.check_time()
        if path is None:
            raise _Refusal(how, part="base_link vs walls" if "wall" in how or "room" in how else None)
        out, prev = [], last
        for b in path[1:]:
            s = _Sample("approach", b, self.robot.tuck_q.copy())
            hit = self.check_segment(prev, s, step_m=max(c.collision_step_m, 0.1))
            if hit:
                raise _Refusal(f"approach: collision ({hit}) on the base path", part=hit)
            out.append(s)
            prev = s
        return out, how

    def base_move(self, start: _Sample, goal: np.ndarray, phase: str) -> list[_Sample]:
        """The base straight to ``goal`` (3,), the arm as it is, the leaf closed (collision-checked)."""
        s = _Sample(phase, np.asarray(goal, dtype=float).copy(), start.q.copy(), start.door, start.turn)
        hit = self.check_segment(start, s)
        if hit:
            raise _Refusal(f"{phase}: collision ({hit}) on the base's last stretch", part=hit)
        return [s]

    def joint_move(self, start: _Sample, q_goal: np.ndarray, phase: str, door_angle: float, turn: float) -> list[_Sample]:
        s = _Sample(phase, start.base.copy(), q_goal.copy(), door_angle, turn)
        hit = self.check_segment(start, s)
        if hit:
            raise _Refusal(f"{phase}: collision ({hit}) while moving the arm", part=hit)
        return [s]


def _waypoints(samples: list[_Sample], robot: RobotModel, config: PlanConfig) -> tuple[Waypoint, ...]:
    """T from the samples: timed (:func:`_time_parametrise`), each with its hand pose by FK."""
    times = _time_parametrise(samples, robot, config)
    return tuple(
        Waypoint(t=t, phase=s.phase, base_xytheta=s.base.copy(), M=planar_to_transform(s.base), a=s.q.copy(),
                 X_WE=robot.ee_pose(s.base, s.q), door_angle_rad=float(s.door), handle_angle_rad=float(s.turn))
        for t, s in zip(times, samples))


# ---------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------

def driving_footprint(world: PlanningWorld, robot: RobotModel, config: PlanConfig = PlanConfig()) -> FootprintChecker:
    """The base's footprint for driving in ``world``, the tucked arm's reach beyond its front edge
    included, kept ``config.base_clearance_m`` clear: what a base path's every pose, its start
    first, must satisfy."""
    tuck_reach = max(0.0, float(robot.ee_pose(np.zeros(3), robot.tuck_q)[0, 3]) + 0.03 - robot.base.footprint_m[0] / 2.0)
    return FootprintChecker(world, robot.base.footprint_m[0], robot.base.footprint_m[1], config.base_clearance_m,
                            front_extra_m=tuck_reach)


def _choose_face(door: DoorSpec, face: str | None, base_start: np.ndarray) -> HandleSpec:
    if face is not None:
        if face not in ("+y", "-y"):
            raise ValueError(f"face: must be '+y' or '-y', got {face!r}")
        handle = door.handle_on(face)
        if handle is None:
            raise _Refusal(f"the door has no handle on face {face}")
        return handle
    if not door.handles:
        raise _Refusal("the door has no handle")
    p_D = invert(door.X_WD) @ np.array([base_start[0], base_start[1], 0.0, 1.0])
    side = "+y" if p_D[1] >= 0.0 else "-y"
    return door.handle_on(side) or door.handles[0]


def plan_door_opening(door: DoorSpec, face: str | None, robot: RobotModel, occupancy: OccupancyMap | None,
                      base_start_xytheta: np.ndarray, q_start: np.ndarray | None = None,
                      config: PlanConfig = PlanConfig()) -> PlanResult:
    """Build T that opens ``door`` from its handle on ``face`` (None: the side the robot is on).

    base_start_xytheta (3,) [m, m, rad]: the base's pose in W; q_start (n_arm,) [rad] the arm's
    (None: the driving posture). Returns a PlanResult; ``ok`` False carries the reason (and the
    colliding pair when a collision decided it). Bad input raises ValueError.
    """
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    base_start, q0 = robot.check_inputs(base_start_xytheta, robot.tuck_q if q_start is None else q_start)
    check_base_start(door.X_WD, base_start)
    if not robot.within_limits(q0):
        raise ValueError("q_start: outside the arm's joint limits")
    face_used, htype = face, None
    try:
        handle = _choose_face(door, face, base_start)
        face_used, htype = handle.face, handle.type
        if handle.type == "flush":
            raise _Refusal(f"the flush handle on face {handle.face} lies in the leaf plane: the parallel gripper has "
                           f"nothing standing off the leaf to close on (a recess or flush swing handle needs a hook "
                           f"or a suction tool); not planned")
        world = PlanningWorld(door, occupancy, base_start[:2], config.world)
        planner = _Planner(door, handle, robot, world, config, t0)
        timing["world"] = (time.perf_counter() - t0) * 1e3
        result = _plan(planner, base_start, q0, timing, t0)
        if config.pass_through and _is_push(door, handle) and not _passes(result):
            # no pass the first way (hold the leaf at 90°, or block it where the swing left it):
            # the other way, kept only when it does pass
            other = replace(config, pass_hold_open=not config.pass_hold_open)
            try:
                second = _plan(_Planner(door, handle, robot, world, other, t0), base_start, q0, {}, t0)
                if _passes(second):
                    result = second
            except (_Refusal, _OutOfTime):  # the first plan stands
                pass
    except _Refusal as r:
        timing["total"] = (time.perf_counter() - t0) * 1e3
        return PlanResult(ok=False, reason=r.reason, colliding_part=r.part, timing_ms=timing, face=face_used,
                          handle_type=htype, cartesian_fraction=r.fraction or 0.0)
    except _OutOfTime:
        timing["total"] = (time.perf_counter() - t0) * 1e3
        return PlanResult(ok=False, reason=time_limit_reason(config.time_limit_s), timing_ms=timing,
                          face=face_used, handle_type=htype)
    timing["total"] = (time.perf_counter() - t0) * 1e3
    return PlanResult(ok=True, reason=result["reason"], waypoints=result["waypoints"], timing_ms=timing,
                      face=face_used, handle_type=htype, opening_angle_rad=result["angle"], aim_angle_rad=result["aim"],
                      cartesian_fraction=1.0, strategy=result["strategy"], grasp_pivots=result["pivots"],
                      candidate=result["candidate"])


def _passes(result: dict) -> bool:
    """Whether a plan's waypoints drive through the doorway (end with the pass phase)."""
    return any(w.phase == "pass" for w in result["waypoints"])


def time_limit_reason(limit_s: float) -> str:
    """The refusal of a plan stopped at its time limit (the service's planner process says the same)."""
    return (f"time limit: planning stopped after {limit_s:g} s without a plan (finer steps, more halvings "
            f"or options than this door needs take longer; see the plan settings' ranges)")


def _target_angle(door: DoorSpec, robot: RobotModel, config: PlanConfig, wide_open: bool = False) -> float:
    """The swing's target [rad]: ``opening_angle_rad``, or less where the gap already lets the
    base through (``stop_when_passable``) unless the door is to be opened wide (a pass)."""
    target = config.opening_angle_rad
    if config.stop_when_passable and not wide_open:
        phi = passable_angle_rad(door, robot.base.footprint_m[1] + 2.0 * config.passage_clearance_m)
        if phi is not None:
            target = min(target, phi)
    return float(max(target, config.unlatch_angle_rad + 1e-3))


# pivot axes in H: knob and lever about the finger pads' axis (H's y, vertical), pull bar about
# the bar itself (H's x, vertical); the push bar is pushed flat and keeps its grasp
_PIVOT_AXIS_H = {"knob": np.array([0.0, 1.0, 0.0]), "lever": np.array([0.0, 1.0, 0.0]),
                 "pull_bar": np.array([1.0, 0.0, 0.0])}


def has_yawed_grasps(handle_type: str) -> bool:
    """Whether :attr:`PlanConfig.grasp_yaw_options_rad` applies to a handle of this type (those
    with a pivot axis: knob, lever, pull bar; a push bar is pushed flat)."""
    return handle_type in _PIVOT_AXIS_H


# the hook grasps' turn about a pull bar from the square pinch, tried in turn [deg]
HOOK_ANGLES_DEG = (75.0, -75.0, 60.0, -60.0)


def _opens_wide(c: PlanConfig, push: bool) -> bool:
    """Whether the swing aims for the leaf wide open (``opening_angle_rad``) for a pass: a push door
    held open by the hand, or a pull door left open for the base to go round (pull_pass)."""
    return c.pass_through and (c.pass_hold_open if push else c.pass_pull)


def _is_push(door: DoorSpec, handle: HandleSpec) -> bool:
    return (handle.face == "+y") != (door.swing == "ccw")


def _plan(p: _Planner, base_start: np.ndarray, q0: np.ndarray, timing: dict, t0: float) -> dict:
    c, robot, door, handle = p.config, p.robot, p.door, p.handle
    opening = float(robot.config.get("gripper", {}).get("max_opening_m", np.inf))
    if 2.0 * (handle.radius or 0.0) > opening:
        raise _Refusal(f"the {handle.type} ({2 * handle.radius * 1000:.0f} mm thick) does not fit the gripper "
                       f"(opens {opening * 1000:.0f} mm)")
    turn = {"lever": c.lever_turn_rad, "knob": c.knob_turn_rad}.get(handle.type, 0.0)
    depress = c.push_bar_depress_m if handle.type == "push_bar" else 0.0
    d_pre = robot.pre_grasp_distance_m if c.pre_grasp_distance_m is None else c.pre_grasp_distance_m
    target = _target_angle(door, robot, c, _opens_wide(c, _is_push(door, handle)))
    # (grasp offset, handle turn held through the swing [rad])
    X_HE_options = [(robot.X_HE, 0.0), (robot.X_HE @ make_transform(rot_z(np.pi)), 0.0)]
    if handle.type == "pull_bar" and not _is_push(door, handle) and c.pull_bar_hook:
        # first a hook: the hand turned about the bar, its fingers closing across it near the
        # leaf's normal, one between bar and leaf, so the pull rests on a pad rather than on the
        # pads' friction (a 30 N pinch slips at 40-50 N; catches and closers ask more); 75° or 60°
        # (a quarter turn puts the gripper's body on the leaf; within 30° of the normal the pad
        # holds the pull against a friction coefficient above tan 30°)
        axis = _PIVOT_AXIS_H["pull_bar"]
        X_HE_options = [(make_transform(rotation_about_axis(axis, a)) @ X_HE, 0.0)
                        for a in np.deg2rad(HOOK_ANGLES_DEG) for X_HE, _ in X_HE_options] + X_HE_options
    if handle.type == "knob":
        # a grasp that the turn brings upright and that keeps the knob turned until the release:
        # the gripper's wide side (its fingers' stroke) then stands vertical, clear of the latch
        # jamb; first choice on a push door, where the hand follows the leaf into the doorway
        held = [(robot.X_HE @ make_transform(rot_z(turn + a)), turn) for a in (0.0, np.pi)]
        X_HE_options = held + X_HE_options if _is_push(door, handle) else X_HE_options + held
    groups = [X_HE_options] if c.square_grasps else []
    axis_H = _PIVOT_AXIS_H.get(handle.type)
    if axis_H is not None and c.grasp_yaw_options_rad:
        # last resort, once no placement works square: the hand yawed about the pivot axis, so its
        # body stands off towards the hinge or the room and clears the latch jamb and the wall
        groups.append([(make_transform(rotation_about_axis(rot_z(-hold) @ axis_H, a)) @ X_HE, hold)
                       for a in c.grasp_yaw_options_rad for X_HE, hold in X_HE_options[:2]])
    if not groups:
        raise _Refusal(f"no grasp to try: square grasps are off and a {handle.type} has no yawed ones")

    if c.pass_through and c.pass_body_push and _is_push(door, handle):
        # 0. the base pushes the closed leaf open (pass_through.plan_body_push), grasping from its stand
        for lane, stand in body_push_stands(p, base_start):
            for X_HE, _ in X_HE_options[:2]:
                try:
                    return _body_push_from(p, base_start, q0, X_HE, stand, lane, turn, depress, d_pre, target,
                                           timing, t0)
                except _Refusal:
                    pass
    # 1. where to stand and how to hold the handle: placements in order, each tried to the end
    candidates = [(b, g) for group in groups for b in c.base_offsets_m for g in group]
    order, strategy_first = list(range(len(candidates))), None
    if c.prefer_candidate is not None and 0 <= c.prefer_candidate[0] < len(candidates):
        first = c.prefer_candidate[0]
        order, strategy_first = [first] + [k for k in order if k != first], c.prefer_candidate[1]
    failure: _Refusal | None = None
    for k in order:
        (back, lateral), (X_HE, hold) = candidates[k]
        X_grasp = hand_pose_W(door, handle, X_HE, 0.0)
        X_place = X_grasp
        if abs(float(X_grasp[:3, 2] @ np.asarray(door.X_WD)[:3, 1])) < 0.5:
            # a grasp from the side (a hook along the leaf): the base stands as for the square one
            X_place = hand_pose_W(door, handle, robot.X_HE, 0.0)
        base_g = p.grasp_base(X_place, back, lateral)
        # seed: the ready posture with the wrist (last joint) already rolled to the grip
        X_M_grasp = invert(planar_to_transform(base_g)) @ X_grasp
        R_rel = p.X_ME_ready[:3, :3].T @ X_M_grasp[:3, :3]
        seed = robot.posture_q.copy()
        seed[-1] = _wrap(seed[-1] + float(np.arctan2(R_rel[1, 0], R_rel[0, 0])))
        p.seed_q = seed
        sol = p.reach(X_grasp, base_g, seed, allow_base=False)
        if sol is None and X_place is not X_grasp:  # from the side: by way of the square grasp's posture
            square = p.reach(X_place, base_g, seed, allow_base=False)
            for s_ in (0.5, 1.0) if square is not None else ():
                square = p.reach(interpolate_pose(X_place, X_grasp, s_), base_g, square[1], allow_base=False)
                if square is None:
                    break
            sol = square
        if sol is None:
            failure = failure or _Refusal("the handle is out of the arm's reach from every base placement")
            continue
        q_g = sol[1]
        hit = p.collide.first_collision(base_g, q_g, 0.0)
        if hit:
            if failure is None or failure.part is None:
                failure = _Refusal(f"grasp pose collides ({hit})", part=hit)
            continue
        try:
            result = _plan_from_grasp(p, base_start, q0, X_HE, base_g, q_g, turn, depress, d_pre, target,
                                      timing, t0, hold, strategy_first if k == order[0] else None)
            result["candidate"] = (k, result["candidate"])
            return result
        except _Refusal as r:
            if failure is None or (r.fraction or 0.0) >= (failure.fraction or 0.0):
                failure = r
    raise failure or _Refusal("no grasp pose found")


def _body_push_from(p: _Planner, base_start, q0, X_HE, stand, lane, turn, depress, d_pre, target, timing, t0):
    """The plan grasping from the body push's stand (Refusal when the arm cannot reach or collides)."""
    X_grasp = hand_pose_W(p.door, p.handle, X_HE, 0.0)
    robot = p.robot
    # the arm is folded here: of the IK's branches (seeded from the ready posture and the tuck),
    # the one whose joints keep furthest from their stops
    sols = [s for s in (p.reach(X_grasp, stand, q, allow_base=False) for q in (robot.posture_q, robot.tuck_q))
            if s is not None and not p.collide.first_collision(stand, s[1], 0.0)]
    if not sols:
        raise _Refusal("body push: no grasp from the stand")
    sol = max(sols, key=lambda s: float(np.min(np.minimum(s[1] - robot.q_lower, robot.q_upper - s[1]))))
    # the approach's footprint keeps its clearance and the tuck's reach from the leaf: drive to the
    # lane short of the stand, then on to it
    back = next((d for d in np.arange(0.05, 0.8, 0.05) if p.footprint.valid(lane_pose_W(
        p.door, lane, lane.goal_y_m + np.sign(lane.goal_y_m) * d))[0]), None)
    if back is None:
        raise _Refusal("body push: no room on the lane in front of the stand")
    via = lane_pose_W(p.door, lane, lane.goal_y_m + np.sign(lane.goal_y_m) * back)
    return _plan_from_grasp(p, base_start, q0, X_HE, stand, sol[1], turn, depress, d_pre, target, timing, t0,
                            body_lane=(lane, via))


def _plan_from_grasp(p: _Planner, base_start, q0, X_HE, base_g, q_g, turn, depress, d_pre, target, timing, t0,
                     hold: float = 0.0, strategy_first: int | None = None, body_lane=None):
    c, robot, door, handle = p.config, p.robot, p.door, p.handle
    # 2. pre-grasp configuration (arm only, base at the grasp placement)
    X_pre = hand_pose_W(door, handle, X_HE, 0.0, back_off_m=d_pre)
    sol = p.reach(X_pre, base_g, q_g, allow_base=False)
    if sol is None:
        raise _Refusal("the pre-grasp pose is out of reach")
    q_pre = sol[1]

    # 3. approach: arm to the driving posture, base drives to the grasp placement
    samples = p.tuck(base_start, q0)
    driven, how = p.drive(samples[-1], base_g if body_lane is None else body_lane[1])
    samples += driven
    timing["approach"] = (time.perf_counter() - t0) * 1e3

    # 4. pre-grasp, grasp
    try:
        samples += p.joint_move(samples[-1], q_pre, "pre_grasp", 0.0, 0.0)
    except _Refusal:
        if body_lane is None:
            raise
        # a folded arm's straight joint move may pass through itself: by the ready posture
        samples += p.joint_move(samples[-1], robot.posture_q, "pre_grasp", 0.0, 0.0)
        samples += p.joint_move(samples[-1], q_pre, "pre_grasp", 0.0, 0.0)
    if body_lane is not None:  # the last centimetres to the body push's stand, the arm held up at the pre-grasp
        samples += p.base_move(samples[-1], base_g, "pre_grasp")
    n = max(1, int(np.ceil(d_pre / c.cartesian_step_m)))
    poses = [(hand_pose_W(door, handle, X_HE, 0.0, back_off_m=d_pre * (1 - s)), 0.0, 0.0) for s in _line(n)]
    samples += p.cartesian(samples, poses, "grasp", allow_base=False)

    # 5. handle turn, unlatch
    n_turn = max(1, int(np.ceil(turn / c.turn_step_rad)))
    if turn:
        poses = [(hand_pose_W(door, handle, X_HE, 0.0, turn * s), 0.0, turn * s) for s in _line(n_turn)]
        samples += p.cartesian(samples, poses, "turn", allow_base=False)
    if depress:
        poses = [(hand_pose_W(door, handle, X_HE, 0.0, 0.0, depress * s), 0.0, 0.0) for s in _line(2)]
        samples += p.cartesian(samples, poses, "unlatch", allow_base=False)
    if body_lane is not None:  # 5b. the base pushes the closed leaf open, then drives through
        samples += plan_body_push(p, samples, body_lane[0], turn,
                                  lambda a: hand_pose_W(door, handle, X_HE, a, turn, depress), c.body_push_release_rad)
        return {"waypoints": _waypoints(samples, robot, c), "strategy": BODY_PUSH_STRATEGY, "pivots": False,
                "reason": f"opened and passed by the base pushing the leaf ({handle.type}, face {handle.face}, push; "
                          f"approach {how})", "angle": max(s.door for s in samples), "aim": None,
                # not one of the placements' search order: a replan searches afresh (body push first)
                "candidate": None}
    n = max(1, int(np.ceil(c.unlatch_angle_rad / c.swing_step_rad)))
    poses = [(hand_pose_W(door, handle, X_HE, c.unlatch_angle_rad * s, turn, depress), c.unlatch_angle_rad * s, turn)
             for s in _line(n)]
    samples += p.cartesian(samples, poses, "unlatch", allow_base=False)
    if turn and not hold:  # the bolt has cleared the strike: let the handle return, still held
        phi_u = c.unlatch_angle_rad
        poses = [(hand_pose_W(door, handle, X_HE, phi_u, turn * (1 - s), depress), phi_u, turn * (1 - s))
                 for s in _line(n_turn)]
        samples += p.cartesian(samples, poses, "unlatch", allow_base=False)
    timing["grasp_turn_unlatch"] = (time.perf_counter() - t0) * 1e3

    # 6. swing with the base: try the heading strategies
    phi0 = c.unlatch_angle_rad
    n = max(1, int(np.ceil((target - phi0) / c.swing_step_rad)))
    phis = phi0 + (target - phi0) * _line(n)
    enough = None
    if _is_push(door, handle) and c.push_overswing_rad > 0 and target < c.opening_angle_rad:
        # a pushed leaf lags the hand (a loose pinch, the closer): aim further where the arm can
        far = min(target + c.push_overswing_rad, c.opening_angle_rad)
        extra = phis[-1] + c.swing_step_rad * np.arange(1, int(np.ceil((far - target) / c.swing_step_rad)) + 1)
        enough, phis = len(phis), np.concatenate([phis, np.minimum(extra, far)])
    elif c.stop_when_passable and _opens_wide(c, _is_push(door, handle)):
        # the pass wants the leaf wide open; a swing that gets only as far as the gap lets the
        # base through still opens the door (and then does not pass)
        passable = _target_angle(door, robot, c)
        enough = max(1, int(np.sum(phis <= passable + 1e-9)))
    sign = 1.0 if door.swing == "ccw" else -1.0
    last = samples[-1]
    X_hand0 = robot.ee_pose(last.base, last.q)
    X_MW0 = invert(planar_to_transform(last.base))
    hand_in_M = X_MW0 @ X_hand0  # keep the hand's planar offset from the base
    failure: _Refusal | None = None
    swing = None
    strategy = ""
    is_push = _is_push(door, handle)
    pivot_axis_H = _PIVOT_AXIS_H.get(handle.type)
    pivots = c.push_pivot_options if (is_push and pivot_axis_H is not None) else (0.0,)

    def X_HE_at(phi: float, pivot: float) -> np.ndarray:
        """Grasp at leaf angle phi: on push doors the handle, released after unlatching, may pivot
        in a loose pinch (knob, lever: about the pads' axis; pull bar: about its own axis) so the
        hand keeps its heading in W and clears the latch jamb."""
        if not pivot:
            return X_HE
        a_D = np.asarray(handle.X_DH)[:3, :3] @ pivot_axis_H
        psi = -sign * float(a_D[2]) * pivot * (phi - phi0)
        psi = float(np.clip(psi, -c.max_pivot_rad, c.max_pivot_rad))
        # the same axis in the frame of the handle as held (a knob kept turned by ``hold``)
        axis = rot_z(-hold) @ pivot_axis_H
        return make_transform(rotation_about_axis(axis, psi)) @ X_HE

    # measured: on push doors with a pivoting grasp the whole-body solve wins most often, so it goes first
    if c.swing_whole_body is None:
        modes = (True, False) if pivots[0] else (False, True)
    else:
        modes = (bool(c.swing_whole_body),)
    strategies = [(k, pv, mode) for mode in modes for pv in pivots for k in c.yaw_follow_options]
    order = list(range(len(strategies)))
    if strategy_first is not None and 0 <= strategy_first < len(strategies):
        order = [strategy_first] + [i for i in order if i != strategy_first]
    pivot_used, strategy_index = 0.0, -1
    wide_open = c.stop_when_passable and _opens_wide(c, is_push)
    partial = None
    for strategy_index in order:
        kappa, pivot, body_first = strategies[strategy_index]
        poses, nominals = [], []
        for phi in phis:
            X_WE = hand_pose_W(door, handle, X_HE_at(phi, pivot), phi, hold, depress)
            yaw = last.base[2] + kappa * sign * (phi - phi0)
            R = rot_z(yaw)[:2, :2]
            xy = X_WE[:2, 3] - R @ hand_in_M[:2, 3]
            poses.append((X_WE, float(phi), hold))
            nominals.append(np.array([xy[0], xy[1], _wrap(yaw)]))
        try:
            found = p.cartesian(samples, poses, "swing", allow_base=True, base_nominals=nominals,
                                body_first=body_first, enough=enough)
        except _Refusal as r:
            if failure is None or (r.fraction or 0) >= (failure.fraction or 0):
                failure = r
            continue
        described = (found, strategy_index, pivot, f"swing with base heading following the leaf by kappa={kappa:g}" + (
            ", whole-body IK" if body_first else ", arm IK (base when needed)") + (
            f", handle pivoting in the hand ({pivot:g} of the leaf angle)" if pivot else ""))
        if wide_open and found[-1].door < phis[-1] - 1e-9:
            partial = partial or described  # short of wide open: kept, while another strategy may get there
            continue
        swing, strategy_index, pivot_used, strategy = described
        break
    if swing is None and partial is not None:
        swing, strategy_index, pivot_used, strategy = partial
    if swing is None:
        raise failure
    samples += swing
    aim, target = target, float(swing[-1].door)  # with an overswing the swing ends where the arm got
    timing["swing"] = (time.perf_counter() - t0) * 1e3

    # 7. release: the hand backs off along its approach axis; 8. retreat
    m = max(1, int(np.ceil(c.retreat_distance_m / c.cartesian_step_m)))
    X_HE_end = X_HE_at(target, pivot_used)
    # the fingers open first: a knob held turned springs back as the hand backs off
    poses = [(hand_pose_W(door, handle, X_HE_end, target, hold, depress, back_off_m=c.retreat_distance_m * s),
              target, hold)
             for s in _line(m)]
    passing, no_pass = [], PULL_DOOR_REASON if c.pass_through and not _is_push(door, handle) else ""
    if c.pass_through and c.pass_pull and not _is_push(door, handle):  # 6a. a pull door left open: round its edge and through
        try:
            passing, no_pass = plan_pull_pass(p, samples, poses, target), ""
        except _Refusal as r:
            no_pass = r.reason
    elif c.pass_through and c.pass_hold_open:  # 6b. hold the leaf while the base drives into the doorway, then through
        try:
            passing = plan_pass(p, samples, poses, target, _is_push(door, handle))
        except _Refusal as r:
            no_pass = r.reason
    pushed = False
    if not passing and c.pass_through and _is_push(door, handle):  # 6c. the base pushes the leaf on
        try:
            passing, pushed = plan_base_push(p, samples, poses, target, True), True
        except _Refusal as r:
            no_pass = f"{no_pass}; {r.reason}" if no_pass else r.reason
    if passing:
        samples += passing
    else:
        samples += p.cartesian(samples, poses, "release", allow_base=True)
        samples += p.joint_move(samples[-1], robot.tuck_q, "retreat", target, 0.0)

    waypoints = _waypoints(samples, robot, c)
    reason = (f"opened to {np.rad2deg(target):.0f}° ({handle.type}, face {handle.face}, "
              f"{'push' if _is_push(door, handle) else 'pull'}; approach {how})")
    if passing and not _is_push(door, handle):
        reason += f"; {PULL_PASS_STRATEGY}"
    elif pushed:
        reason += "; then through the doorway, the base pushing the leaf on" + (f" (no hold: {no_pass})" if no_pass else "")
    elif passing:
        reason += "; then through the doorway"
    elif no_pass:
        reason += f"; no pass through: {no_pass}"
    return {"waypoints": waypoints, "reason": reason, "angle": target, "aim": aim, "strategy": strategy,
            "pivots": bool(pivot_used), "candidate": strategy_index}
