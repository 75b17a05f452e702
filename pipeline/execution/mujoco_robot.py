"""The simulated robot behind :class:`pipeline.execution.robot_io.RobotIO`: the MuJoCo plant
(:class:`pipeline.physics.world.PhysicsWorld`) with what a real robot's driver does itself —

- the arm's joint offsets (the encoders read the real angles minus them, the servos take targets
  plus them) and the servo's velocity feed-forward from consecutive targets (the xArm's
  set_servo_angle_j interpolates; it has no input for a rate);
- the base driver: the body twist in M -> wheel IK, wheel PID, motors, slip
  (:meth:`pipeline.control.tracking.MecanumDrive.wheels`), and the ground's twist applied in the
  true heading (that is the physics, not the controller);
- the localisation: odometry from the wheel encoders + the LiDAR particle filter, whose scans are
  taken at the true pose (:class:`pipeline.execution.localiser.Localiser`);
- the arm's collision detection, as a fault: a robot part on a wall, or anything but the hand on
  the door (:func:`pipeline.execution.monitors.forbidden_contact` over the world's contacts) —
  on hardware the xArm's collision fault, which does not say what it hit;
- the joint-limit fault on the real joint angles.

:meth:`MujocoRobot.truth` is the experimenter's view (true base, joints, leaf, handle, latch) for
the trial's record and referee; the executor never reads it to decide anything.
"""

from __future__ import annotations

import numpy as np

from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.control.tracking import MecanumDrive, TrackConfig
from pipeline.execution.localiser import Localiser
from pipeline.execution.monitors import ALLOWED_LEAF_CONTACT, forbidden_contact, joint_at_limit
from pipeline.execution.robot_io import (LOCALISATION_MODES, BasePoseEstimate, Fault, RobotCommand, RobotState,
                                         ToolLoad)
from pipeline.physics.world import PhysicsWorld
from pipeline.robot.model import RobotModel

__all__ = ["MujocoRobot"]


class MujocoRobot:
    """``world`` reset where the trial starts; ``localiser`` started from the robot's guess;
    ``joint_offsets_rad`` (n,): real angle − encoder reading [rad]; ``period_s``: the control
    period [s]; ``feedforward_filter_s``: low-pass time constant of the servos' velocity
    feed-forward [s]; ``seed``: the wheels' noise."""

    def __init__(self, world: PhysicsWorld, robot: RobotModel, localiser: Localiser, joint_offsets_rad: np.ndarray,
                 period_s: float = 0.01, feedforward_filter_s: float = 0.03, seed: int = 0):
        if not period_s > 0.0:
            raise ValueError(f"period_s: the control period must be positive, got {period_s}")
        self.world, self.robot, self.localiser = world, robot, localiser
        self.period_s = float(period_s)
        self.gripper_stroke_m = float(world.config.robot.gripper_stroke_m)
        self.offsets = np.asarray(joint_offsets_rad, dtype=float)
        if self.offsets.shape != (robot.n_arm,):
            raise ValueError(f"joint_offsets_rad: expected ({robot.n_arm},), got shape {self.offsets.shape}")
        self.wheels = MecanumDrive(TrackConfig(base=mecanum_config_from_base(robot.base), control_period_s=period_s,
                                               seed=seed))
        self._ff_alpha = period_s / (feedforward_filter_s + period_s)
        self._last_target = world.arm_q() - self.offsets
        self._last_step = np.zeros(robot.n_arm)
        self._qd_ff = np.zeros(robot.n_arm)
        self._measured_wheels = np.zeros(4)
        self._door_contact_ok: tuple[str, ...] = ()
        self._state = self._sense(noisy=False)

    # -- RobotIO ---------------------------------------------------------------------------------
    def read(self) -> RobotState:
        return self._state

    def write(self, command: RobotCommand) -> None:
        w = self.world
        q = np.asarray(command.q_target_rad, dtype=float)
        step = q - self._last_target
        self._last_target = q.copy()
        # the servo's velocity feed-forward: a two-tap mean of the target's steps (zero gain at
        # the control rate's Nyquist frequency, where per-period IK jitter would otherwise be
        # amplified into a 50 Hz oscillation) low-passed once more
        qd = 0.5 * (step + self._last_step) / self.period_s
        self._last_step = step
        self._qd_ff = self._qd_ff + self._ff_alpha * (qd - self._qd_ff)
        drive = self.wheels.wheels(np.asarray(command.base_twist_M, dtype=float))
        self._measured_wheels = drive.measured_rad_s
        th = w.base_xytheta()[2]  # the plant moves the base in its true heading
        v = drive.ground_twist_M
        v_W = np.array([np.cos(th) * v[0] - np.sin(th) * v[1], np.sin(th) * v[0] + np.cos(th) * v[1], v[2]])
        w.command(q + self.offsets, v_W, command.gripper_width_m, command.grip_force_n, qd_arm=self._qd_ff)

    def wait(self) -> None:
        self.world.step(self.period_s)
        self.localiser.step(self._measured_wheels, self.period_s, self.world.base_xytheta())
        self._state = self._sense(noisy=True)

    def tool_load(self) -> ToolLoad:
        return ToolLoad(mass_kg=self.world.tool_mass_kg, com_S_m=self.world.tool_com_S())

    def set_localisation_mode(self, mode: str) -> None:
        if mode == "odometry":
            self.localiser.freeze()
        elif mode == "following":
            self.localiser.follow_filter_slowly()
        elif mode == "global":
            self.localiser.unfreeze()
        else:
            raise ValueError(f"mode: one of {LOCALISATION_MODES}, got {mode!r}")

    def allow_door_contact(self, parts: tuple[str, ...]) -> None:
        self._door_contact_ok = tuple(str(p) for p in parts)

    def stop(self, reason: str) -> None:
        """Hold the measured joints, zero twist, fingers open, for half a second (no monitors)."""
        w = self.world
        q_hold = self._state.q_rad
        for _ in range(int(round(0.5 / self.period_s))):
            w.command(q_hold + self.offsets, np.zeros(3), self.gripper_stroke_m, None)
            w.step(self.period_s)
        self._last_target, self._last_step, self._qd_ff = q_hold.copy(), np.zeros(self.robot.n_arm), \
            np.zeros(self.robot.n_arm)
        self._state = self._sense(noisy=False)

    # -- the experimenter's view -----------------------------------------------------------------
    def truth(self) -> dict:
        """What only the simulator knows, for the trial's record: base_xytheta (3,) true base pose,
        q (n,) true joint angles (offsets included) [rad], leaf_angle_rad, handle_position [rad or
        m], latched (0/1)."""
        w = self.world
        return dict(base_xytheta=w.base_xytheta(), q=w.arm_q(), leaf_angle_rad=w.leaf_angle(),
                    handle_position=w.handle_position(), latched=float(w.latched))

    def _sense(self, noisy: bool) -> RobotState:
        w, r = self.world, self.robot
        q_true = w.arm_q()
        f_S, t_S = w.wrench_raw(noisy=noisy)
        faults = []
        contact = forbidden_contact(w.contacts(), ALLOWED_LEAF_CONTACT + self._door_contact_ok)
        if contact is not None:
            faults.append(Fault("collision", contact.robot_part, contact.env))
        j = joint_at_limit(q_true, r.q_lower, r.q_upper)
        if j is not None:
            faults.append(Fault("joint_limit", r.arm_joint_names[j]))
        loc = self.localiser
        return RobotState(t_s=w.time_s, q_rad=q_true - self.offsets, qd_rad_s=w.arm_qd(),
                          effort_fraction=w.arm_torque_saturation(), force_S_n=f_S, torque_S_nm=t_S,
                          gripper_width_m=w.gripper_width_m(),
                          base=BasePoseEstimate(loc.estimate.copy(), loc.covariance.copy(), loc.updated_at_s),
                          faults=tuple(faults))
