"""One door-opening trial in physics: a door (true spec, map, robot start), its dynamics and every
error source drawn from one seed; a plan from what the mode lets the robot know; execution in
closed loop; an honest outcome against the truth.

Modes (the same seed gives the same door, errors and dynamics in each, so modes are paired):
- ``perception``: plan on the a-priori map, look at the handle at the end of the approach,
  estimate it from rendered RGB-D frames, replan when it moved more than ξ (the paper's loop);
- ``prior``: plan on the a-priori map and execute it blind (the paper's "without perception");
- ``oracle``: plan on the true door (an upper bound on what perception can give).
``compliance=False`` executes stiffly (the ablation). ``map_errors`` says how wrong the map is:
none, bounded (its pose) or gross (a share of doors wrong in one way as well:
pipeline.execution.map_errors); the physics door is always the true one.

Success: the leaf reaches ``success_angle`` (the smaller of 80° and the angle whose gap lets the
base through with ``success_clearance_m`` each side) within the time limit, with no robot–wall
contact, no arm link on the door, no joint-limit or torque-limit stop and the hand force under
its limit until the hand lets go. What happens while letting go and retreating (a closer
bringing a push door back onto the arm, say) is reported as ``after_open`` beside the outcome.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.execution.errors import ErrorConfig, TrialErrors, sample_errors
from pipeline.execution.executor import ExecutionOutcome, Executor, ExecutorConfig
from pipeline.execution.localiser import Localiser, LocaliserConfig
from pipeline.execution.map_errors import (MAP_ERRORS, GrossMapError, GrossMapErrorConfig, apply_gross_error,
                                            draw_gross_error, gross_error_rng)
from pipeline.execution.mujoco_robot import MujocoRobot
from pipeline.execution.passage import classify_outcome, footprint_beyond_doorway, is_locked_report, start_side
from pipeline.execution.perceive import (PerceptionConfig, estimate_handle, look_configuration, render_capture,
                                         render_capture_mujoco)
from pipeline.execution.record import TrialRecord
from pipeline.execution.swing_replan import SwingReplan, probe_runs
from pipeline.execution.trial_frames import trial_frame
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.physics.dynamics import (DoorDynamics, DynamicsRanges, force_to_open_n, handle_release_force_n,
                                      nominal_door_dynamics, sample_door_dynamics)
from pipeline.physics.dressing import SCENES, DressingConfig, SceneDressing, draw_dressing, dressed_occupancy
from pipeline.physics.render import RENDERERS
from pipeline.physics.world import PhysicsConfig, build_world
from pipeline.planning.door_plan import PlanConfig, PlanResult, has_yawed_grasps, passable_angle_rad, plan_door_opening
from pipeline.planning.look_approach import is_approach_only, plan_look_approach
from pipeline.perception.plane.leaf_edge import capture_points_W, latch_edge_distance
from pipeline.planning.replan import corrected_door, door_on_estimate, replan_for_door, upright_handle_pose
from pipeline.planning.scenarios import COMBINATIONS, make_case
from pipeline.planning.world import CollisionChecker, PlanningWorld
from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.geometry.se3 import invert, make_transform, needs_replan
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel, load_default_robot, planar_to_transform
from pipeline.sim.scene import scene_for_door

__all__ = ["MODES", "TRIAL_COMBINATIONS", "TrialConfig", "TrialCase", "TrialResult", "OpeningVerdict", "judge_opening",
           "make_trial_case", "run_trial", "success_angle_rad", "trial_seed", "draw_scene", "draw_map_errors"]

MODES = ("perception", "prior", "oracle")
AFTER_OPEN_PHASES = ("hold_open", "release", "retreat", "pass")


@dataclass(frozen=True)
class TrialConfig:
    """mode: perception | prior | oracle; compliance: compliant contact (False: stiff ablation);
    success_max_rad [rad], success_clearance_m [m]: the success angle (module doc);
    record: keep the time series; errors, dynamics, physics, executor, localiser, perception,
    plan: the stages' settings (the planner keeps 3 cm from walls with the base, 1 cm with the
    arm: twice its default, for a robot that knows its pose only to a centimetre or two);
    plan_fallback_margin_m: when no plan keeps those margins, the planner is asked again with this
    one [m] (None: no second try); look_when_no_plan: in perception mode, when the map's door
    gives no plan, drive to a standoff in front of the handle, look, and plan on what was seen
    (False: the trial ends with the map's refusal); pass_through: after opening, hold the door and
    drive through it, success then meaning the footprint ended beyond the doorway
    (:mod:`pipeline.execution.passage`); map_errors: how wrong the map the robot plans from is,
    "none" (the true door), "bounded" (the pose errors of ``errors``) or "gross" (those and, on a
    share of doors, one gross error drawn from ``gross``: pipeline.execution.map_errors);
    swing_probe: when the executor finds the swing by touch and replans on it (auto: under
    map_errors "gross"; always; never: pipeline.execution.swing_replan; an ``executor`` with
    swing_probe=True probes whatever this says);
    wall_thickness_m: the wall's depth at the doorway, for
    that verdict and the pass's plan [m]; renderer: what draws perception's frames, "mujoco" (the physics world
    rasterised by MuJoCo: the robot in view, the door as it is) or "raycast" (the project's ray
    caster on a scene of the true door; pipeline.execution.perceive); scene: "dressed" (what real
    doors have around them, drawn per trial from ``dressing``: pipeline.physics.dressing) or
    "plain" (the door in its wall alone); seed: mixed into every draw (the trial's own seed comes
    from :func:`run_trial`)."""

    mode: str = "perception"
    compliance: bool = True
    success_max_rad: float = float(np.deg2rad(80.0))
    success_clearance_m: float = 0.02
    record: bool = False
    errors: ErrorConfig = field(default_factory=ErrorConfig)
    dynamics: DynamicsRanges = field(default_factory=DynamicsRanges)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    localiser: LocaliserConfig = field(default_factory=LocaliserConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    plan: PlanConfig = field(default_factory=lambda: PlanConfig(collision_margin_m=0.03))
    plan_fallback_margin_m: float | None = PlanConfig().collision_margin_m
    look_when_no_plan: bool = True
    pass_through: bool = False
    map_errors: str = "bounded"
    gross: GrossMapErrorConfig = field(default_factory=GrossMapErrorConfig)
    swing_probe: str = "auto"
    wall_thickness_m: float = 0.10
    renderer: str = "mujoco"
    scene: str = "dressed"
    dressing: DressingConfig = field(default_factory=DressingConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {MODES}, got {self.mode!r}")
        if self.scene not in SCENES:
            raise ValueError(f"scene: must be one of {SCENES}, got {self.scene!r}")
        if self.map_errors not in MAP_ERRORS:
            raise ValueError(f"map_errors: must be one of {MAP_ERRORS}, got {self.map_errors!r}")
        probe_runs(self.swing_probe, self.map_errors)  # (raises on a bad setting)
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer: must be one of {RENDERERS}, got {self.renderer!r}")


@dataclass(frozen=True)
class TrialCase:
    """The world of a trial: true door (one handle, on ``face``), map, robot start (3,), label."""

    door: DoorSpec
    occupancy: OccupancyMap
    face: str
    start_xytheta: np.ndarray
    label: str


@dataclass(frozen=True)
class TrialResult:
    """One trial's outcome (JSON line of ``doorkit trials``); see :meth:`to_json` for the fields."""

    index: int
    seed: int
    mode: str
    compliance: bool
    label: str
    handle_type: str
    push: bool
    success: bool
    cause: str
    after_open: str
    stopped_phase: str
    time_to_open_s: float | None
    plan_duration_s: float
    peak_force_n: float
    peak_force_after_open_n: float
    peak_force_phase: str
    max_leaf_angle_deg: float
    success_angle_deg: float
    sim_time_s: float
    wall_time_s: float
    retries: list
    replans: int
    prior_error_mm: float
    estimate_error_mm: float | None
    estimate_found: bool | None
    dynamics: dict
    errors: dict
    plan_time_to_open_s: float | None = None  # when the executed plans meant the leaf to reach the success angle
    cpu_time_s: float = 0.0
    refine_error_mm: float | None = None  # the close second look's error (perception), when it saw the handle
    # the door's mechanics: the profile, the force at the handle a person needs to swing the leaf
    # open and to free its latch [N] (None: locked), and the lock (docs/physics.md)
    mechanics: str = "gentle"
    force_to_open_n: float | None = None
    handle_release_force_n: float | None = None
    locked: bool = False
    # passing through (pipeline/execution/passage.py): whether the trial asked for it, the two
    # verdicts (None: not judged), the robot's own "locked" verdict and the outcome a user sees
    pass_through: bool = False
    opened: bool | None = None
    passed: bool | None = None
    reported_locked: bool = False
    outcome: str = ""
    # what stood and hung around the door (pipeline.physics.dressing): "plain", or its items joined
    # by commas ("" in older lines)
    scene: str = ""
    # the map entry's gross error (pipeline.execution.map_errors): e.g. "handle_height +0.10 m",
    # "none" (only the bounded pose error, or none with --map-errors none), "" in older lines
    map_error: str = ""
    # the swing found by touch (pipeline.execution.phases.probe): "push", "pull", "neither" ("": no
    # probe), whether it was the true swing (None: no probe or neither), the probe's peak hand force
    # [N] and its readings [[direction, hand moved mm, peak force against the motion N, gave], ...]
    swing_by_touch: str = ""
    swing_by_touch_right: bool | None = None
    probe_peak_force_n: float = 0.0
    probe_readings: list = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / max(self.wall_time_s, 1e-9)

    def to_json(self) -> dict:
        d = dict(self.__dict__)
        d["real_time_factor"] = self.real_time_factor
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TrialResult":
        optional = {"plan_time_to_open_s", "cpu_time_s", "refine_error_mm", "mechanics", "force_to_open_n",
                    "handle_release_force_n", "locked", "pass_through", "opened", "passed",
                    "reported_locked", "outcome", "scene", "map_error", "swing_by_touch",
                    "swing_by_touch_right", "probe_peak_force_n", "probe_readings"}  # absent from older lines
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d or k not in optional})


def trial_seed(base_seed: int, index: int) -> int:
    """Seed of trial ``index`` of a sweep from ``base_seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(base_seed), 77, int(index)]).generate_state(1, dtype=np.uint32)[0])


def _is_push_combination(swing: str, face: str) -> bool:
    return (face == "+y") != (swing == "ccw")


# swing × face × handle type, except push bars on the pull face: exit devices are fitted to the
# side a door opens away from (a pull on a depressed bar only lets the bar back out)
TRIAL_COMBINATIONS = tuple(c for c in COMBINATIONS if not (c[2] == "push_bar" and not _is_push_combination(c[0], c[1])))


def make_trial_case(index: int, seed: int) -> TrialCase:
    """Door ``index``: the planner benchmark's randomised case (every combination of
    TRIAL_COMBINATIONS in turn, a door in a wall, a room, sometimes a cabinet in the way), drawn
    from ``seed``."""
    case = make_case(seed, TRIAL_COMBINATIONS[index % len(TRIAL_COMBINATIONS)])
    return TrialCase(door=case.door, occupancy=case.occupancy, face=case.face,
                     start_xytheta=case.base_start_xytheta, label=case.label)


def success_angle_rad(door: DoorSpec, robot: RobotModel, config: TrialConfig) -> float:
    passable = passable_angle_rad(door, robot.base.footprint_m[1] + 2.0 * config.success_clearance_m)
    return float(min(config.success_max_rad, passable if passable is not None else config.success_max_rad))


@dataclass(frozen=True)
class OpeningVerdict:
    """success: the leaf reached the success angle and nothing stopped the opening; cause: why
    not ("" on success); after_open: a stop while letting go or retreating, reported beside the
    outcome; time_to_open_s: when the leaf first reached the angle [s] (None: never)."""

    success: bool
    cause: str
    after_open: str
    time_to_open_s: float | None


def judge_opening(leaf_angle_rad: np.ndarray, t_s: np.ndarray, success_angle: float, stop_cause: str,
                  stopped_phase: str) -> OpeningVerdict:
    """The trial's verdict from the experimenter's leaf angles (n,) [rad] at times (n,) [s], the
    success angle [rad] and the executor's stop (cause, phase; "" when it ran to the end): a
    success when some angle is >= the success angle and no stop came before the hand let go."""
    leaf = np.asarray(leaf_angle_rad, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if leaf.shape != t.shape:
        raise ValueError(f"leaf_angle_rad, t_s: expected the same shape, got {leaf.shape} and {t.shape}")
    reached = np.flatnonzero(leaf >= success_angle)
    time_to_open = float(t[reached[0]]) if reached.size else None
    # the opening is judged up to the moment the hand lets go; a stop while letting go or
    # retreating (a closer swinging a push door back onto the arm, a wall brushed on the way
    # back) is reported beside it, not hidden in it
    # (the robot's "locked", wherever it came, ends the opening: a base that leant on a leaf from
    # closed and was held back in the pass says it)
    after_open = stop_cause if stopped_phase in AFTER_OPEN_PHASES and not is_locked_report(stop_cause) else ""
    stopped_opening = bool(stop_cause) and not after_open
    success = time_to_open is not None and not stopped_opening
    cause = "" if success or after_open else stop_cause
    if not success and not cause:  # the opening ran its course (or was over) short of the angle
        cause = f"the leaf reached only {np.rad2deg(leaf.max() if leaf.size else 0.0):.0f}°"
    return OpeningVerdict(bool(success), cause, after_open, time_to_open)


def _plan_configs(config: TrialConfig) -> list[PlanConfig]:
    """The planner settings tried in order: the trial's wide wall margins with square grasps, the
    planner's own margins (a tighter plan beats none), then the yawed grasps (a hand held askew
    is the last resort) at those margins. The last repeats none of the square grasps, which the
    one before it has just tried with the same margins (the planner is deterministic)."""
    square = replace(config.plan, grasp_yaw_options_rad=())
    out = [square]
    margin = config.plan.collision_margin_m
    if config.plan_fallback_margin_m is not None and config.plan_fallback_margin_m < margin:
        margin = config.plan_fallback_margin_m
        out.append(replace(square, collision_margin_m=margin))
    if config.plan.grasp_yaw_options_rad:
        out.append(replace(config.plan, collision_margin_m=margin, square_grasps=False))
    return out


class _PlanSearch:
    """:func:`_plan_configs`' settings in turn, remembering which settings and which candidate
    (:attr:`PlanResult.candidate`) gave the plan in force: a replan for the door moved onto a new
    estimate tries those first (it is nearly the same door), then the rest in the usual order."""

    def __init__(self, config: TrialConfig):
        self.configs = _plan_configs(config)
        self.last: tuple[int, tuple[int, int]] | None = None

    def order(self, door: DoorSpec | None = None, face: str | None = None) -> list[tuple[int, PlanConfig]]:
        """(index, settings) in the order to try; with the door and face, settings that can add
        nothing for its handle (yawed grasps only, for a push bar) are left out."""
        handle = door.handle_on(face) if door is not None and face is not None else None
        out = [(k, c) for k, c in enumerate(self.configs)
               if handle is None or c.square_grasps or has_yawed_grasps(handle.type)]
        if self.last is None:
            return out
        k, candidate = self.last
        return [(k, replace(self.configs[k], prefer_candidate=candidate))] + [(j, c) for j, c in out if j != k]

    def note(self, k: int, plan: PlanResult) -> PlanResult:
        if plan.ok and plan.candidate is not None:  # (a body-push plan names none: door_plan._body_push_from)
            self.last = (k, plan.candidate)
        return plan

    def first_plan(self, door: DoorSpec, face: str, robot: RobotModel, occupancy: OccupancyMap,
                   base_xytheta: np.ndarray, q: np.ndarray) -> PlanResult:
        """The first plan found (else the refusal that got furthest along its path, the later
        one on a tie)."""
        refusal = None
        for k, plan_config in self.order(door, face):
            plan = plan_door_opening(door, face, robot, occupancy, base_xytheta, q, plan_config)
            if plan.ok:
                return self.note(k, plan)
            if refusal is None or plan.cartesian_fraction >= refusal.cartesian_fraction:
                refusal = plan
        return refusal

    def replan_door(self, plan: PlanResult, t_now: float, door: DoorSpec, *, face: str, **kwargs) -> PlanResult:
        """:func:`replan_for_door` under the settings in turn: the first plan found or the last
        refusal."""
        new = None
        for k, plan_config in self.order(door, face):
            new = replan_for_door(plan, t_now, door, face=face, config=plan_config, **kwargs)
            if new.ok:
                return self.note(k, new)
        return new


def _is_push(door: DoorSpec, face: str) -> bool:
    return _is_push_combination(door.swing, face)


class _Perception:
    """The look–detect–replan step, handed to the executor."""

    def __init__(self, case: TrialCase, prior: DoorSpec, errors: TrialErrors, robot: RobotModel, config: TrialConfig,
                 detector, rng: np.random.Generator, search: _PlanSearch, map_refusal: str = "",
                 face: str | None = None):
        self.case, self.prior, self.errors, self.robot, self.config = case, prior, errors, robot, config
        self.face = face or case.face  # the robot's side as the planned door labels it (a map's hinge may be wrong)
        self.search = search
        self.detector, self.rng = detector, rng
        self.map_refusal = map_refusal  # why the map's door gave no plan (the robot came only to look)
        self.scene = scene_for_door(case.door, case.face, rng, config.perception.sim, wall_thickness_m=0.10)
        self.world = None  # the simulation, set by run_trial: the camera renders from its truth
        self.estimate = None
        self.capture = None  # the last look's frames, for what else they show of the leaf

    def _look(self, ex: Executor, door: DoorSpec, stage: str, wide: bool = False):
        """Capture from where the camera is now, estimate against ``door``, log the entry
        (``wide``: no new capture, the last one searched with the map's handle
        ``wide_prior_uncertainty_m`` uncertain)."""
        c = self.config.perception
        X_WC_true = self.world.camera_pose() @ self.errors.camera_error
        if wide:
            capture = self.capture
            c = replace(c, detect=replace(c.detect, prior_uncertainty_m=c.wide_prior_uncertainty_m))
        elif self.config.renderer == "mujoco":
            capture = render_capture_mujoco(self.world, self.scene, X_WC_true, ex.believed_camera(), c, self.rng,
                                            ex.time_s)
        else:
            capture = render_capture(self.scene, X_WC_true, ex.believed_camera(), c, self.rng, ex.time_s)
        est = estimate_handle(capture, door, self.detector, c)
        self.capture = capture
        ex.hold(c.latency_s, "observe")
        truth = self.case.door.X_WD @ self.case.door.handle_on(self.case.face).X_DH
        # the robot works in the frame it believes it is in: the estimate's error that matters is
        # against the true handle seen from the robot (W moved by the localisation error)
        X_belief_true = planar_to_transform(ex.base_est) @ invert(planar_to_transform(self.world.base_xytheta()))
        p_true_believed = (X_belief_true @ truth)[:3, 3]
        entry = {"t": ex.time_s, "stage": stage, "found": bool(est.found), "reason": est.reason,
                 "X_WH": None if est.X_WH is None else np.asarray(est.X_WH).tolist(),
                 "sigma_p_m": est.sigma_p_m, "error_mm": None, "error_in_W_mm": None,
                 "camera_distance_m": float(np.linalg.norm(X_WC_true[:3, 3] - truth[:3, 3])),
                 "localisation_error_mm": float(np.linalg.norm(p_true_believed - truth[:3, 3]) * 1e3)}
        if est.found:
            entry["error_mm"] = float(np.linalg.norm(np.asarray(est.p_WH) - p_true_believed) * 1e3)
            entry["error_in_W_mm"] = float(np.linalg.norm(np.asarray(est.p_WH) - truth[:3, 3]) * 1e3)
        ex.record.estimates.append(entry)
        if self.config.record:  # what the robot saw, for the replay (a few kB a look)
            ex.record.frames.append(trial_frame(capture, est, stage=stage, X_WC_true=X_WC_true, X_WH_true=truth,
                                                X_WH_true_believed=X_belief_true @ truth))
        return est

    def refine(self, ex: Executor) -> np.ndarray | None:
        """The close second look at the pre-grasp: a translation (4, 4) in W, or None."""
        c, robot = self.config.perception, self.robot
        sample = ex.ref.sample(ex.tau)
        X_pre = robot.ee_pose(sample.base_xytheta, sample.q)
        X_back = X_pre @ make_transform(None, [0.0, 0.0, -c.refine_backoff_m])
        res = solve_ik(robot, X_back, ex.base_est, ex.q_cmd, IKConfig(max_iters=80, tol_pos_m=1e-4, tol_rot_rad=1e-3,
                                                                      damping=0.01), q_posture=sample.q)
        lo, hi = robot.q_lower + c.joint_margin_rad, robot.q_upper - c.joint_margin_rad
        if not res.success or np.any(res.q < lo) or np.any(res.q > hi):
            ex.record.event(ex.time_s, "refine: no pose to look from; grasping on the first estimate")
            return None
        ex.joint_move(res.q, "observe")
        ex.hold(c.settle_s, "observe")
        door = ex.planned_door
        est = self._look(ex, door, "refine")
        if not est.found:
            ex.record.event(ex.time_s, f"refine: handle not found ({est.reason}); grasping on the first estimate")
            return None
        X_WH_planned = door.X_WD @ door.handle_on(self.face).X_DH
        delta = np.asarray(est.p_WH) - X_WH_planned[:3, 3]
        confirmed = False
        if np.linalg.norm(delta) > c.refine_max_correction_m:
            # the close look disagrees with the far one by more than either should err: a second
            # capture from here decides (the close one is the better measurement when it repeats)
            again = self._look(ex, door, "refine")
            gap = np.linalg.norm(np.asarray(again.p_WH) - np.asarray(est.p_WH)) if again.found else np.inf
            if gap > c.refine_agreement_m:
                ex.record.event(ex.time_s, f"refine: correction of {np.linalg.norm(delta) * 1e3:.0f} mm refused "
                                                 "(larger than the bound, not repeated by a second look); "
                                                 "grasping on the first estimate")
                return None
            p_seen = 0.5 * (np.asarray(est.p_WH) + np.asarray(again.p_WH))
            delta, confirmed = p_seen - X_WH_planned[:3, 3], True
            ex.record.event(ex.time_s, f"refine: two close looks agree within {gap * 1e3:.1f} mm, "
                                             f"{np.linalg.norm(delta) * 1e3:.0f} mm off the first estimate")
        if np.linalg.norm(delta) > c.xi_m:
            # far enough to matter for the clearances the plan was checked with: plan again
            X_WH_new = make_transform(X_WH_planned[:3, :3], X_WH_planned[:3, 3] + delta)  # orientation: the wide look
            # the door moved with the handle; when two close looks overrule the first look, its
            # face as that look measured it goes with it, and the face is taken from the close
            # looks (their latch edge is not: from 15-25 cm the bare strips beside the handle are
            # at the frame's border)
            seen = (self._door_seen(ex, door, X_WH_new, again, latch_edge=False) if confirmed
                    else corrected_door(door, X_WH_planned, X_WH_new))
            new = self.search.replan_door(ex.plan, ex.tau, seen, robot=robot, occupancy=self.case.occupancy,
                                          face=self.face, base_now=ex.base_est, q_now=ex.read_q())
            if new.ok:
                ex.replace_plan(new, seen)
                ex.record.event(ex.time_s, f"refine: the handle is {np.linalg.norm(delta) * 1e3:.1f} mm off "
                                                 f"the plan; replanned ({new.duration_s:.1f} s)")
                return None
        if confirmed:
            ex.record.event(ex.time_s, "refine: no plan on the close looks; grasping on the first estimate")
            return None
        ex.record.event(ex.time_s, f"refine: grasp moved by {np.linalg.norm(delta) * 1e3:.1f} mm")
        return make_transform(None, delta)

    def __call__(self, ex: Executor) -> None:
        c, robot = self.config.perception, self.robot
        door = ex.planned_door
        X_WH_planned = door.X_WD @ door.handle_on(self.face).X_DH
        came_to_look = is_approach_only(ex.plan)
        checker = CollisionChecker(robot, PlanningWorld(door, self.case.occupancy, ex.base_est[:2]),
                                   margin_m=0.01)
        look = look_configuration(robot, X_WH_planned, ex.base_est, ex.read_q(), checker, c)
        if look is None:
            if came_to_look:
                ex.abort(f"no plan: {self.map_refusal}; and no look pose from the standoff", "plan")
            ex.record.event(ex.time_s, "perception: no reachable, collision-free look pose; prior plan kept")
            return
        ex.joint_move(look[0], "observe")
        ex.hold(c.settle_s, "observe")
        est = self.estimate = self._on_leaf(ex, door, self._look(ex, self.prior, "look"))
        if not est.found and c.wide_prior_uncertainty_m > c.detect.prior_uncertainty_m:
            # nothing where the map has the handle: a map grossly off (its height, say) is searched
            # around, on the same frames
            wide = self._on_leaf(ex, door, self._look(ex, self.prior, "look", wide=True))
            ex.record.event(ex.time_s, f"perception: no handle in the map's box ({est.reason}); "
                                       f"searched {c.wide_prior_uncertainty_m * 1e2:.0f} cm around it: "
                                       + ("found" if wide.found else f"none ({wide.reason})"))
            est = self.estimate = wide if wide.found else est
        if not est.found:
            if came_to_look:
                ex.abort(f"no plan: {self.map_refusal}; and the handle was not seen ({est.reason})", "plan")
            ex.record.event(ex.time_s, f"perception: handle not found ({est.reason}); prior plan kept")
            return
        try:  # the door through the seen handle, plumb (see upright_handle_pose)
            X_WH_seen = upright_handle_pose(door, self.face, est.p_WH, est.n_W)
        except ValueError:
            X_WH_seen = np.asarray(est.X_WH, dtype=float)
        seen = self._door_seen(ex, door, X_WH_seen, est)
        if came_to_look:
            self._plan_on_estimate(ex, seen)
            return
        if not (needs_replan(X_WH_planned, X_WH_seen, c.xi_m) or needs_replan(door.X_WD, seen.X_WD, c.xi_m)):
            ex.record.event(ex.time_s, "perception: estimate within ξ of the plan; no replan")
            return
        new = self.search.replan_door(ex.plan, ex.tau, seen, robot=robot, occupancy=self.case.occupancy,
                                      face=self.face, base_now=ex.base_est, q_now=ex.read_q())
        if not new.ok:
            ex.record.event(ex.time_s, f"perception: replan refused ({new.reason}); prior plan kept")
        else:
            ex.replace_plan(new, seen)
            ex.record.event(ex.time_s, f"perception: replanned ({new.duration_s:.1f} s)")

    def _on_leaf(self, ex: Executor, door: DoorSpec, est):
        """``est``, or a not-found one when what it found lies more than ``off_leaf_tolerance_m``
        beyond ``door``'s leaf along it (a jamb, or the casing by the hinge of a door the map has
        the wrong way round, is not the handle); the record's entry says why. The leaf is taken
        to reach at least the map's handle and its box (a map's leaf may be too narrow for it)."""
        if not est.found:
            return est
        c = self.config.perception
        p_D = invert(door.X_WD) @ np.append(np.asarray(est.p_WH, dtype=float), 1.0)
        x_map = float(door.handle_on(self.face).X_DH[0, 3])
        lo, hi = min(0.0, x_map - c.detect.prior_uncertainty_m), max(door.width, x_map + c.detect.prior_uncertainty_m)
        off = max(lo - p_D[0], p_D[0] - hi, 0.0)
        if off <= c.off_leaf_tolerance_m:
            return est
        reason = f"no handle: what was found lies {off * 1e3:.0f} mm beyond the map's leaf"
        ex.record.estimates[-1]["refused"] = reason
        return replace(est, found=False, reason=reason)

    def _door_seen(self, ex: Executor, door: DoorSpec, X_WH_seen: np.ndarray, est,
                   latch_edge: bool = True) -> DoorSpec:
        """The door through the seen handle with the leaf's face and (``latch_edge``) its latch
        edge as measured in the last capture (:func:`door_on_estimate`); the offsets ``door``
        has where they were not."""
        c, handle = self.config.perception, door.handle_on(self.face)
        if not c.leaf_from_depth:
            return corrected_door(door, door.X_WD @ handle.X_DH, X_WH_seen)
        edge = None
        if latch_edge:
            X_WD = X_WH_seen @ invert(handle.X_DH)
            mapped = door.width - handle.X_DH[0, 3]  # the grasp point to latch edge as believed [m]
            edge_config = replace(c.leaf_edge, search_m=max(c.leaf_edge.search_m, mapped + 0.08))
            clear = (handle.radius or 0.0) + 0.01 if handle.type == "pull_bar" else 0.0
            edge = latch_edge_distance(capture_points_W(self.capture, est.frame_index, edge_config.stride_px),
                                       est.plane_W, X_WH_seen[:3, 3], X_WD[:3, 0], edge_config, clear)
        found = edge is not None and edge.found
        seen, note = door_on_estimate(door, self.face, X_WH_seen, est.plane_W,
                                      edge.distance_m if found else None, c.max_leaf_correction_m,
                                      c.max_width_correction_m)
        ex.record.event(ex.time_s, "perception: " + (note or "the handle's offset on the leaf kept")
                        + ("" if edge is None or found else f" (latch edge not measured: {edge.reason})"))
        return seen

    def _plan_on_estimate(self, ex: Executor, seen: DoorSpec) -> None:
        """The whole opening planned on the door as seen, from where the robot stands (it came
        only to look), whatever ξ says; the run stops when none is found."""
        new = self.search.first_plan(seen, self.face, self.robot, self.case.occupancy, ex.base_est, ex.read_q())
        if not new.ok:
            ex.abort(f"no plan: {self.map_refusal}; after looking: {new.reason}", "plan")
        ex.replace_plan(new, seen)
        ex.record.event(ex.time_s, f"perception: planned on the estimate after looking ({new.duration_s:.1f} s)")


def run_trial(index: int, seed: int, config: TrialConfig = TrialConfig(), detector=None,
              robot: RobotModel | None = None, case: TrialCase | None = None,
              dynamics: DoorDynamics | None = None, plan: PlanResult | None = None,
              telemetry=None, planned_door: DoorSpec | None = None) -> tuple[TrialResult, TrialRecord | None]:
    """Run trial ``index`` from ``seed`` (or the given ``case`` / ``dynamics``); returns the
    result and, with ``config.record``, the time series.

    ``plan``: execute this plan (built for the mode's door from the case's start) instead of
    planning one; ``telemetry(phase, sample)``: called with every recorded sample as it happens;
    ``planned_door``: the door the robot believes in, instead of the mode's (a hinge deliberately
    off, say).
    """
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    robot = robot or load_default_robot()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(config.seed)]))
    case = case or make_trial_case(index, seed)
    handle = case.door.handle_on(case.face)
    if handle is None:
        raise ValueError(f"case: the door has no handle on face {case.face!r}")
    dyn_rng, err_rng, sim_rng = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, 3))
    dynamics = dynamics or (sample_door_dynamics(dyn_rng, case.door, handle.type, config.dynamics)
                            if config.errors.door_dynamics else nominal_door_dynamics(case.door, handle.type))
    errors, gross, map_face = draw_map_errors(err_rng, case, robot, config, seed)
    # the scene around the door, from a stream of its own: plain and dressed trials of a seed share all else
    dressing = draw_scene(case, dynamics, robot, config, seed)
    walls = case.occupancy  # the world's walls; the robot's map also shows the dressing's furniture
    case = replace(case, occupancy=dressed_occupancy(case.occupancy, case.door, dressing)) if dressing else case
    known = planned_door or (case.door if config.mode == "oracle" else errors.prior)
    face = map_face if known is errors.prior else case.face  # the robot's side in the door it plans on
    plan_cfg = replace(config.plan, seed=int(seed % (2**31)), pass_through=config.pass_through or config.plan.pass_through,
                       pass_wall_depth_m=config.wall_thickness_m)  # one wall for the plan and the referee
    config = replace(config, plan=plan_cfg)
    search = _PlanSearch(config)
    if plan is None:
        plan = search.first_plan(known, face, robot, case.occupancy, errors.start_guess_xytheta, robot.tuck_q)
    elif plan.ok and plan.face != face:
        raise ValueError(f"plan: made for face {plan.face!r}, the case opens face {face!r}")
    map_refusal = ""
    if not plan.ok and config.mode == "perception" and config.look_when_no_plan:
        # the map's door gives no plan: go and look, then plan on what was seen
        look_plan = plan_look_approach(known, face, robot, case.occupancy, errors.start_guess_xytheta,
                                       robot.tuck_q, config.plan)
        if look_plan.ok:
            map_refusal, plan = plan.reason, look_plan
    target = success_angle_rad(case.door, robot, config)
    base_info = dict(index=index, seed=int(seed), mode=config.mode, compliance=config.compliance, label=case.label,
                     handle_type=handle.type, push=_is_push(case.door, case.face),
                     success_angle_deg=float(np.rad2deg(target)), prior_error_mm=errors.prior_error_m * 1e3,
                     dynamics=dynamics.to_json(), errors=errors.to_json(), mechanics=config.dynamics.profile,
                     force_to_open_n=_finite_or_none(force_to_open_n(dynamics, handle)),
                     handle_release_force_n=_finite_or_none(handle_release_force_n(dynamics, handle)),
                     locked=bool(dynamics.locked), scene=dressing.label if dressing is not None else "plain",
                     map_error="none" if config.map_errors != "gross" else gross.text)
    if not plan.ok:
        result = TrialResult(**base_info, success=False, cause=f"no plan: {plan.reason}", after_open="",
                             pass_through=config.pass_through, opened=False,
                             passed=False if config.pass_through else None, outcome="not_opened",
                             stopped_phase="plan",
                             time_to_open_s=None, plan_duration_s=0.0, cpu_time_s=time.process_time() - t_cpu,
                             peak_force_n=0.0,
                             peak_force_after_open_n=0.0, peak_force_phase="",
                             max_leaf_angle_deg=0.0,
                             sim_time_s=0.0, wall_time_s=time.perf_counter() - t_wall, retries=[], replans=0,
                             estimate_error_mm=None, estimate_found=None)
        return result, None

    world = build_world(robot, case.door, dynamics, walls, case.start_xytheta[:2],
                        replace(config.physics, seed=int(seed % (2**31))), face=case.face, dressing=dressing)
    world.reset(case.start_xytheta, robot.tuck_q + errors.joint_offsets_rad)
    loc_cfg = replace(config.localiser, seed=int(seed % (2**31)), odometry_radius_error=errors.odometry_radius_error)
    localiser = Localiser(case.occupancy, mecanum_config_from_base(robot.base), errors.start_guess_xytheta, loc_cfg)
    probe = config.executor.swing_probe or probe_runs(config.swing_probe, config.map_errors, config.mode)
    ex_cfg = replace(config.executor, compliance=config.compliance, swing_probe=probe)
    robot_io = MujocoRobot(world, robot, localiser, errors.joint_offsets_rad, ex_cfg.dt_s,
                           ex_cfg.feedforward_filter_s, seed=int(seed % (2**31)))
    # the executor drives the robot through robot_io alone; the truth probe only fills the record
    executor = Executor(robot_io, robot, plan, known, ex_cfg, seed=int(seed % (2**31)), telemetry=telemetry,
                        truth=robot_io.truth)
    perception = None
    if config.mode == "perception":
        perception = _Perception(case, known, errors, robot, config, detector, sim_rng, search, map_refusal, face)
        perception.world = world
    refine = perception.refine if perception is not None and config.perception.refine else None
    outcome = executor.run(perception, refine, SwingReplan(search, robot, case.occupancy))
    record = executor.record.build()
    passage = dict(case=case, robot=robot, config=config)
    result = _result(base_info, outcome, record, target, perception, time.perf_counter() - t_wall,
                     time.process_time() - t_cpu, passage)
    if not config.record:
        return result, None
    record.meta = {"result": result.to_json(), "door": _door_json(case.door), "face": case.face,
                   "plan": outcome.plan.to_json(), "first_plan": plan.to_json() if outcome.replans else None,
                   "dynamics": dynamics.to_json(), "occupancy_resolution_m": case.occupancy.resolution_m}
    return result, record


def draw_map_errors(rng: np.random.Generator, case: TrialCase, robot: RobotModel, config: TrialConfig,
                seed: int) -> tuple[TrialErrors, GrossMapError, str]:
    """Every error source of the trial (:func:`sample_errors`, from ``rng``) with the map's
    pose error as ``config.map_errors`` says, and the gross map error from a stream of its own
    (so a bounded and a gross trial of a seed share every other draw): the errors with the map's
    door, the gross error and the robot's face in the map's door."""
    err_config = replace(config.errors, seed=seed)
    if config.map_errors == "none":  # an exact map: the prior's draw is still taken, the others stay
        err_config = replace(err_config, prior=False)
    errors = sample_errors(rng, case.door, case.face, case.start_xytheta, robot, err_config)
    if config.map_errors != "gross":
        return errors, GrossMapError(), case.face
    gross = draw_gross_error(gross_error_rng(seed, config.seed, config.gross), case.door, case.face, config.gross)
    prior, face = apply_gross_error(errors.prior, case.face, gross)
    p_true = (case.door.X_WD @ case.door.handle_on(case.face).X_DH)[:3, 3]
    p_prior = (prior.X_WD @ prior.handle_on(face).X_DH)[:3, 3]
    return replace(errors, prior=prior, prior_error_m=float(np.linalg.norm(p_prior - p_true))), gross, face


def draw_scene(case: TrialCase, dynamics: DoorDynamics, robot: RobotModel, config: TrialConfig,
               seed: int) -> SceneDressing | None:
    """The trial's scene dressing (None for a plain scene), drawn from its own stream of ``seed``."""
    if config.scene == "plain":
        return None
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(config.seed), int(config.dressing.seed), 0x5CE7E]))
    radius = 0.5 * float(np.hypot(*robot.base.footprint_m))
    dressing_config = replace(config.dressing, wall_thickness_m=config.wall_thickness_m,
                              wall_height_m=config.physics.door.wall_height_m)
    return draw_dressing(case.door, case.occupancy, dynamics.open_stop_rad, rng, dressing_config,
                         start_xy=case.start_xytheta[:2], robot_radius_m=radius)


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _door_json(door: DoorSpec) -> dict:
    from pipeline.io.door_spec import door_spec_to_dict

    return door_spec_to_dict(door)


def _no_pass_reason(plan: PlanResult) -> str:
    """Why a plan that ran to its end left the robot short of the far side."""
    if plan.ok and "no pass through: " in plan.reason:
        return "opened, no pass planned: " + plan.reason.split("no pass through: ", 1)[1]
    return "opened, but the robot did not get through the doorway"


def _passed(passage: dict, record: TrialRecord, stop_cause: str) -> bool | None:
    """The referee's pass verdict (None: no pass asked for): no stop in any phase and the true
    base's footprint beyond the doorway at the end."""
    case, robot, config = passage["case"], passage["robot"], passage["config"]
    if not config.pass_through:
        return None
    base = record.arrays["base_xytheta"]
    if stop_cause or not len(base):
        return False
    return footprint_beyond_doorway(case.door, base[-1], robot.base.footprint_m,
                                    start_side(case.door, case.start_xytheta), config.wall_thickness_m / 2.0)


def _result(base_info: dict, outcome: ExecutionOutcome, record: TrialRecord, target: float,
            perception: _Perception | None, wall_s: float, cpu_s: float, passage: dict) -> TrialResult:
    leaf = record.arrays["leaf_angle_rad"]
    verdict = judge_opening(leaf, record.arrays["t_s"], target, outcome.cause, outcome.stopped_phase)
    opened, cause, after_open = verdict.success, verdict.cause, verdict.after_open
    passed = _passed(passage, record, outcome.cause)
    stop_t = next((t for t, text in record.events if text.startswith("stop in ")), None)
    if passed is not None and not opened and verdict.time_to_open_s is not None and stop_t is not None \
            and verdict.time_to_open_s < stop_t:
        # a pass swings the leaf on past the success angle (to 90°): a stop after the leaf got
        # there ends the pass, not the opening
        opened, after_open = True, outcome.cause
    success = opened if passed is None else passed
    if passed is False and not cause:  # opened, then stopped or short of the far side
        cause = after_open or _no_pass_reason(outcome.plan)
    time_to_open = verdict.time_to_open_s
    before = outcome.planned_duration_s - outcome.plan.duration_s
    planned_open = [w.t for w in outcome.plan.waypoints if w.door_angle_rad >= target - 1e-9]
    plan_time_to_open = before + planned_open[0] if planned_open else None
    est = perception.estimate if perception is not None else None
    by_stage = {e.get("stage", "look"): e for e in record.estimates}
    est_err = by_stage["look"]["error_mm"] if est is not None and est.found and "look" in by_stage else None
    refine_err = by_stage["refine"]["error_mm"] if "refine" in by_stage else None
    return TrialResult(**base_info, success=bool(success), cause=cause, after_open=after_open,
                       stopped_phase=outcome.stopped_phase, time_to_open_s=time_to_open,
                       plan_duration_s=float(outcome.planned_duration_s),
                       plan_time_to_open_s=None if plan_time_to_open is None else float(plan_time_to_open),
                       cpu_time_s=float(cpu_s),
                       peak_force_n=max([0.0] + [f for p, f in outcome.phase_peaks_n.items() if p not in AFTER_OPEN_PHASES]),
                       peak_force_after_open_n=max([0.0] + [f for p, f in outcome.phase_peaks_n.items()
                                                           if p in AFTER_OPEN_PHASES]),
                       peak_force_phase=outcome.peak_force_phase,
                       max_leaf_angle_deg=float(np.rad2deg(leaf.max())) if leaf.size else 0.0,
                       sim_time_s=float(outcome.sim_time_s), wall_time_s=float(wall_s),
                       retries=[list(r) for r in outcome.retries], replans=int(outcome.replans),
                       estimate_error_mm=est_err, estimate_found=None if perception is None else bool(est is not None and est.found),
                       refine_error_mm=refine_err, pass_through=passed is not None, opened=bool(opened), passed=passed,
                       reported_locked=is_locked_report(outcome.cause), swing_by_touch=outcome.swing_found,
                       swing_by_touch_right=(None if outcome.swing_found not in ("push", "pull")
                                             else (outcome.swing_found == "push") == base_info["push"]),
                       probe_peak_force_n=float(outcome.probe_peak_force_n),
                       probe_readings=[[r.direction, round(r.moved_m * 1e3, 1), round(r.peak_force_n, 1), bool(r.gave)]
                                       for r in outcome.probe_readings],
                       outcome=classify_outcome(bool(opened), passed, outcome.cause, after_open))
