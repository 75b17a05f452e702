"""One door-opening trial in physics: a door (true spec, map, robot start), its dynamics and every
error source drawn from one seed; a plan from what the mode lets the robot know; execution in
closed loop; an honest outcome against the truth.

Modes (the same seed gives the same door, errors and dynamics in each, so modes are paired):
- ``perception``: plan on the a-priori map, look at the handle at the end of the approach,
  estimate it from rendered RGB-D frames, replan when it moved more than ξ (the paper's loop);
- ``prior``: plan on the a-priori map and execute it blind (the paper's "without perception");
- ``oracle``: plan on the true door (an upper bound on what perception can give);
- ``nomap``: no map entry for the door: the robot is put in front of it, looks, builds the door
  from what it saw, looks closer, plans, and finds the swing by touch (pipeline.execution.nomap).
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
from pipeline.execution.map_errors import (MAP_ERRORS, NO_MAP_ENTRY, GrossMapError, GrossMapErrorConfig, apply_gross_error,
                                            draw_gross_error, gross_error_rng)
from pipeline.execution.mujoco_robot import MujocoRobot
from pipeline.execution.nomap import NoMapConfig, NoMapPerception, place_in_front, seen_door_report
from pipeline.execution.passage import classify_outcome, footprint_beyond_doorway, is_locked_report, start_side
from pipeline.execution.perceive import PerceptionConfig
from pipeline.execution.record import TrialRecord
from pipeline.execution.swing_replan import SwingReplan, probe_runs
from pipeline.execution.trial_perception import TrialPerception
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.physics.dynamics import (DoorDynamics, DynamicsRanges, force_to_open_n, handle_release_force_n,
                                      nominal_door_dynamics, sample_door_dynamics)
from pipeline.physics.dressing import SCENES, DressingConfig, SceneDressing, draw_dressing, dressed_occupancy
from pipeline.physics.render import RENDERERS
from pipeline.physics.world import PhysicsConfig, build_world
from pipeline.planning.door_plan import (PlanConfig, PlanResult, driving_footprint, has_yawed_grasps, passable_angle_rad,
                                         plan_door_opening)
from pipeline.planning.look_approach import plan_look_approach, plan_stand_still
from pipeline.planning.replan import replan_for_door
from pipeline.planning.scenarios import COMBINATIONS, make_case
from pipeline.planning.world import PlanningWorld
from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.robot.model import RobotModel, load_default_robot

__all__ = ["MODES", "TRIAL_COMBINATIONS", "TrialConfig", "TrialCase", "TrialResult", "OpeningVerdict", "judge_opening",
           "make_trial_case", "run_trial", "success_angle_rad", "trial_seed", "draw_scene", "draw_map_errors"]

MODES = ("perception", "prior", "oracle", "nomap")
SEEING_MODES = ("perception", "nomap")  # the modes that look (and need a detector)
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
    "plain" (the door in its wall alone); nomap: where a ``nomap`` trial puts the robot and how sure
    its survey must be (pipeline.execution.nomap); seed: mixed into every draw (the trial's own seed comes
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
    nomap: NoMapConfig = field(default_factory=NoMapConfig)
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
    # nomap: the door the survey made against the true one (pipeline.execution.nomap.seen_door_report;
    # {} in other modes)
    door_seen: dict = field(default_factory=dict)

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
                    "swing_by_touch_right", "probe_peak_force_n", "probe_readings", "door_seen"}  # absent from older lines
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
    if config.mode == "nomap":
        case, errors = _put_in_front(case, errors, robot, config, seed)
    known = planned_door or {"oracle": case.door, "nomap": None}.get(config.mode, errors.prior)
    face = map_face if known is errors.prior else case.face  # the robot's side in the door it plans on
    plan_cfg = replace(config.plan, seed=int(seed % (2**31)), pass_through=config.pass_through or config.plan.pass_through,
                       pass_wall_depth_m=config.wall_thickness_m)  # one wall for the plan and the referee
    config = replace(config, plan=plan_cfg)
    search = _PlanSearch(config)
    if plan is None and known is None:  # nothing to plan on before looking
        plan = plan_stand_still(robot, errors.start_guess_xytheta, robot.tuck_q, config.plan)
    elif plan is None:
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
                     success_angle_deg=float(np.rad2deg(target)),
                     prior_error_mm=None if known is None else errors.prior_error_m * 1e3,
                     dynamics=dynamics.to_json(), errors=errors.to_json(), mechanics=config.dynamics.profile,
                     force_to_open_n=_finite_or_none(force_to_open_n(dynamics, handle)),
                     handle_release_force_n=_finite_or_none(handle_release_force_n(dynamics, handle)),
                     locked=bool(dynamics.locked), scene=dressing.label if dressing is not None else "plain",
                     map_error=NO_MAP_ENTRY if known is None else "none" if config.map_errors != "gross" else gross.text)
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
        perception = TrialPerception(case, known, errors, robot, config, detector, sim_rng, search, map_refusal, face)
    elif config.mode == "nomap":
        perception = NoMapPerception(case, known, errors, robot, config, detector, sim_rng, search, nomap=config.nomap)
    if perception is not None:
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


def _put_in_front(case: TrialCase, errors: TrialErrors, robot: RobotModel, config: TrialConfig,
                  seed: int) -> tuple[TrialCase, TrialErrors]:
    """A nomap trial's case with the robot put in front of the door (its own stream of ``seed``)
    and the errors with the localiser's first belief off the new start as it was off the old."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(config.seed), int(config.nomap.seed), 0x90A7]))
    # the planner's own test of a base path's start (a start it refuses cannot be planned from), with
    # room for the localiser's first error: the robot plans from where it believes it stands
    footprint = driving_footprint(PlanningWorld(case.door, case.occupancy, case.start_xytheta[:2]), robot,
                                  replace(config.plan, base_clearance_m=config.plan.base_clearance_m + config.nomap.grow_m))
    placed = place_in_front(case.door, case.face, case.occupancy, robot.base.footprint_m, rng, config.nomap,
                            clear=lambda base: bool(footprint.valid(base)[0]))
    off = errors.start_guess_xytheta - case.start_xytheta
    off[2] = float(np.angle(np.exp(1j * off[2])))
    guess = placed + off
    guess[2] = float(np.angle(np.exp(1j * guess[2])))
    return replace(case, start_xytheta=placed), replace(errors, start_guess_xytheta=guess)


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
            perception: TrialPerception | None, wall_s: float, cpu_s: float, passage: dict) -> TrialResult:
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
                       outcome=classify_outcome(bool(opened), passed, outcome.cause, after_open),
                       door_seen=(seen_door_report(perception.view, passage["case"].door, passage["case"].face,
                                                   base_info["push"]) if isinstance(perception, NoMapPerception) else {}))
