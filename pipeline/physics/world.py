"""A MuJoCo world for one door-opening trial: the robot (from its URDF), the door (leaf, handles,
latch, closer, stops), its frame and the map's walls near it, and the mechanisms a hinge joint
alone does not have (the latch's release and re-engagement, the pull bar's catch).

``PhysicsWorld`` is the plant: it takes the commands a real robot takes (arm joint position
targets, a planar base velocity, a gripper width and force) and gives back what its sensors and
the experimenter can read (joint angles, the base pose, the wrist wrench, the gripper width, the
leaf and handle angles, contacts). It knows nothing about plans.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.physics.door_mechanics import DoorMechanics
from pipeline.physics.dressing import SceneDressing, add_dressing
from pipeline.physics.door_mjcf import HINGE, LATCH, DoorPhysicsConfig, add_door, add_walls, handle_joint_name
from pipeline.physics.dynamics import DoorDynamics
from pipeline.physics.render import add_render_assets
from pipeline.physics.robot_mjcf import ARM_ACTUATOR_PREFIX, RobotPhysicsConfig, robot_spec
from pipeline.robot.model import RobotModel

__all__ = ["PhysicsConfig", "PhysicsWorld", "Contact", "build_world"]


@dataclass(frozen=True)
class PhysicsConfig:
    """timestep_s: physics step [s]; relatch_angle_rad: a free leaf closer to shut than this
    [rad], with its handle at rest, is caught by the latch again (a pull bar's catch only after the
    leaf has opened past catch_rearm_rad [rad] since it let go); ft_force_noise_n [N],
    ft_torque_noise_nm [N·m]: 1-σ white noise of the wrist sensor; impratio: MuJoCo's friction-to-
    normal impedance ratio (≥ 1, higher holds grasps better); robot, door: their settings;
    seed: the sensor noise."""

    timestep_s: float = 0.0025
    relatch_angle_rad: float = float(np.deg2rad(0.5))
    catch_rearm_rad: float = float(np.deg2rad(2.0))
    ft_force_noise_n: float = 0.3
    ft_torque_noise_nm: float = 0.02
    impratio: float = 10.0
    noslip_iterations: int = 2
    robot: RobotPhysicsConfig = field(default_factory=RobotPhysicsConfig)
    door: DoorPhysicsConfig = field(default_factory=DoorPhysicsConfig)
    seed: int = 0


@dataclass(frozen=True)
class Contact:
    """A robot part touching the environment: ``robot_part`` (body name), ``env`` (walls | leaf |
    handle), ``force_n`` the normal force [N]."""

    robot_part: str
    env: str
    force_n: float


def build_world(robot: RobotModel, door: DoorSpec, dynamics: DoorDynamics, occupancy: OccupancyMap | None,
                start_xy: np.ndarray, config: PhysicsConfig = PhysicsConfig(), face: str | None = None,
                dressing: SceneDressing | None = None) -> "PhysicsWorld":
    """Compile the robot, ``door`` with ``dynamics``, its frame and the walls of ``occupancy``
    within reach of the door and ``start_xy`` (2,) [m] into a ready world. ``face``: the handle
    the robot will open (its type sets the latch mechanism; default: the spec's first);
    ``dressing``: what stands and hangs around the door (pipeline.physics.dressing; None: a plain
    door). ``occupancy`` is the map of the walls alone: furniture comes from the dressing."""
    spec = robot_spec(robot, config.robot)
    spec.option.timestep = config.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = config.impratio
    spec.option.noslip_iterations = config.noslip_iterations
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    add_door(spec, door, dynamics, config.door)
    n_walls = add_walls(spec, door, occupancy, np.asarray(start_xy, dtype=float), config.door)
    add_render_assets(spec, np.asarray(door.X_WD)[:2, 3])  # visual only: the camera's textures, floor, light
    if dressing is not None:
        add_dressing(spec, door, dressing)
    model = spec.compile()
    world = PhysicsWorld(model, robot, door, dynamics, config, n_walls, face)
    world.dressing = dressing
    return world


class PhysicsWorld:
    """The simulated robot and door. Time advances only through :meth:`step`."""

    def __init__(self, model: mujoco.MjModel, robot: RobotModel, door: DoorSpec, dynamics: DoorDynamics,
                 config: PhysicsConfig, n_walls: int = 0, face: str | None = None):
        self.model, self.data = model, mujoco.MjData(model)
        self.robot, self.door, self.dynamics, self.config = robot, door, dynamics, config
        self.n_walls = n_walls
        self.dressing: SceneDressing | None = None  # set by build_world
        self.rng = np.random.default_rng(config.seed)
        m = model
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        aid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)  # noqa: E731
        self._base_q = np.array([m.jnt_qposadr[jid(n)] for n in ("base_x", "base_y", "base_yaw")])
        self._base_v = np.array([m.jnt_dofadr[jid(n)] for n in ("base_x", "base_y", "base_yaw")])
        self._base_act = np.array([aid(f"drive_{n}") for n in ("base_x", "base_y", "base_yaw")])
        arm_j = [jid(n) for n in robot.arm_joint_names]
        self._arm_q = m.jnt_qposadr[arm_j]
        self._arm_v = m.jnt_dofadr[arm_j]
        self._arm_act = np.array([aid(ARM_ACTUATOR_PREFIX + n) for n in robot.arm_joint_names])
        self._kp = m.actuator_gainprm[self._arm_act, 0].copy()
        self._kv_over_kp = -m.actuator_biasprm[self._arm_act, 2] / self._kp
        self._ki = self._kp * config.robot.arm_integral_per_s
        self._torque_limit = m.actuator_forcerange[self._arm_act, 1].copy()
        self._integral = np.zeros(len(self._arm_act))
        self._integral_on = bool(np.any(self._ki > 0))
        self._finger_q = np.array([m.jnt_qposadr[jid(f"{s}_slide")] for s in ("finger_left", "finger_right")])
        self._finger_act = aid("gripper_servo")
        self._stroke = config.robot.gripper_stroke_m
        self._hinge_q = m.jnt_qposadr[jid(HINGE)]
        self._hinge_v = m.jnt_dofadr[jid(HINGE)]
        self._handle_q, handle_dofs = {}, []
        for h in door.handles:
            j = jid(handle_joint_name(h.face))
            if j >= 0:
                self._handle_q[h.face] = m.jnt_qposadr[j]
                handle_dofs.append(m.jnt_dofadr[j])
        # the standard profile's per-step mechanics; a gentle door has none and runs as it always did
        self.mechanics = (DoorMechanics(m, dynamics, self._hinge_v, handle_dofs, door.width)
                          if dynamics.has_mechanics else None)
        opened = door.handle_on(face) if face is not None else (door.handles[0] if door.handles else None)
        if face is not None and opened is None:
            raise ValueError(f"face: door {door.name!r} has no handle on face {face!r}")
        self.opened_handle = opened
        self.handle_type = opened.type if opened is not None else "pull_bar"
        self._latch = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, LATCH)
        s_f = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")
        s_t = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")
        self._ft_adr = (m.sensor_adr[s_f], m.sensor_adr[s_t])
        self._ft_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft_sensor")
        self._tcp_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"site_{robot.ee_frame}")
        self._cam_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"site_{robot.camera_frame}")
        ft_body = m.site_bodyid[self._ft_site]
        subtree = [b for b in range(m.nbody) if self._in_subtree(b, ft_body)]
        # the tool load a real controller is told (xArm set_tcp_load): mass and centre in the sensor frame
        self.tool_mass_kg = float(m.body_mass[subtree].sum())
        self._tool_bodies = np.array(subtree)
        self._tool_com_S: np.ndarray | None = None
        # geom classes for contact reports
        self._robot_geom = np.zeros(m.ngeom, dtype=bool)
        self._env_class = np.full(m.ngeom, "", dtype=object)
        robot_bodies = set(range(m.nbody)) - {0}
        door_root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "door_frame")
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            b = m.geom_bodyid[g]
            if name.startswith(("wall_", "jamb_", "frame_", "dress_")):  # dress_: cabinets, racks, a door stop
                self._env_class[g] = "walls"
            elif name == "leaf_panel":
                self._env_class[g] = "leaf"
            elif name.startswith("handle_"):
                self._env_class[g] = "handle"
            elif b in robot_bodies and not self._in_subtree(b, door_root):
                self._robot_geom[g] = True
        self._body_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(m.nbody)]
        self._arm_cmd = np.zeros(robot.n_arm)
        self.latched = True
        self.latch_disabled = False
        self.latch_released_at_s: float | None = None
        self._opened_since_release = False

    def _in_subtree(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = self.model.body_parentid[body]
        return root == 0

    # -- set-up --------------------------------------------------------------------------------
    def reset(self, base_xytheta: np.ndarray, q: np.ndarray) -> None:
        """Robot at rest at ``base_xytheta`` (3,) with arm joints ``q`` (n_arm,), gripper open,
        door closed and latched."""
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        d.qpos[self._base_q] = np.asarray(base_xytheta, dtype=float)
        d.qpos[self._arm_q] = np.asarray(q, dtype=float)
        self._arm_cmd = np.asarray(q, dtype=float).copy()
        self._integral = np.zeros(len(self._arm_act))
        d.ctrl[self._arm_act] = self._arm_cmd
        d.ctrl[self._finger_act] = 0.0
        d.eq_active[self._latch] = 0 if self.latch_disabled else 1
        self.latched, self.latch_released_at_s = not self.latch_disabled, None
        mujoco.mj_forward(self.model, d)

    # -- commands ------------------------------------------------------------------------------
    def command(self, q_arm: np.ndarray, base_velocity_W: np.ndarray, gripper_width_m: float | None = None,
                grip_force_n: float | None = None, qd_arm: np.ndarray | None = None) -> None:
        """Arm joint position targets (n_arm,) [rad] and, optionally, their rate (n_arm,) [rad/s]
        (the servo's velocity feed-forward: torque = kp (q* − q) + kv (q̇* − q̇)); planar base
        velocity in W (vx, vy, ω) [m/s, m/s, rad/s]; optionally a gripper width target [m] and
        finger force cap [N]."""
        q_arm = np.asarray(q_arm, dtype=float)
        if qd_arm is not None:  # a position servo with damping on q̇ takes q* + (kv/kp) q̇* for it
            q_arm = q_arm + self._kv_over_kp * np.asarray(qd_arm, dtype=float)
        self._arm_target = q_arm
        self.data.ctrl[self._base_act] = np.asarray(base_velocity_W, dtype=float)
        if gripper_width_m is not None:
            closure = np.clip((self._stroke - float(gripper_width_m)) / 2.0, 0.0, self._stroke / 2.0)
            self.data.ctrl[self._finger_act] = closure
        if grip_force_n is not None:
            f = 2.0 * float(grip_force_n)  # see robot_mjcf: the tendon halves it at each finger
            self.model.actuator_forcerange[self._finger_act] = [-f, f]

    def step(self, duration_s: float) -> None:
        """Advance by ``duration_s`` (a whole number of physics steps), the arm's position targets
        ramping linearly from the last command to the new one (as the xArm's servo interpolates)."""
        dt = self.model.opt.timestep
        n = max(1, int(round(duration_s / dt)))
        start = self._arm_cmd
        target = getattr(self, "_arm_target", start)
        d, model = self.data, self.model
        delta = target - start
        integral = self._integral_on
        ctrl, qpos, arm_act, arm_q = d.ctrl, d.qpos, self._arm_act, self._arm_q
        lo, hi = -self._torque_limit, self._torque_limit
        mech, hinge_q, hinge_v = self.mechanics, self._hinge_q, self._hinge_v
        for k in range(1, n + 1):  # runs at the physics rate: ufuncs, not np.clip's wrapper
            goal = start + delta * (k / n)
            if integral:  # PI-D servo: the error's integral added to the P-D actuator's target,
                # bounded so it never asks for more than the torque limit
                self._integral = np.minimum(np.maximum(self._integral + self._ki * (goal - qpos[arm_q]) * dt, lo), hi)
                goal = goal + self._integral / self._kp
            ctrl[arm_act] = goal
            if mech is not None:
                bolt_in = self.latched and mech.bind_per_nm > 0.0
                mech.apply(d, float(qpos[hinge_q]), float(d.qvel[hinge_v]), bolt_in,
                           self._latch_torque_nm() if bolt_in else 0.0)
            mujoco.mj_step(model, d)
        self._arm_cmd = target.copy()
        self._update_latch()

    # -- mechanisms ----------------------------------------------------------------------------
    def _latch_torque_nm(self) -> float:
        """Torque [N·m] the engaged latch exerts against opening (≥ 0)."""
        d = self.data
        rows = np.flatnonzero((d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id == self._latch))
        if rows.size == 0:
            return 0.0
        J = d.efc_J.reshape(d.nefc, self.model.nv)
        return float(max(0.0, -np.sum(d.efc_force[rows] * J[rows, self._hinge_v])))

    def disable_latch(self) -> None:
        """Take the latch out of the door (a latch taped back, a hold-open): the leaf is free and
        stays free when it comes back shut."""
        self.latch_disabled, self.latched = True, False
        self.data.eq_active[self._latch] = 0

    def _update_latch(self) -> None:
        if self.latch_disabled:
            return
        dyn = self.dynamics
        beta = self.handle_position()
        if self.latched:
            if dyn.locked:  # a locked bolt or a deadbolt: nothing the handle does frees the leaf
                release = False
            elif self.handle_type == "pull_bar":
                arm = self._pull_bar_lever_arm_m()
                release = self._latch_torque_nm() > dyn.catch_force_n * arm
            else:
                release = beta >= dyn.latch_release
            if release:
                self.latched, self._opened_since_release = False, False
                self.latch_released_at_s = float(self.data.time)
                self.data.eq_active[self._latch] = 0
        else:
            phi = self.leaf_angle()
            self._opened_since_release = self._opened_since_release or phi > self.config.catch_rearm_rad
            # a bolt springs back into the strike as soon as the handle lets go of it; a catch
            # takes the leaf again only when it comes back shut
            bolt_back = self.handle_type != "pull_bar" and beta < dyn.latch_release
            catch_back = self.handle_type == "pull_bar" and self._opened_since_release
            # a bolt let go before the leaf cleared the strike (strike_hold_rad) drops back in
            relatch = max(self.config.relatch_angle_rad, dyn.strike_hold_rad) if bolt_back else self.config.relatch_angle_rad
            if phi < relatch and (bolt_back or catch_back):
                self.latched = True
                self.data.eq_active[self._latch] = 1

    def _pull_bar_lever_arm_m(self) -> float:
        return float(np.hypot(*np.asarray(self.opened_handle.X_DH)[:2, 3]))

    # -- readings ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def base_xytheta(self) -> np.ndarray:
        """True base pose (3,) [m, m, rad] (what no robot sensor reads directly)."""
        p = self.data.qpos[self._base_q].copy()
        p[2] = (p[2] + np.pi) % (2 * np.pi) - np.pi
        return p

    def base_velocity_W(self) -> np.ndarray:
        return self.data.qvel[self._base_v].copy()

    def arm_q(self) -> np.ndarray:
        return self.data.qpos[self._arm_q].copy()

    def arm_qd(self) -> np.ndarray:
        return self.data.qvel[self._arm_v].copy()

    def arm_torque_saturation(self) -> np.ndarray:
        """(n_arm,) actuator force over its limit [1] (1 = saturated)."""
        lim = self.model.actuator_forcerange[self._arm_act, 1]
        return np.abs(self.data.actuator_force[self._arm_act]) / lim

    def gripper_width_m(self) -> float:
        return float(self._stroke - self.data.qpos[self._finger_q].sum())

    def leaf_angle(self) -> float:
        """Opening angle of the leaf [rad] (0 closed, positive open, either swing)."""
        return float(self.data.qpos[self._hinge_q])

    def leaf_rate(self) -> float:
        return float(self.data.qvel[self._hinge_v])

    def handle_position(self) -> float:
        """The handle's turn [rad] (push bar: depression [m]; pull bar: 0), the larger of both faces."""
        if not self._handle_q:
            return 0.0
        return float(max(self.data.qpos[a] for a in self._handle_q.values()))

    def site_pose(self, site: int) -> np.ndarray:
        X = np.eye(4)
        X[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        X[:3, 3] = self.data.site_xpos[site]
        return X

    def tcp_pose(self) -> np.ndarray:
        """True X_WE (4, 4)."""
        return self.site_pose(self._tcp_site)

    def camera_pose(self) -> np.ndarray:
        """True X_WC (4, 4) of the colour optical frame (mount errors are the caller's)."""
        return self.site_pose(self._cam_site)

    def ft_sensor_pose(self) -> np.ndarray:
        return self.site_pose(self._ft_site)

    def wrench_raw(self, noisy: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The wrist sensor's reading in its own frame S: force (3,) [N] and torque (3,) [N·m] that
        the flange exerts on the tool (tool weight and contact forces included), with noise
        (``noisy=False``: without, drawing nothing from the noise stream)."""
        fa, ta = self._ft_adr
        if not noisy:
            return self.data.sensordata[fa:fa + 3].copy(), self.data.sensordata[ta:ta + 3].copy()
        f = self.data.sensordata[fa:fa + 3] + self.config.ft_force_noise_n * self.rng.standard_normal(3)
        t = self.data.sensordata[ta:ta + 3] + self.config.ft_torque_noise_nm * self.rng.standard_normal(3)
        return f.copy(), t.copy()

    def tool_com_S(self) -> np.ndarray:
        """Centre of mass (3,) [m] of everything beyond the sensor, in the sensor frame (fingers
        open; the fingers' 0.1 kg moving 4 cm shifts it by under 5 mm, as on a real tool)."""
        if self._tool_com_S is None:
            d = self.data
            masses = self.model.body_mass[self._tool_bodies]
            com_W = (d.xipos[self._tool_bodies] * masses[:, None]).sum(axis=0) / max(masses.sum(), 1e-9)
            X = self.ft_sensor_pose()
            self._tool_com_S = X[:3, :3].T @ (com_W - X[:3, 3])
        return self._tool_com_S

    def contacts(self, ignore_bodies: tuple[str, ...] = ()) -> list[Contact]:
        """Robot–environment contacts now, except those of robot bodies in ``ignore_bodies``
        (e.g. the fingers on the handle)."""
        d = self.data
        out = []
        if d.ncon == 0:
            return out
        geoms = d.contact.geom.reshape(-1, 2)
        robot = self._robot_geom[geoms]
        mixed = np.flatnonzero(robot[:, 0] != robot[:, 1])
        force = np.zeros(6)
        for i in mixed:  # a handful of contacts at most
            g1, g2 = geoms[i]
            rg, eg = (g1, g2) if robot[i, 0] else (g2, g1)
            env = self._env_class[eg]
            part = self._body_names[self.model.geom_bodyid[rg]]
            if not env or part in ignore_bodies:
                continue
            mujoco.mj_contactForce(self.model, d, i, force)
            out.append(Contact(part, env, float(abs(force[0]))))
        return out
