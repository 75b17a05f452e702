"""The seam a real robot plugs into: what the executor reads from and sends to the robot, and
nothing else (see docs/physics.md, "What a real robot's driver must provide").

One control period (10 ms at the xArm's 100 Hz servo interface) is ``write(command)`` then
``wait()`` then ``read()``, as ros2_control's write → (sleep) → read. The executor keeps the
controller (IK, admittance, the base's pose PID, the monitors); the robot keeps what a driver
does itself: the servo loop and its interpolation, the wheels, the localisation, the arm's own
collision detection. :class:`pipeline.execution.mujoco_robot.MujocoRobot` is the simulated
robot; an xArm 7 + mecanum driver would be another implementation of :class:`RobotIO`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

__all__ = ["BasePoseEstimate", "Fault", "RobotState", "RobotCommand", "ToolLoad", "RobotIO",
           "LocalisationMode", "LOCALISATION_MODES"]

# global: the localiser's own estimate (odometry + LiDAR filter); odometry: from now on dead
# reckoning only, in a frame that does not jump while the hand works on the door; following:
# odometry drifting slowly towards the filter's estimate (bounded rate), while the base drives
LocalisationMode = Literal["global", "odometry", "following"]
LOCALISATION_MODES = ("global", "odometry", "following")


@dataclass(frozen=True)
class BasePoseEstimate:
    """Where the localisation believes the base is: xytheta (3,) [m, m, rad] of frame M in the
    map W; covariance (3, 3) [m², m², rad²] of its latest global fix; fix_t_s: robot-clock time of
    that fix [s]."""

    xytheta: np.ndarray
    covariance: np.ndarray
    fix_t_s: float


@dataclass(frozen=True)
class Fault:
    """A fault the robot's controller reports: kind "collision" (the arm's collision detection:
    ``part`` the link that hit, ``env`` what it hit when known — "walls", "leaf", "handle" — else
    "") or "joint_limit" (``part`` the joint's name)."""

    kind: Literal["collision", "joint_limit"]
    part: str
    env: str = ""


@dataclass(frozen=True)
class RobotState:
    """One reading, at the end of a control period.

    t_s: robot clock [s]; q_rad (n,): joint encoders in the controller's joint coordinates [rad];
    qd_rad_s (n,): joint velocities [rad/s]; effort_fraction (n,): |joint torque| / its limit [1]
    (1 = saturated); force_S_n (3,) [N], torque_S_nm (3,) [N·m]: the raw wrist F/T reading in the
    sensor frame S, what the flange exerts on the tool (tool weight included, no load removal);
    gripper_width_m: the fingers' opening [m]; base: the localisation's estimate; faults: what
    the controller reports this period (empty when all is well)."""

    t_s: float
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    effort_fraction: np.ndarray
    force_S_n: np.ndarray
    torque_S_nm: np.ndarray
    gripper_width_m: float
    base: BasePoseEstimate
    faults: tuple[Fault, ...] = ()


@dataclass(frozen=True)
class RobotCommand:
    """One period's command: q_target_rad (n,) joint position targets in the controller's
    coordinates [rad] (the servo interpolates towards them over the period); gripper_width_m: the
    fingers' target opening [m]; grip_force_n: the fingers' force cap [N]; base_twist_M (3,): the
    base's body twist (vx, vy, ω) in its own frame M [m/s, m/s, rad/s]."""

    q_target_rad: np.ndarray
    gripper_width_m: float
    grip_force_n: float
    base_twist_M: np.ndarray


@dataclass(frozen=True)
class ToolLoad:
    """What hangs beyond the wrist sensor: mass_kg [kg] and its centre com_S_m (3,) [m] in the
    sensor frame S (the xArm's set_tcp_load)."""

    mass_kg: float
    com_S_m: np.ndarray


class RobotIO(Protocol):
    """A mobile manipulator as the executor sees it (module doc). ``period_s``: the control
    period [s]; ``gripper_stroke_m``: the fingers' full opening [m]."""

    period_s: float
    gripper_stroke_m: float

    def read(self) -> RobotState:
        """The latest reading (no side effects: twice in a period gives the same)."""

    def write(self, command: RobotCommand) -> None:
        """Send this period's command (the last one written before :meth:`wait` counts)."""

    def wait(self) -> None:
        """Until the next period: the simulation steps its physics, a real robot sleeps to the tick."""

    def tool_load(self) -> ToolLoad:
        """The tool's load beyond the wrist sensor (for removing its weight from the wrench)."""

    def set_localisation_mode(self, mode: LocalisationMode) -> None:
        """How the base estimate is made from now on (see :data:`LocalisationMode`)."""

    def allow_door_contact(self, parts: tuple[str, ...]) -> None:
        """From now on the robot's ``parts`` (its links' names) may touch the door without a
        collision fault: the base's side holding a leaf open in a pass. A real driver maps it to
        its base bumpers' setting (the arm's own collision detection stays on)."""

    def stop(self, reason: str) -> None:
        """Stop: hold the arm where it is, base twist zero, open the gripper; returns once the
        robot is at rest. ``reason`` is for the robot's log."""
