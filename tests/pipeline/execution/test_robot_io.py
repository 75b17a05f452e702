"""The seam a real robot plugs into (pipeline.execution.robot_io): the executor opens a door on a
second robot that is not MuJoCo — a kinematic one that follows its joint targets exactly, moves
its base by the commanded body twist, and feels the door as a spring — through the interface's
members alone, and its module reaches no simulator."""

import ast
import inspect

import numpy as np
import pytest

import pipeline.execution.executor as executor_module
from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.execution.executor import Executor, ExecutorConfig
from pipeline.execution.localiser import Localiser
from pipeline.execution.monitors import joint_at_limit
from pipeline.execution.mujoco_robot import MujocoRobot
from pipeline.execution.robot_io import (LOCALISATION_MODES, BasePoseEstimate, Fault, RobotCommand, RobotIO,
                                         RobotState, ToolLoad)
from pipeline.execution.trial import make_trial_case, trial_seed
from pipeline.physics.dynamics import nominal_door_dynamics
from pipeline.physics.world import build_world
from pipeline.planning.door_plan import plan_door_opening
from pipeline.robot.model import load_default_robot

INDEX = 0  # a lever on a pull door (as tests/pipeline/execution/test_executor_stops.py)
SEAM = {name for name in dir(RobotIO) if not name.startswith("_")} | set(RobotIO.__annotations__)


class KinematicRobot:
    """A RobotIO without physics: joints at their targets at once, the base moved by the
    commanded twist in its own heading (localisation exact), fingers closing at 0.2 m/s and
    stopping on the handle's diameter when the hand is at the handle. Once held, the leaf turns
    with the hand about the door's true hinge; the hand feels a spring of ``stiffness_n_per_m``
    pulling it back onto the leaf's arc, the lever's return spring ``lever_n_per_m`` against its
    turn (the hand lowered from where it grasped) and a closer of ``closer_n_per_rad`` against
    opening."""

    period_s = 0.01
    gripper_stroke_m = 0.085

    def __init__(self, robot, door, face, base_xytheta, q, stiffness_n_per_m=2000.0, lever_n_per_m=300.0,
                 closer_n_per_rad=8.0):
        self.robot, self.door = robot, door
        self.handle = door.handle_on(face)
        self.p_WH = (door.X_WD @ np.asarray(self.handle.X_DH, dtype=float))[:3, 3]
        self.diameter_m = 2.0 * self.handle.radius
        self.sign = 1.0 if door.swing == "ccw" else -1.0
        self.k, self.k_lever, self.closer = stiffness_n_per_m, lever_n_per_m, closer_n_per_rad
        self.t, self.base, self.q = 0.0, np.asarray(base_xytheta, float).copy(), np.asarray(q, float).copy()
        self.width, self.command = self.gripper_stroke_m, None
        self.grasp_p_W = None
        self.leaf_angle_rad = 0.0  # the experimenter's view: the test reads it, the executor cannot
        self.modes: list[str] = []
        self.stopped = ""

    def read(self) -> RobotState:
        X_WS, X_WE = self.robot.frame_poses(self.base, self.q, (self.robot.flange_frame, self.robot.ee_frame))
        f_env_W = self._door_force_W(X_WE[:3, 3])
        faults = ()
        j = joint_at_limit(self.q, self.robot.q_lower, self.robot.q_upper)
        if j is not None:
            faults = (Fault("joint_limit", self.robot.arm_joint_names[j]),)
        # a massless tool: the flange holds the environment's force off the hand, felt in S
        return RobotState(t_s=self.t, q_rad=self.q.copy(), qd_rad_s=np.zeros(self.robot.n_arm),
                          effort_fraction=np.zeros(self.robot.n_arm), force_S_n=-(X_WS[:3, :3].T @ f_env_W),
                          torque_S_nm=np.zeros(3), gripper_width_m=self.width,
                          base=BasePoseEstimate(self.base.copy(), np.zeros((3, 3)), self.t), faults=faults)

    def write(self, command: RobotCommand) -> None:
        self.command = command

    def wait(self) -> None:
        c, dt = self.command, self.period_s
        self.q = np.asarray(c.q_target_rad, dtype=float).copy()
        th = self.base[2]
        v = np.asarray(c.base_twist_M, dtype=float)
        self.base = self.base + dt * np.array([np.cos(th) * v[0] - np.sin(th) * v[1],
                                               np.sin(th) * v[0] + np.cos(th) * v[1], v[2]])
        p_WE = self.robot.ee_pose(self.base, self.q)[:3, 3]
        floor = 0.0
        if np.linalg.norm(p_WE - self.p_WH) < 0.12 or self.grasp_p_W is not None:
            floor = self.diameter_m  # the fingers stop on the handle
        target = float(np.clip(c.gripper_width_m, floor, self.gripper_stroke_m))
        self.width += float(np.clip(target - self.width, -0.2 * dt, 0.2 * dt))
        held = floor > 0.0 and self.width <= self.diameter_m + 1e-9
        if held and self.grasp_p_W is None:
            self.grasp_p_W = p_WE.copy()
        elif not held and c.gripper_width_m > self.diameter_m:
            self.grasp_p_W = None  # let go
        if self.grasp_p_W is not None:
            self.leaf_angle_rad = max(self.leaf_angle_rad, self._angle(p_WE))
        self.t += dt

    def tool_load(self) -> ToolLoad:
        return ToolLoad(mass_kg=0.0, com_S_m=np.zeros(3))

    def set_localisation_mode(self, mode: str) -> None:
        assert mode in LOCALISATION_MODES, mode
        self.modes.append(mode)

    def stop(self, reason: str) -> None:
        self.stopped = reason
        self.t += 0.5

    def _angle(self, p_W: np.ndarray) -> float:
        c = self.door.X_WD[:2, 3]  # D's origin is on the hinge axis
        a, b = self.grasp_p_W[:2] - c, p_W[:2] - c
        return float(self.sign * np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b))

    def _door_force_W(self, p_WE: np.ndarray) -> np.ndarray:
        if self.grasp_p_W is None:
            return np.zeros(3)
        c = self.door.X_WD[:2, 3]
        r0 = float(np.linalg.norm(self.grasp_p_W[:2] - c))
        d = p_WE[:2] - c
        r = float(np.linalg.norm(d))
        radial = d / r
        tangent = self.sign * np.array([-radial[1], radial[0]])  # the opening direction
        f_xy = -self.k * (r - r0) * radial - self.closer * max(self._angle(p_WE), 0.0) * tangent
        f_z = -self.k_lever * (p_WE[2] - self.grasp_p_W[2])
        return np.array([f_xy[0], f_xy[1], f_z])


class OnlyTheSeam:
    """Hands the executor the robot with nothing but RobotIO's members reachable; logs each use."""

    def __init__(self, inner):
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "used", set())

    def __getattr__(self, name):
        if name not in SEAM:
            raise AttributeError(f"the executor reached past the robot interface: {name!r}")
        self.used.add(name)
        return getattr(self._inner, name)


@pytest.fixture(scope="module")
def opened():
    robot = load_default_robot()
    case = make_trial_case(INDEX, trial_seed(0, INDEX))
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    assert plan.ok, plan.reason
    kin = KinematicRobot(robot, case.door, case.face, case.start_xytheta, robot.tuck_q)
    io = OnlyTheSeam(kin)
    ex = Executor(io, robot, plan, case.door, ExecutorConfig(), seed=0)
    outcome = ex.run()
    return kin, io, ex, outcome, plan


def test_the_executor_opens_the_door_on_a_kinematic_robot_through_the_interface_alone(opened):
    kin, io, ex, outcome, plan = opened
    assert outcome.ok, outcome.cause
    assert not kin.stopped
    # the leaf the spring door swung reached the plan's aim, judged here by the test, not the executor
    aim = plan.aim_angle_rad if plan.aim_angle_rad is not None else plan.opening_angle_rad
    assert kin.leaf_angle_rad >= aim - np.deg2rad(5.0), np.rad2deg(kin.leaf_angle_rad)
    # the spring door pushed back on the hand, and the guarded motion kept it below the pause force
    assert 5.0 < outcome.peak_force_n < ExecutorConfig().pause_force_n, outcome.peak_force_n
    # hand-eye work in odometry, the swing following the filter slowly, then global again
    assert kin.modes[:2] == ["odometry", "following"] and kin.modes[-1] == "global"
    assert {"read", "write", "wait", "tool_load", "set_localisation_mode", "period_s"} <= io.used
    phases = list(dict.fromkeys(ex.record.build().phase))
    assert phases.index("grasp") < phases.index("swing") < phases.index("release")
    # no truth probe: the record's true fields are unknown, the robot's own are filled
    record = ex.record.build()
    assert np.isnan(record.arrays["leaf_angle_rad"]).all()
    assert np.isfinite(record.arrays["force_W"]).all() and np.isfinite(record.arrays["q_command"]).all()


def test_a_collision_fault_stops_the_executor_and_the_robot():
    robot = load_default_robot()
    case = make_trial_case(INDEX, trial_seed(0, INDEX))
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    kin = KinematicRobot(robot, case.door, case.face, case.start_xytheta, robot.tuck_q)
    read = kin.read
    kin.read = lambda: (lambda s: s if s.t_s < 1.0 else RobotState(**{**s.__dict__, "faults": (
        Fault("collision", "link3", ""),)}))(read())
    outcome = Executor(kin, robot, plan, case.door, ExecutorConfig(), seed=0).run()
    assert not outcome.ok and outcome.cause == "collision with the door (link3 on the door)", outcome.cause
    assert outcome.leaf_contact == ("link3",) and kin.stopped == outcome.cause
    assert outcome.sim_time_s == pytest.approx(1.0 + 0.5, abs=0.02)


def test_the_executor_module_reaches_no_simulator():
    tree = ast.parse(inspect.getsource(executor_module))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | \
        {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not [m for m in imported if m and (m.startswith("pipeline.physics") or m.startswith("mujoco"))], imported
    assert "pipeline.execution.localiser" not in imported  # the localisation is the robot's
    attributes = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not attributes & {"world", "leaf_angle_rad", "contacts", "base_xytheta_true", "localiser"}, attributes


def test_a_robot_on_another_control_period_or_an_unknown_localisation_mode_is_refused():
    robot = load_default_robot()
    case = make_trial_case(INDEX, trial_seed(0, INDEX))
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    slow = KinematicRobot(robot, case.door, case.face, case.start_xytheta, robot.tuck_q)
    slow.period_s = 0.02
    with pytest.raises(ValueError, match="control period"):
        Executor(slow, robot, plan, case.door, ExecutorConfig())
    world = build_world(robot, case.door, nominal_door_dynamics(case.door, case.door.handle_on(case.face).type),
                        case.occupancy, case.start_xytheta[:2], face=case.face)
    world.reset(case.start_xytheta, robot.tuck_q)
    sim = MujocoRobot(world, robot, Localiser(case.occupancy, mecanum_config_from_base(robot.base),
                                              case.start_xytheta), np.zeros(robot.n_arm))
    with pytest.raises(ValueError, match="mode"):
        sim.set_localisation_mode("gps")
    with pytest.raises(ValueError, match="joint_offsets_rad"):
        MujocoRobot(world, robot, sim.localiser, np.zeros(3))
    # at rest in free space: the encoders read the joints, no fault, the hand feels only noise
    s = sim.read()
    np.testing.assert_allclose(s.q_rad, robot.tuck_q, atol=1e-9)
    assert s.faults == () and s.gripper_width_m == pytest.approx(sim.gripper_stroke_m, abs=1e-3)
