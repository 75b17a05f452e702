"""Closed-loop execution of a door-opening plan T = {(M_i, a_i)} on the physics world, at the
xArm's servo-interface rate (100 Hz), as a real robot would run it:

- free motion (approach, pre-grasp, retreat): the arm's joint servos track the plan's joints;
- in contact (grasp, turn, unlatch, swing, release): the plan's hand poses, re-targeted by the
  online door model, displaced by an admittance offset that yields to the wrist wrench, turned
  into joint targets by a few damped-least-squares IK steps from the localised base;
- the base tracks the plan's (re-targeted) base poses through the mecanum kinematics and the
  paper's PID, from the particle filter's belief of where it is;
- guarded motion: above a hand force the plan's clock slows, then stops; beyond the limit the
  robot stops;
- monitors stop the robot and say why: hand force over the limit (its mean over 50 ms), wall
  contact, a robot part other than the hand on the leaf or a handle, joint or torque limits (the
  rules of these in :mod:`pipeline.execution.monitors`), the handle slipping out of the grip, a
  stall, the time limit;
  one retry where it makes sense: a regrasp after a slip before the leaf opened, one more turn
  of the handle when the latch did not let go.

The executor reads and commands the robot only through :class:`pipeline.execution.robot_io.RobotIO`
(encoders, the localisation's estimate, the wrist sensor, the gripper width, the controller's
faults in; joint targets, gripper, base twist in M out; a stop), which the MuJoCo world implements
(:class:`pipeline.execution.mujoco_robot.MujocoRobot`) and an xArm 7 + mecanum driver would; the
experimenter's truth (leaf angle, true base pose), when a ``truth`` probe is given, is only
recorded. Perception (look, detect, replan) is passed in as a callable by the trial.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.control.tracking import MecanumDrive, TrackConfig
from pipeline.execution.compliance import Admittance, ComplianceConfig, WrenchFilter, contact_wrench_W
from pipeline.execution.door_model import DoorModelConfig, OnlineDoorModel
from pipeline.execution.monitors import ALLOWED_LEAF_CONTACT, ForceLimitMonitor, SaturationMonitor
from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.grasp import grasp, regrasp
from pipeline.execution.phases.interrupts import Latched as _Latched
from pipeline.execution.phases.interrupts import Slip as _Slip
from pipeline.execution.phases.interrupts import Stall as _Stall
from pipeline.execution.phases.interrupts import Stop as _Stop
from pipeline.execution.phases.swing import release, swing
from pipeline.execution.phases.unlatch import turn_and_unlatch
from pipeline.execution.record import RecordBuilder
from pipeline.execution.reference import PlanReference
from pipeline.execution.robot_io import RobotCommand, RobotIO, RobotState
from pipeline.io.door_spec import DoorSpec
from pipeline.planning.door_plan import PlanResult
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel

__all__ = ["ExecutorConfig", "ExecutionOutcome", "Executor", "ALLOWED_LEAF_CONTACT"]


def _NO_TRUTH(n_arm: int) -> dict:
    """The record's true fields when nobody is watching (a real robot): unknown."""
    nan = float("nan")
    return dict(base_xytheta=np.full(3, nan), q=np.full(n_arm, nan), leaf_angle_rad=nan, handle_position=nan,
                latched=nan)

@dataclass(frozen=True)
class ExecutorConfig:
    """control_rate_hz [Hz]; telemetry_every: record every n-th control period; compliance: the
    admittance in contact (False: stiff tracking, the ablation); online_door_model: re-target the
    swing onto the hinge estimated from the hand's path; hand_force_limit_n [N]: the hand force's
    mean over force_limit_hold_s [s] above it stops the robot; slow_force_n [N] / pause_force_n [N]: the plan's clock
    slows above the first and stops at the second; grip_force_n [N]: the fingers' force while
    holding (a handle the plan lets pivot turns between the pads at the same force); grip_close_s / grip_open_s: time allowed to close / open [s];
    min_grip_fraction: fingers closed below this share of the handle's diameter mean nothing is
    held [1]; overturn_rad [rad], overdepress_m [m]: beyond the plan's turn / depression, so the
    handle reaches its stop; knob_overturn_rad [rad]: the same for a knob (none: the plan's knob
    turn, 85°, already passes the deepest release, and a knob held turned through the swing keeps
    the gripper upright, clear of the latch jamb, only at the plan's angle: 10° further tilted the
    gripper's body onto the jamb, v8 doors 88 and 172); retry_overturn_rad [rad], retry_overdepress_m [m]: added on the retry;
    unlatch_open_rad: the leaf must have opened this much by the end of the unlatch phase [rad];
    latched_force_n [N], latched_hold_s [s], latched_check_until_rad [rad]: with a turned handle
    (lever, knob) held, in the unlatch and in the swing until the hand's path reads this leaf
    angle, the hand force above latched_force_n for latched_hold_s means the bolt is still in the
    strike, which the retry answers by a regrasp and a further turn (a leaf that has given needs
    less: the unlatch peaks of opened lever and knob doors measure 21-41 N; a pinched handle pushed
    or pulled harder slides between the pads, so the hand's own path cannot tell);
    stall_s: the clock stopped this long is a stall [s]; lag_limit_rad: the leaf behind the plan
    by more is a stall [rad]; torque_saturation_s: a joint at its torque limit this long stops [s];
    blend_s: joint offsets at a switch to free motion decay over this [s]; backoff_m: hand
    retreat before a regrasp [m]; retries: how many; time_limit_factor [1], time_limit_extra_s
    [s]: the trial's time limit is factor · plan duration + extra; ik_iters: IK steps per period;
    ik_damping: the damped least-squares factor of those steps [m] (near an aligned-axes
    posture of the arm — joints 1/3 and 5/7 — a small one lets an error the arm cannot remove
    drive the joints along the singular direction by tens of degrees in a fraction of a second);
    feedforward_filter_s: low-pass time constant of the servos' velocity feed-forward [s];
    arrive_settle_s: the base settles this long after the approach before the hand works [s];
    grasp_settle_s [s], grasp_settle_m [m]: before closing, wait up to this long for the hand to
    come within this distance of its target; grasp_depth_m: the hand closes this much deeper than
    the plan's grasp along its approach axis (the fingers reach past the TCP only 15 mm) [m];
    knob_grasp_depth_m: the same for a knob [m] (its pinch closes on the knob's ball at the plan's
    depth; 12 mm deeper took the gripper's body into the latch jamb on push doors, where the
    plan had checked it 12–14 mm clear at its own depth);
    let_go_at_aim: on a plan whose swing runs past its aim (a push door's margin), let go and
    retreat once the leaf is within let_go_before_aim_rad [rad] of the aim (the aim keeps 5 cm
    each side of the base, the success angle 2 cm: some 5° more);
    swing_follows_filter: during the swing the frozen belief drifts slowly towards the particle
    filter's (Localiser.follow_filter_slowly; False: odometry alone until the release);
    compliance_config, door_model: their settings."""

    control_rate_hz: float = 100.0
    telemetry_every: int = 2
    compliance: bool = True
    online_door_model: bool = True
    hand_force_limit_n: float = 80.0
    force_limit_hold_s: float = 0.05
    slow_force_n: float = 30.0
    pause_force_n: float = 55.0
    grip_force_n: float = 30.0
    grip_close_s: float = 0.8
    grip_open_s: float = 0.3
    min_grip_fraction: float = 0.6
    overturn_rad: float = float(np.deg2rad(10.0))
    knob_overturn_rad: float = 0.0
    overdepress_m: float = 0.004
    retry_overturn_rad: float = float(np.deg2rad(10.0))
    retry_overdepress_m: float = 0.004
    unlatch_open_rad: float = float(np.deg2rad(1.0))
    latched_force_n: float = 45.0
    latched_hold_s: float = 0.3
    latched_check_until_rad: float = float(np.deg2rad(10.0))
    stall_s: float = 2.0
    lag_limit_rad: float = float(np.deg2rad(15.0))
    torque_saturation_s: float = 0.2
    blend_s: float = 1.0
    backoff_m: float = 0.08
    retries: int = 1
    swing_follows_filter: bool = True
    let_go_at_aim: bool = True
    let_go_before_aim_rad: float = float(np.deg2rad(2.0))
    time_limit_factor: float = 1.6
    time_limit_extra_s: float = 15.0
    ik_iters: int = 1
    ik_damping: float = 0.05
    feedforward_filter_s: float = 0.03
    arrive_settle_s: float = 0.6
    grasp_settle_s: float = 0.6
    grasp_settle_m: float = 0.002
    grasp_depth_m: float = 0.012
    knob_grasp_depth_m: float = 0.0
    compliance_config: ComplianceConfig = field(default_factory=ComplianceConfig)
    door_model: DoorModelConfig = field(default_factory=DoorModelConfig)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class ExecutionOutcome:
    """ok: the plan ran to its end without a stop; cause: why it stopped ("" when ok);
    stopped_phase: where; retries: [(phase, why)]; peak_force_n: the largest filtered hand force
    [N], peak_force_phase: in which phase; phase_peaks_n: the largest per phase [N];
    wall_contact, leaf_contact: parts that touched; replans: how many plans were executed after the
    first; sim_time_s: simulated time [s]; planned_duration_s: what the executed plans planned,
    each up to where it was replaced [s]; plan: the last plan executed."""

    ok: bool
    cause: str
    stopped_phase: str
    retries: tuple[tuple[str, str], ...]
    peak_force_n: float
    peak_force_phase: str
    phase_peaks_n: dict
    wall_contact: tuple[str, ...]
    leaf_contact: tuple[str, ...]
    replans: int
    sim_time_s: float
    planned_duration_s: float
    plan: PlanResult


class Executor:
    """Runs one plan on one robot (``io``, a :class:`RobotIO`; ``robot``: its nominal kinematic
    model). ``run(perceive=None)`` returns an :class:`ExecutionOutcome`; ``record`` holds the
    telemetry; ``telemetry(phase, sample)``, when given, sees every recorded sample as it happens
    (the fields of :data:`pipeline.execution.record.SERIES`); ``truth() -> dict`` (optional, the
    experimenter's probe: base_xytheta, q, leaf_angle_rad, handle_position, latched) fills the
    record's true fields (NaN without it) and is read for nothing else."""

    def __init__(self, io: RobotIO, robot: RobotModel, plan: PlanResult, planned_door: DoorSpec,
                 config: ExecutorConfig = ExecutorConfig(), seed: int = 0, telemetry=None, truth=None):
        if config.control_rate_hz < 100.0:
            raise ValueError(f"control_rate_hz: the xArm servo interface runs at >= 100 Hz, got {config.control_rate_hz}")
        if abs(io.period_s - config.dt_s) > 1e-12:
            raise ValueError(f"io: the robot's control period {io.period_s} s differs from the executor's {config.dt_s} s")
        self.io, self.robot, self.config = io, robot, config
        self.telemetry = telemetry  # telemetry(phase, sample dict) at the telemetry rate, e.g. a live view
        self.truth = truth
        self.state: RobotState = io.read()
        self.dt = config.dt_s
        self.drive = MecanumDrive(TrackConfig(base=mecanum_config_from_base(robot.base), control_period_s=self.dt,
                                              seed=seed))
        self.admittance = Admittance(config.compliance_config)
        self.wrench = WrenchFilter(config.compliance_config.filter_time_s, self.dt)
        self.ik = IKConfig(max_iters=config.ik_iters, tol_pos_m=2e-5, tol_rot_rad=2e-4, damping=config.ik_damping,
                           max_step_rad=0.2, posture_gain=0.02)
        self.record = RecordBuilder(robot.n_arm)
        self._set_plan(plan, planned_door)
        self.q_cmd = self.read_q()
        self.base_est = self.state.base.xytheta.copy()
        self.base_ref = self.base_est.copy()
        self.X_WE_measured = robot.ee_pose(self.base_est, self.q_cmd)
        self.force_W, self.torque_W = np.zeros(3), np.zeros(3)
        self.grip_target_m, self.grip_force = io.gripper_stroke_m, config.grip_force_n
        self.holding = False
        self.peak_force, self.peak_force_phase = 0.0, ""
        self.phase_peaks: dict[str, float] = {}
        self.wall_contact: set[str] = set()
        self.leaf_contact: set[str] = set()
        self.retries: list[tuple[str, str]] = []
        self.replans = 0
        self._planned_before = 0.0
        self._tick_count = 0
        self.force_monitor = ForceLimitMonitor(config.hand_force_limit_n, config.force_limit_hold_s, self.dt)
        self.torque_monitor = SaturationMonitor(robot.n_arm, config.torque_saturation_s, self.dt)
        self._last_X_ref: np.ndarray | None = None
        self.pre_correction = np.eye(4)
        self._refine = None
        self.motion_dir: np.ndarray | None = None
        self.turn_axis: np.ndarray | None = None
        # the axis the handle turned about and the direction the hand moved in at the end of the
        # turn, kept for the unlatch
        self.handle_axis: np.ndarray | None = None
        self.handle_motion_dir: np.ndarray | None = None
        self.extra_turn = config.knob_overturn_rad if self.handle.type == "knob" else config.overturn_rad
        self.extra_depress = config.overdepress_m
        self.phase = "approach"
        self.tau = 0.0

    # -- plan bookkeeping ----------------------------------------------------------------------
    def _set_plan(self, plan: PlanResult, door: DoorSpec) -> None:
        self.plan, self.planned_door = plan, door
        self.ref = PlanReference(plan)
        self.handle = door.handle_on(plan.face)
        if self.handle is None:
            raise ValueError(f"plan: the door has no handle on face {plan.face!r}")
        self.door_model = OnlineDoorModel(door, self.config.door_model)
        self.turn_max = float(np.max(np.abs(self.ref.handle))) if len(self.ref.handle) else 0.0
        self.time_limit_s = self.time_s + self.config.time_limit_factor * self.ref.duration_s + \
            self.config.time_limit_extra_s

    def replace_plan(self, plan: PlanResult, door: DoorSpec) -> None:
        """Follow ``plan`` (for ``door``) from its start from now on (after a replan)."""
        self._planned_before += self.tau  # the old plan's time that was executed
        self._set_plan(plan, door)
        self.replans += 1
        self.tau = 0.0

    def abort(self, cause: str, phase: str = "") -> None:
        """Stop the run here, saying why (a hook that finds nothing to execute, say)."""
        raise _Stop(cause, phase)

    # -- robot interface: what the controller sends and reads ---------------------------------
    @property
    def time_s(self) -> float:
        """The robot's clock at the latest reading [s]."""
        return self.state.t_s

    def read_q(self) -> np.ndarray:
        """Encoder joint angles in the controller's coordinates (the real ones minus the offsets)."""
        return self.state.q_rad.copy()

    def measured_hand(self) -> np.ndarray:
        """X_WE as the robot computes it: localised base, encoders, nominal kinematics (as of the
        last control period)."""
        return self.X_WE_measured

    def believed_camera(self) -> np.ndarray:
        return self.robot.camera_pose(self.base_est, self.read_q())

    def _tick(self, q_cmd: np.ndarray, base_ref: np.ndarray, base_vel_ref: np.ndarray) -> None:
        """One control period: command, wait for the next, read the sensors, check the monitors."""
        c, io = self.config, self.io
        v_step = self.robot.v_max * self.dt
        step = np.minimum(np.maximum(q_cmd - self.q_cmd, -v_step), v_step)  # np.clip's values, at 100 Hz
        self.q_cmd = self.q_cmd + step
        self.base_ref = np.asarray(base_ref, dtype=float).copy()
        twist_M = self.drive.twist_M(base_ref, base_vel_ref, self.base_est)
        io.write(RobotCommand(q_target_rad=self.q_cmd, gripper_width_m=self.grip_target_m,
                              grip_force_n=self.grip_force, base_twist_M=twist_M))
        io.wait()
        s = self.state = io.read()
        self.base_est = s.base.xytheta.copy()
        X_WS, self.X_WE_measured = self.robot.frame_poses(self.base_est, s.q_rad,
                                                          (self.robot.flange_frame, self.robot.ee_frame))
        load = io.tool_load()
        f, t = contact_wrench_W(s.force_S_n, s.torque_S_nm, X_WS, self.X_WE_measured[:3, 3], load.mass_kg, load.com_S_m)
        self.force_W, self.torque_W = self.wrench.update(f, t)
        self._tick_count += 1
        if self._tick_count % c.telemetry_every == 0:
            truth = self.truth() if self.truth is not None else _NO_TRUTH(self.robot.n_arm)
            sample = dict(t_s=s.t_s, base_xytheta=truth["base_xytheta"], base_estimate_xytheta=self.base_est,
                          q=truth["q"], q_command=self.q_cmd, leaf_angle_rad=truth["leaf_angle_rad"],
                          handle_position=truth["handle_position"], force_W=self.force_W, torque_W=self.torque_W,
                          gripper_width_m=s.gripper_width_m, plan_time_s=self.tau, latched=truth["latched"])
            self.record.add(self.phase, **sample)
            if self.telemetry is not None:
                self.telemetry(self.phase, sample)
        self._monitor()

    def _monitor(self) -> None:
        c, s = self.config, self.state
        f = float(np.linalg.norm(self.force_W))
        if f > self.peak_force:
            self.peak_force, self.peak_force_phase = f, self.phase
        if f > self.phase_peaks.get(self.phase, 0.0):
            self.phase_peaks[self.phase] = f
        # the limit is on the force's mean over the hold window (monitors.ForceLimitMonitor)
        mean = self.force_monitor.update(f)
        if mean is not None:
            raise _Stop(f"hand force over the limit ({mean:.0f} N mean over {c.force_limit_hold_s * 1e3:.0f} ms "
                        f"> {c.hand_force_limit_n:.0f} N)", self.phase)
        for fault in s.faults:  # the controller's faults: collisions first, then joint limits
            if fault.kind == "collision":
                if fault.env == "walls":
                    self.wall_contact.add(fault.part)
                    raise _Stop(f"robot touched the wall ({fault.part})", self.phase)
                self.leaf_contact.add(fault.part)
                raise _Stop(f"collision with the door ({fault.part} on the {fault.env or 'door'})", self.phase)
            raise _Stop(f"joint limit ({fault.part})", self.phase)
        j = self.torque_monitor.update(s.effort_fraction)
        if j is not None:
            raise _Stop(f"torque limit ({self.robot.arm_joint_names[j]})", self.phase)
        if s.t_s > self.time_limit_s:
            raise _Stop("time limit", self.phase)
        if self.holding and s.gripper_width_m < c.min_grip_fraction * 2.0 * (self.handle.radius or 0.01):
            raise _Slip(self.phase)

    # -- references ----------------------------------------------------------------------------
    def _solve(self, X_cmd: np.ndarray, q_posture: np.ndarray) -> np.ndarray:
        res = solve_ik(self.robot, X_cmd, self.base_est, self.q_cmd, self.ik, q_posture=q_posture)
        return res.q

    # -- activities ----------------------------------------------------------------------------
    def hold(self, duration_s: float, phase: str | None = None) -> None:
        """Hold still for ``duration_s``: the arm at its current targets, the base where the last
        motion left its reference."""
        if phase:
            self.phase = phase
        for _ in range(max(1, int(round(duration_s / self.dt)))):
            self._tick(self.q_cmd, self.base_ref, np.zeros(3))

    def joint_move(self, q_target: np.ndarray, phase: str, speed_fraction: float = 0.5) -> None:
        """A straight joint-space move to ``q_target`` at a fraction of the joint speed limits,
        the base holding where it believes it is."""
        self.phase = phase
        q0 = self.q_cmd.copy()
        duration = float(np.max(np.abs(q_target - q0) / (speed_fraction * self.robot.v_max)))
        n = max(1, int(np.ceil(max(duration, 0.2) / self.dt)))
        base_hold = self.base_ref.copy()
        for k in range(1, n + 1):
            s = k / n
            s = 3 * s * s - 2 * s * s * s  # smooth start and stop
            self._tick(q0 + s * (q_target - q0), base_hold, np.zeros(3))

    # -- the whole run -------------------------------------------------------------------------
    def run(self, perceive=None, refine=None) -> ExecutionOutcome:
        """Execute the plan; ``perceive(executor) -> None`` (optional) runs once the base has
        arrived, before the pre-grasp, and may call :meth:`replace_plan`; ``refine(executor) ->
        X (4, 4) | None`` (optional) runs at the pre-grasp, a close second look: its correction
        (in W, applied on the left) moves the grasp and everything after it."""
        cause, stopped = "", ""
        self._refine = refine
        try:
            self._run(perceive)
        except _Stop as stop:
            cause, stopped = stop.cause, stop.phase
        except _Stall as stall:
            cause, stopped = f"stalled: {stall.why}", stall.phase
        except _Slip as slip:
            cause, stopped = "the handle slipped out of the grip", slip.phase
        except _Latched as latched:
            cause, stopped = f"the latch did not release: {latched.why}", latched.phase
        if cause:
            self.record.event(self.time_s, f"stop in {stopped}: {cause}")
            self._safe_stop(cause)
        return ExecutionOutcome(ok=not cause, cause=cause, stopped_phase=stopped, retries=tuple(self.retries),
                                peak_force_n=self.peak_force, peak_force_phase=self.peak_force_phase,
                                phase_peaks_n=dict(self.phase_peaks),
                                wall_contact=tuple(sorted(self.wall_contact)),
                                leaf_contact=tuple(sorted(self.leaf_contact)), replans=self.replans,
                                sim_time_s=self.time_s,
                                planned_duration_s=self._planned_before + self.ref.duration_s, plan=self.plan)

    def _safe_stop(self, cause: str) -> None:
        """Stop where the robot is and let go of the handle (the robot's stop; monitors off)."""
        self.grip_target_m, self.holding = self.io.gripper_stroke_m, False
        self.io.stop(cause)
        self.state = self.io.read()

    def _end_of(self, phase: str) -> float | None:
        span = self.ref.phase_span(phase)
        return None if span is None else span[1]

    def follow(self, t_end: float, until=None) -> bool:
        """Follow the plan to ``t_end`` [s] of plan time, or until ``until()``; see :mod:`.phases.follow`."""
        return follow(self, t_end, until)

    def _run(self, perceive) -> None:
        """The phases in order, with the retries: approach (and the trial's look), grasp, turn and
        unlatch, swing, release, retreat."""
        end_approach = self._end_of("approach") or 0.0
        follow(self, end_approach)
        self.hold(self.config.arrive_settle_s, "approach")
        # hand-eye coordination from here on in a frame that does not jump (see Localiser.freeze)
        self.io.set_localisation_mode("odometry")
        if perceive is not None:
            perceive(self)
            end_approach = self._end_of("approach") or 0.0
            follow(self, end_approach)
        if self.ref.phase_span("grasp") is None:
            raise _Stop("no plan: the plan ends before the grasp and nothing replaced it", "plan")
        self.record.event(self.time_s, "arrived")
        attempts = 0
        while True:
            try:
                grasp(self)
                turn_and_unlatch(self)
                at_aim = swing(self)
                break
            except _Slip as slip:
                # a regrasp only before the leaf has opened, as the door model reads the hand
                if slip.phase == "swing" or attempts >= self.config.retries or \
                        self.door_model.leaf_angle(self.measured_hand()[:3, 3]) > np.deg2rad(6.0):
                    raise
                attempts += 1
                if slip.phase == "unlatch" and self.handle.type in ("lever", "knob"):
                    # pulled or pushed off in the unlatch: most likely against a bolt still in
                    # the strike, so the regrasp turns further too
                    self.retries.append((slip.phase, "handle slipped: regrasp, turn further"))
                    self.extra_turn += self.config.retry_overturn_rad
                else:
                    self.retries.append((slip.phase, "handle slipped: regrasp"))
                self.record.event(self.time_s, f"regrasp after a slip in {slip.phase}")
                regrasp(self)
            except _Latched as latched:
                if attempts >= self.config.retries:
                    raise
                # pushed against the bolt, the handle has slid in the pinch: grasp it afresh and
                # turn it further
                attempts += 1
                self.retries.append((latched.phase, f"{latched.why}: regrasp, turn further"))
                self.record.event(self.time_s, f"{latched.phase} retry: {latched.why}; regrasp, turn further")
                self.extra_turn += self.config.retry_overturn_rad
                self.io.set_localisation_mode("odometry")  # back to hand-eye work in a frame that does not jump
                regrasp(self)
        release(self, at_aim)
        self.record.event(self.time_s, "plan done")
