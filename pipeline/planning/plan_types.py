"""The plan's types: the planner's settings (:class:`PlanConfig`, every numeric one with its
range in :mod:`pipeline.planning.plan_bounds`), a waypoint of T and the planner's answer
(:class:`PlanResult`, with its JSON form). :mod:`pipeline.planning.door_plan` builds them."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.planning.plan_bounds import check_plan_settings
from pipeline.planning.world import WorldConfig

__all__ = ["PlanConfig", "Waypoint", "PlanResult"]


@dataclass(frozen=True)
class PlanConfig:
    """Door-opening planner settings.

    opening_angle_rad: target leaf angle [rad]; stop_when_passable: stop earlier once the gap
    lets the base through (base width + 2 · passage_clearance_m [m]); lever_turn_rad,
    knob_turn_rad: handle rotation [rad]; unlatch_angle_rad: leaf angle opened by the arm alone
    [rad]; push_bar_depress_m: bar travel [m]; pre_grasp_distance_m: stand-off before the
    grasp [m] (None: the robot's); retreat_distance_m: hand back-off after release [m];
    swing_step_rad, turn_step_rad [rad], cartesian_step_m [m]: waypoint spacing;
    collision_step_rad [rad], collision_step_m [m]: densest spacing of collision checks between
    waypoints; collision_margin_m: clearance [m] the robot keeps from walls and the leaf at the
    checked configurations, so nothing between them can touch; base_clearance_m: 2D footprint margin to walls during the approach [m];
    yaw_follow_options: base heading fractions κ tried for the swing [1];
    base_offsets_m: (back, lateral) shifts [m] of the base's grasp placement tried in order;
    ik_tol_pos_m [m], ik_tol_rot_rad [rad]:
    waypoint accuracy; ik_damping: the DLS λ [m or rad] (steadies steps near singularities); max_joint_jump_rad: largest joint change between Cartesian waypoints
    (larger means the IK flipped branch) [rad]; max_step_halvings: a step that jumps more is halved
    up to this many times before it counts as a flip [1]; speed_fraction: share of each joint/base speed
    limit used [1]; accel_fraction: share of each acceleration limit used, with stops between
    phases (0: no acceleration pass, speed limits only) [1]; max_hand_speed_mps: hand speed cap while touching the door [m/s];
    min_segment_s: shortest segment [s]; approach_time_limit_s: OMPL budget [s];
    wall_avoidance_gain [1/s], wall_influence_m [m]: null-space push of the wrist, forearm and
    base away from walls closer than the influence distance (0 turns it off);
    swing_whole_body: solve the swing with whole-body IK directly (True), arm first and the base
    only where needed (False), or try both in that order (None);
    push_pivot_options: on push doors, fractions of the leaf angle by which a knob or lever
    (about the finger pads' axis) or a pull bar (about its own axis) may turn in the hand [1];
    max_pivot_rad: the largest such turn [rad]; push_overswing_rad: on push doors the swing goes
    on past the passable angle by up to this much where the arm can follow [rad] (a pushed leaf
    lags the hand);
    grasp_yaw_options_rad: grasps turned about that same axis by these angles [rad], tried
    after the square ones (the hand's body then stands off the latch jamb); square_grasps: try
    the square grasps (False: the yawed ones only, for a caller that has just found no square
    plan with the same settings); prefer_candidate: (placement-and-grasp, swing strategy) indices
    of an earlier plan's :attr:`PlanResult.candidate`, tried before the usual order (a replan for a
    door that moved a little keeps the grasp, stance and swing that worked);
    warm_start: seed each waypoint's IK with the previous solution (False: from the ready
    posture every time, the naive baseline);
    pass_through: after the swing, hold the leaf and drive through the doorway (hold_open, release,
    retreat, pass: :mod:`pipeline.planning.pass_through`; for pull doors :mod:`pipeline.planning.pull_pass`; the swing then goes to
    ``opening_angle_rad``); when no pass is found the plan opens the door as without it and its
    reason says why; pass_flank_gap_m: the base's side stands this far off the held leaf when
    the hand lets go [m]; pass_beyond_m: the pass ends this far past the wall and the leaf's sweep [m];
    pass_wall_depth_m: the wall's depth at the doorway [m]; pass_hold_open: on a push door first
    try to open to 90° and hold the leaf while the base enters (False, the default: first open as
    far as without a pass, block the leaf with the base, let go and push it on while driving
    through); the other way is tried when the first gives no pass; pass_body_push: on a push
    door first try to open it with the base (the hand keeps the handle turned while the base's
    front presses the closed leaf open and drives through; pass_through.plan_body_push), the
    hand's swing when that finds no plan; pass_pull: on a pull door open to ``opening_angle_rad``,
    let go and drive round the leaf's edge and through beside it, the leaf left standing
    (:mod:`pipeline.planning.pull_pass`; the executor stops first where a closer pulls it back); body_push_release_rad: there the hand lets go once the
    base has pushed the leaf this far (past any strike's hold, so the bolt stays out) [rad];
    pull_bar_hook: on a pull door's pull bar first try grasps turned 75° or 60° about the bar
    (door_plan.HOOK_ANGLES_DEG: the fingers closing near the leaf's normal, one behind the bar, a
    hook the pull cannot slide out of), then the pinch from the front;
    world: obstacle settings; seed: OMPL's random seed;
    time_limit_s: wall-clock budget of one plan [s] (None: none): past it the planner stops and
    refuses the whole plan with the reason (a replan's config carries it on).

    Every numeric setting has a range (pipeline.planning.plan_bounds; ValueError naming the field,
    its range and units, otherwise).
    """

    opening_angle_rad: float = float(np.deg2rad(90.0))
    stop_when_passable: bool = True
    passage_clearance_m: float = 0.05
    lever_turn_rad: float = float(np.deg2rad(40.0))
    knob_turn_rad: float = float(np.deg2rad(85.0))
    unlatch_angle_rad: float = float(np.deg2rad(4.0))
    push_bar_depress_m: float = 0.015
    pre_grasp_distance_m: float | None = None
    retreat_distance_m: float = 0.10
    swing_step_rad: float = float(np.deg2rad(3.0))
    turn_step_rad: float = float(np.deg2rad(10.0))
    cartesian_step_m: float = 0.02
    collision_step_rad: float = 0.05
    collision_step_m: float = 0.03
    collision_margin_m: float = 0.015
    base_clearance_m: float = 0.03
    yaw_follow_options: tuple[float, ...] = (1.0, 0.6, 0.3, 0.0)
    base_offsets_m: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 0.15), (0.0, -0.15), (0.1, 0.0),
                                                      (-0.08, 0.0))
    ik_tol_pos_m: float = 1e-4
    ik_tol_rot_rad: float = 1e-3
    ik_damping: float = 0.02
    max_joint_jump_rad: float = 0.6
    max_step_halvings: int = 3
    speed_fraction: float = 0.8
    accel_fraction: float = 0.8
    max_hand_speed_mps: float = 0.2
    min_segment_s: float = 0.02
    approach_time_limit_s: float = 0.5
    warm_start: bool = True
    push_pivot_options: tuple[float, ...] = (1.0, 0.0)
    max_pivot_rad: float = float(np.deg2rad(50.0))
    push_overswing_rad: float = float(np.deg2rad(8.0))
    grasp_yaw_options_rad: tuple[float, ...] = (float(np.deg2rad(30.0)), float(np.deg2rad(-30.0)))
    square_grasps: bool = True
    prefer_candidate: tuple[int, int] | None = None
    wall_avoidance_gain: float = 1.0
    wall_influence_m: float = 0.20
    swing_whole_body: bool | None = None
    pass_through: bool = False
    pass_hold_open: bool = False
    pass_flank_gap_m: float = 0.045
    pass_beyond_m: float = 0.15
    pass_wall_depth_m: float = 0.10
    pass_body_push: bool = True
    pass_pull: bool = True
    pull_bar_hook: bool = True
    body_push_release_rad: float = float(np.deg2rad(7.0))
    world: WorldConfig = field(default_factory=WorldConfig)
    seed: int = 0
    time_limit_s: float | None = None

    def __post_init__(self):
        check_plan_settings(self)


@dataclass(frozen=True)
class Waypoint:
    """One sample of T. t [s]; phase (PHASES); base_xytheta (3,) [m, m, rad]; M (4, 4) = X_WM;
    a (n_arm,) arm joints [rad]; X_WE (4, 4) the hand by forward kinematics; door_angle_rad and
    handle_angle_rad: the leaf's opening and the handle's turn the waypoint assumes [rad]."""

    t: float
    phase: str
    base_xytheta: np.ndarray
    M: np.ndarray
    a: np.ndarray
    X_WE: np.ndarray
    door_angle_rad: float = 0.0
    handle_angle_rad: float = 0.0

    def to_json(self) -> dict:
        return {"t": self.t, "phase": self.phase, "base_xytheta": np.asarray(self.base_xytheta).tolist(),
                "M": np.asarray(self.M).tolist(), "a": np.asarray(self.a).tolist(),
                "X_WE": np.asarray(self.X_WE).tolist(), "door_angle_rad": self.door_angle_rad,
                "handle_angle_rad": self.handle_angle_rad}


@dataclass(frozen=True)
class PlanResult:
    """ok: a plan was built; reason: why not (or a summary); waypoints: T; colliding_part: the
    pair that collided when refused for a collision ("link4 vs walls"); timing_ms: stage -> ms.
    face, handle_type: what was planned; opening_angle_rad: the final leaf angle [rad];
    aim_angle_rad: the opening the plan is for [rad] (None: opening_angle_rad; a push door's swing
    goes on past it, as margin, and an executor may let go once the leaf is there);
    cartesian_fraction: share of the Cartesian segment reached (1 for a returned plan; for a
    refusal, how far the failing segment got) [1]; strategy: how the base moved;
    grasp_pivots: during the swing the handle turns between the pads (push doors; an executor
    keeps the hand's heading about the hinge axis stiff and lets the handle turn); candidate: (placement-and-grasp, swing strategy) indices of the plan
    in the planner's search order (:attr:`PlanConfig.prefer_candidate`; None for a refusal)."""

    ok: bool
    reason: str
    waypoints: tuple[Waypoint, ...] = ()
    colliding_part: str | None = None
    timing_ms: dict = field(default_factory=dict)
    face: str | None = None
    handle_type: str | None = None
    opening_angle_rad: float = 0.0
    aim_angle_rad: float | None = None
    cartesian_fraction: float = 0.0
    strategy: str = ""
    grasp_pivots: bool = False
    candidate: tuple[int, int] | None = None

    @property
    def duration_s(self) -> float:
        return self.waypoints[-1].t if self.waypoints else 0.0

    @cached_property
    def base_pushes(self) -> bool:
        """Whether the base drives in the unlatch: its front then pushes the leaf open from closed
        (pass_through.plan_body_push), so from there on the leaf may touch it."""
        bases = [w.base_xytheta[:2] for w in self.waypoints if w.phase == "unlatch"]
        return len(bases) > 1 and float(np.linalg.norm(np.ptp(np.asarray(bases), axis=0))) > 0.05

    def to_json(self) -> dict:
        return {"ok": self.ok, "reason": self.reason, "colliding_part": self.colliding_part,
                "face": self.face, "handle_type": self.handle_type,
                "opening_angle_rad": self.opening_angle_rad, "aim_angle_rad": self.aim_angle_rad,
                "cartesian_fraction": self.cartesian_fraction,
                "strategy": self.strategy, "grasp_pivots": self.grasp_pivots, "duration_s": self.duration_s,
                "candidate": None if self.candidate is None else list(self.candidate),
                "n_waypoints": len(self.waypoints),
                "timing_ms": dict(self.timing_ms), "waypoints": [w.to_json() for w in self.waypoints]}

    @classmethod
    def from_json(cls, d: dict) -> "PlanResult":
        """The plan back from its :meth:`to_json` dict (ValueError naming a missing field)."""
        try:
            waypoints = tuple(
                Waypoint(t=float(w["t"]), phase=str(w["phase"]), base_xytheta=np.asarray(w["base_xytheta"], float),
                         M=np.asarray(w["M"], float), a=np.asarray(w["a"], float), X_WE=np.asarray(w["X_WE"], float),
                         door_angle_rad=float(w.get("door_angle_rad", 0.0)),
                         handle_angle_rad=float(w.get("handle_angle_rad", 0.0)))
                for w in d.get("waypoints", []))
            return cls(ok=bool(d["ok"]), reason=str(d.get("reason", "")), waypoints=waypoints,
                       colliding_part=d.get("colliding_part"), timing_ms=dict(d.get("timing_ms", {})),
                       face=d.get("face"), handle_type=d.get("handle_type"),
                       opening_angle_rad=float(d.get("opening_angle_rad", 0.0)),
                       aim_angle_rad=None if d.get("aim_angle_rad") is None else float(d["aim_angle_rad"]),
                       cartesian_fraction=float(d.get("cartesian_fraction", 0.0)), strategy=str(d.get("strategy", "")),
                       grasp_pivots=bool(d.get("grasp_pivots", False)),
                       candidate=None if d.get("candidate") is None else tuple(int(i) for i in d["candidate"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"plan: not a plan record ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------------------------------
# door and handle geometry
# ---------------------------------------------------------------------------------------------
