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
  of the handle when the latch did not let go;
- the swing probe (where the settings ask for it): after the turn, a guarded push, then a pull,
  reads which way the leaf opens; the other way than the plan's is a replan from the trial
  (:mod:`pipeline.execution.phases.probe`).

The executor reads and commands the robot only through :class:`pipeline.execution.robot_io.RobotIO`
(encoders, the localisation's estimate, the wrist sensor, the gripper width, the controller's
faults in; joint targets, gripper, base twist in M out; a stop), which the MuJoCo world implements
(:class:`pipeline.execution.mujoco_robot.MujocoRobot`) and an xArm 7 + mecanum driver would; the
experimenter's truth (leaf angle, true base pose), when a ``truth`` probe is given, is only
recorded. Perception (look, detect, replan) is passed in as a callable by the trial.
"""

from __future__ import annotations

import numpy as np

from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.control.tracking import MecanumDrive, TrackConfig
from pipeline.execution.compliance import Admittance, WrenchFilter, contact_wrench_W
from pipeline.execution.door_model import OnlineDoorModel
from pipeline.execution.executor_config import ExecutionOutcome, ExecutorConfig
from pipeline.execution.monitors import ALLOWED_LEAF_CONTACT, ForceLimitMonitor, SaturationMonitor
from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.grasp import back_off, grasp, open_gripper, regrasp, stop_pressing
from pipeline.execution.phases.interrupts import Latched as _Latched
from pipeline.execution.phases.interrupts import Slip as _Slip
from pipeline.execution.phases.interrupts import Stall as _Stall
from pipeline.execution.phases.interrupts import Stop as _Stop
from pipeline.execution.phases.probe import PROBE_PHASE, SwingFound
from pipeline.execution.phases.swing import release, swing
from pipeline.execution.phases.unlatch import leaf_has_given, locked_cause, turn_and_unlatch
from pipeline.execution.record import RecordBuilder
from pipeline.execution.reference import PlanReference
from pipeline.execution.robot_io import RobotCommand, RobotIO, RobotState
from pipeline.io.door_spec import DoorSpec
from pipeline.planning.door_plan import PlanResult
from pipeline.planning.look_approach import is_approach_only
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel

# the settings and the outcome live beside (executor_config.py); imported from here as before
__all__ = ["ExecutorConfig", "ExecutionOutcome", "Executor", "ALLOWED_LEAF_CONTACT"]


def _NO_TRUTH(n_arm: int) -> dict:
    """The record's true fields when nobody is watching (a real robot): unknown."""
    nan = float("nan")
    return dict(base_xytheta=np.full(3, nan), q=np.full(n_arm, nan), leaf_angle_rad=nan, handle_position=nan,
                latched=nan)

class Executor:
    """Runs one plan on one robot (``io``, a :class:`RobotIO`; ``robot``: its nominal kinematic
    model). ``run(perceive=None)`` returns an :class:`ExecutionOutcome`; ``record`` holds the
    telemetry; ``telemetry(phase, sample)``, when given, sees every recorded sample as it happens
    (the fields of :data:`pipeline.execution.record.SERIES`); ``truth() -> dict`` (optional, the
    experimenter's probe: base_xytheta, q, leaf_angle_rad, handle_position, latched) fills the
    record's true fields (NaN without it) and is read for nothing else."""

    def __init__(self, io: RobotIO, robot: RobotModel, plan: PlanResult, planned_door: DoorSpec | None,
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
        # the base pose PID (MecanumDrive.twist_M): its wheel half is the robot's driver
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
        self.swing_found = ""  # what the swing probe read (phases.probe), "" before it ran
        self.probe_readings: tuple = ()
        self._reswing = None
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
        self.extra_depress = config.overdepress_m
        self.phase = "approach"
        self.tau = 0.0

    # -- plan bookkeeping ----------------------------------------------------------------------
    def _set_plan(self, plan: PlanResult, door: DoorSpec | None) -> None:
        """Follow ``plan`` for ``door`` (None only for a plan that never touches a door: a robot
        with no map entry stands and looks first, pipeline.execution.nomap)."""
        if door is None and not is_approach_only(plan):
            raise ValueError("planned_door: needed for a plan that goes beyond the approach")
        before = getattr(self, "handle", None)
        self.plan, self.planned_door = plan, door
        self.ref = PlanReference(plan)
        self.handle = None if door is None else door.handle_on(plan.face)
        if door is not None and self.handle is None:
            raise ValueError(f"plan: the door has no handle on face {plan.face!r}")
        self.door_model = None if door is None else OnlineDoorModel(door, self.config.door_model)
        if self.handle is not None and (before is None or before.type != self.handle.type):
            # how far past the plan a handle is turned goes with its type (a retry adds to it)
            self.extra_turn = self.config.knob_overturn_rad if self.handle.type == "knob" else self.config.overturn_rad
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
    def run(self, perceive=None, refine=None, reswing=None) -> ExecutionOutcome:
        """Execute the plan; ``perceive(executor) -> None`` (optional) runs once the base has
        arrived, before the pre-grasp, and may call :meth:`replace_plan`; ``refine(executor) ->
        X (4, 4) | None`` (optional) runs at the pre-grasp, a close second look: its correction
        (in W, applied on the left) moves the grasp and everything after it; ``reswing(executor,
        found) -> bool`` (optional) runs when the swing probe found the leaf opening the other way
        ("push" or "pull"), the hand let go and backed off: it may call :meth:`replace_plan` with a
        plan for the door swinging that way (True), else the run stops with the probe's finding."""
        cause, stopped = "", ""
        self._refine, self._reswing = refine, reswing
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
                                planned_duration_s=self._planned_before + self.ref.duration_s, plan=self.plan,
                                swing_found=self.swing_found, probe_peak_force_n=self.phase_peaks.get(PROBE_PHASE, 0.0),
                                probe_readings=self.probe_readings)

    def _safe_stop(self, cause: str) -> None:
        """Stop where the robot is and let go of the handle (the robot's stop; monitors off)."""
        self.grip_target_m, self.holding = self.io.gripper_stroke_m, False
        self.io.stop(cause)
        self.state = self.io.read()

    def end_of(self, phase: str) -> float | None:
        """End [s of plan time] of the plan's ``phase``, None when the plan has none."""
        span = self.ref.phase_span(phase)
        return None if span is None else span[1]

    def follow(self, t_end: float, until=None) -> bool:
        """Follow the plan to ``t_end`` [s] of plan time, or until ``until()``; see :mod:`.phases.follow`."""
        return follow(self, t_end, until)

    def _run(self, perceive) -> None:
        """The phases in order, with the retries: approach (and the trial's look), grasp, turn,
        the swing probe and unlatch, swing, release, retreat."""
        end_approach = self.end_of("approach") or 0.0
        follow(self, end_approach)
        self.hold(self.config.arrive_settle_s, "approach")
        # hand-eye coordination from here on in a frame that does not jump (see Localiser.freeze)
        self.io.set_localisation_mode("odometry")
        if perceive is not None:
            perceive(self)
            end_approach = self.end_of("approach") or 0.0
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
            except SwingFound as found:
                # the leaf opens the other way than the plan's door: let go, and go on with a plan
                # for the door as it was found, from where the robot stands
                self.record.event(self.time_s, found.cause)
                stop_pressing(self)
                open_gripper(self)
                back_off(self, self.config.backoff_m)
                if self._reswing is None or not self._reswing(self, found.found):
                    raise _Stop(found.cause, PROBE_PHASE) from found
                self.io.set_localisation_mode("global")
                follow(self, self.end_of("approach") or 0.0)
                self.hold(self.config.arrive_settle_s, "approach")
                self.io.set_localisation_mode("odometry")
            except _Latched as latched:
                # a body push has turned the handle to its stop and leant on the leaf with the base:
                # a regrasp would add nothing but a drive back
                if attempts >= self.config.retries or self.plan.base_pushes:
                    if leaf_has_given(self):
                        raise
                    # tried and retried, the leaf has not given: the robot's verdict, not force
                    self.record.event(self.time_s, f"{latched.phase}: {latched.why}; reporting the door locked")
                    raise _Stop(locked_cause(self), latched.phase) from latched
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
