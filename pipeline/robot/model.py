"""Robot model: a URDF (the robot is data) plus a small YAML naming its frames and limits.

The mobile base enters as a pinocchio planar root joint, so one configuration holds the base pose
and the arm joints. Public coordinates are ``base_xytheta (3,)`` [m, m, rad] (pose of M in W)
and ``q (n_arm,)`` [rad]; pinocchio's own configuration ``(x, y, cos θ, sin θ, q...)`` stays
inside this module and :mod:`pipeline.robot.kinematics`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import yaml

from pipeline.geometry.se3 import make_transform, rot_z, rpy_to_rotation

__all__ = [
    "BaseSpec",
    "RobotModel",
    "load_default_robot",
    "DEFAULT_URDF",
    "planar_to_transform",
    "transform_to_planar",
]

DEFAULT_URDF = Path(__file__).parent / "urdf" / "xarm7_mecanum.urdf"


def planar_to_transform(base_xytheta: np.ndarray) -> np.ndarray:
    """Base pose (x, y, θ) [m, m, rad] -> X_WM (4, 4) on the floor (z = 0)."""
    x, y, theta = np.asarray(base_xytheta, dtype=float).reshape(3)
    return make_transform(rot_z(theta), [x, y, 0.0])


def transform_to_planar(X_WM: np.ndarray) -> np.ndarray:
    """X_WM (4, 4) -> (x, y, θ): its floor projection and heading."""
    X_WM = np.asarray(X_WM, dtype=float)
    return np.array([X_WM[0, 3], X_WM[1, 3], np.arctan2(X_WM[1, 0], X_WM[0, 0])])


@dataclass(frozen=True)
class BaseSpec:
    """Mecanum base data. footprint_m: (length along x, width along y) [m], centred on M;
    wheel_radius_m, lx_m (half wheelbase), ly_m (half track) [m]; speed caps [m/s], [rad/s];
    acceleration caps [m/s²] (of the planar speed), [rad/s²]."""

    footprint_m: tuple[float, float]
    wheel_radius_m: float
    lx_m: float
    ly_m: float
    max_linear_speed_mps: float
    max_angular_speed_radps: float
    max_linear_accel_mps2: float = 0.5
    max_angular_accel_radps2: float = 1.0


def _require(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise ValueError(f"{where}{key}: missing in the robot YAML")
    return d[key]


class RobotModel:
    """A mobile manipulator loaded from URDF + YAML.

    Attributes: ``model``/``data`` (pinocchio, planar root joint), ``geom_model`` (collision
    primitives from the URDF), ``arm_joint_names``, ``n_arm``, frame names ``ee_frame``,
    ``camera_frame``, ``base_frame``, ``flange_frame``, ``arm_base_frame``; limits
    ``q_lower``/``q_upper`` (n_arm,) [rad], ``v_max`` (n_arm,) [rad/s], ``a_max`` (n_arm,) [rad/s²]; ``base``: BaseSpec;
    ``posture_q``, ``tuck_q``, ``pass_tuck_q`` (the arm folded behind the base's front edge, while
    the base pushes a leaf) (n_arm,) [rad]; ``X_HE`` (4, 4) grasp offset; ``pre_grasp_distance_m``.
    """

    def __init__(self, urdf_path: str | Path, config: dict):
        urdf_path = Path(urdf_path)
        if not urdf_path.is_file():
            raise ValueError(f"urdf_path: no such file {urdf_path}")
        self.urdf_path = str(urdf_path)
        self.config = config
        self.model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelPlanar())
        self._local = threading.local()  # pinocchio Data is scratch space: one per thread
        self.geom_model = pin.buildGeomFromUrdf(self.model, str(urdf_path), pin.GeometryType.COLLISION)

        names = list(self.model.names)
        self.arm_joint_names = tuple(_require(config, "arm_joints", ""))
        for j in self.arm_joint_names:
            if j not in names:
                raise ValueError(f"arm_joints: joint {j!r} is not a movable joint of {urdf_path.name}")
        self.n_arm = len(self.arm_joint_names)
        if self.model.nq != 4 + self.n_arm:
            raise ValueError(f"arm_joints: the URDF has {self.model.nq - 4} movable joints, the YAML names "
                             f"{self.n_arm}; list every revolute joint")
        joint_ids = [self.model.getJointId(j) for j in self.arm_joint_names]
        if joint_ids != sorted(joint_ids):
            raise ValueError("arm_joints: list the joints from base to tip")
        self._idx_q = np.array([self.model.joints[i].idx_q for i in joint_ids])
        self._idx_v = np.array([self.model.joints[i].idx_v for i in joint_ids])

        for key in ("base_frame", "ee_frame", "camera_frame", "flange_frame", "arm_base_frame"):
            frame = _require(config, key, "")
            if not self.model.existFrame(frame):
                raise ValueError(f"{key}: frame {frame!r} not in {urdf_path.name}")
            setattr(self, key, frame)
        self.camera_mount = config.get("camera_mount", self.flange_frame)
        self.ee_frame_id = self.model.getFrameId(self.ee_frame)
        self.camera_frame_id = self.model.getFrameId(self.camera_frame)

        lower = np.asarray(self.model.lowerPositionLimit)[self._idx_q]
        upper = np.asarray(self.model.upperPositionLimit)[self._idx_q]
        arm = config.get("arm", {})
        vcap = float(arm.get("max_joint_speed_radps", np.inf))
        v_urdf = np.asarray(self.model.velocityLimit)[self._idx_v]
        self.q_lower, self.q_upper = lower.copy(), upper.copy()
        self.v_max = np.minimum(np.where(v_urdf > 0, v_urdf, vcap), vcap)
        if not np.all(np.isfinite(self.v_max)) or np.any(self.v_max <= 0):
            raise ValueError("arm.max_joint_speed_radps: needed when the URDF gives no joint velocity limits")
        self.a_max = np.full(self.n_arm, float(arm.get("max_joint_accel_radps2", 6.0)))
        if not np.all(np.isfinite(self.a_max)) or np.any(self.a_max <= 0):
            raise ValueError("arm.max_joint_accel_radps2: must be finite and > 0")
        self.posture_q = self._arm_vector(arm.get("posture_q", np.zeros(self.n_arm)), "arm.posture_q")
        self.tuck_q = self._arm_vector(arm.get("tuck_q", self.posture_q), "arm.tuck_q")
        self.pass_tuck_q = self._arm_vector(arm.get("pass_tuck_q", self.tuck_q), "arm.pass_tuck_q")

        b = _require(config, "base", "")
        fp = _require(b, "footprint_m", "base.")
        self.base = BaseSpec(
            footprint_m=(float(fp[0]), float(fp[1])),
            wheel_radius_m=float(_require(b, "wheel_radius_m", "base.")),
            lx_m=float(_require(b, "lx_m", "base.")),
            ly_m=float(_require(b, "ly_m", "base.")),
            max_linear_speed_mps=float(b.get("max_linear_speed_mps", 0.5)),
            max_angular_speed_radps=float(b.get("max_angular_speed_radps", 1.0)),
            max_linear_accel_mps2=float(b.get("max_linear_accel_mps2", 0.5)),
            max_angular_accel_radps2=float(b.get("max_angular_accel_radps2", 1.0)),
        )
        if min(self.base.max_linear_accel_mps2, self.base.max_angular_accel_radps2) <= 0:
            raise ValueError("base.max_linear_accel_mps2, base.max_angular_accel_radps2: must be > 0")
        g = config.get("gripper", {})
        self.X_HE = make_transform(rpy_to_rotation(*g.get("X_HE_rpy", [np.pi, 0.0, 0.0])),
                                   g.get("X_HE_xyz", [0.0, 0.0, 0.0]))
        self.pre_grasp_distance_m = float(g.get("pre_grasp_distance_m", 0.10))
        self.collision_ignore_pairs = tuple(tuple(p) for p in config.get("collision", {}).get("ignore_pairs", []))

    @property
    def data(self) -> pin.Data:
        """This thread's pinocchio Data (the model is shared, its scratch space is not)."""
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = self.model.createData()
        return d

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, path: str | Path, config_path: str | Path | None = None) -> "RobotModel":
        """Load a URDF and its YAML (default: same name with .yaml beside the URDF)."""
        path = Path(path)
        config_path = Path(config_path) if config_path is not None else path.with_suffix(".yaml")
        if not config_path.is_file():
            raise ValueError(f"config_path: no robot YAML at {config_path} (frame names and limits)")
        config = yaml.safe_load(config_path.read_text()) or {}
        if not isinstance(config, dict):
            raise ValueError(f"config_path: {config_path} is not a YAML mapping")
        return cls(path, config)

    def _arm_vector(self, value: Any, name: str) -> np.ndarray:
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (self.n_arm,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name}: expected {self.n_arm} finite joint values [rad]")
        return v

    # -- configuration vectors ---------------------------------------------------------------
    def check_inputs(self, base_xytheta: Any, q: Any) -> tuple[np.ndarray, np.ndarray]:
        base = np.asarray(base_xytheta, dtype=float).reshape(-1)
        if base.shape != (3,) or not np.all(np.isfinite(base)):
            raise ValueError(f"base_xytheta: expected 3 finite numbers (x, y, theta), got {base_xytheta!r}")
        return base, self._arm_vector(q, "q")

    def to_pin(self, base_xytheta: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(x, y, θ), q (n_arm,) -> pinocchio configuration (nq,)."""
        qp = np.zeros(self.model.nq)
        qp[0], qp[1] = base_xytheta[0], base_xytheta[1]
        qp[2], qp[3] = np.cos(base_xytheta[2]), np.sin(base_xytheta[2])
        qp[self._idx_q] = q
        return qp

    def from_pin(self, qp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """pinocchio configuration -> ((x, y, θ), q (n_arm,))."""
        return np.array([qp[0], qp[1], np.arctan2(qp[3], qp[2])]), qp[self._idx_q].copy()

    @property
    def arm_v_index(self) -> np.ndarray:
        """Indices of the arm joints in the tangent vector (nv,); the base takes 0..2."""
        return self._idx_v

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(q >= self.q_lower - tol) and np.all(q <= self.q_upper + tol))

    # -- kinematics --------------------------------------------------------------------------
    def fk(self, base_xytheta: Any, q: Any) -> dict[str, np.ndarray]:
        """Every frame of the model placed in W: name -> X_W<frame> (4, 4)."""
        base, q = self.check_inputs(base_xytheta, q)
        pin.framesForwardKinematics(self.model, self.data, self.to_pin(base, q))
        return {f.name: self.data.oMf[i].homogeneous.copy() for i, f in enumerate(self.model.frames)
                if f.name != "universe"}

    def frame_pose(self, base_xytheta: Any, q: Any, frame: str) -> np.ndarray:
        """X_W<frame> (4, 4)."""
        base, q = self.check_inputs(base_xytheta, q)
        if not self.model.existFrame(frame):
            raise ValueError(f"frame: {frame!r} not in the robot model")
        fid = self.model.getFrameId(frame)
        pin.forwardKinematics(self.model, self.data, self.to_pin(base, q))
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous.copy()

    def frame_poses(self, base_xytheta: Any, q: Any, frames: tuple[str, ...]) -> list[np.ndarray]:
        """X_W<frame> (4, 4) of several frames from one forward-kinematics pass."""
        base, q = self.check_inputs(base_xytheta, q)
        ids = []
        for frame in frames:
            if not self.model.existFrame(frame):
                raise ValueError(f"frame: {frame!r} not in the robot model")
            ids.append(self.model.getFrameId(frame))
        pin.forwardKinematics(self.model, self.data, self.to_pin(base, q))
        return [pin.updateFramePlacement(self.model, self.data, i).homogeneous.copy() for i in ids]

    def ee_pose(self, base_xytheta: Any, q: Any) -> np.ndarray:
        """X_WE (4, 4) of the tool centre point."""
        return self.frame_pose(base_xytheta, q, self.ee_frame)

    def camera_pose(self, base_xytheta: Any, q: Any) -> np.ndarray:
        """X_WC (4, 4) of the camera optical frame."""
        return self.frame_pose(base_xytheta, q, self.camera_frame)

    def frame_jacobian(self, base_xytheta: Any, q: Any, frame: str | None = None,
                       reference: str = "world_aligned") -> np.ndarray:
        """Frame Jacobian (6, 3 + n_arm): rows (v, ω) [m/s, rad/s]; columns the base velocity in M
        (vx, vy, ω) then the arm joints. ``reference``: "local" (the frame's axes) or
        "world_aligned" (W's axes at the frame's origin)."""
        base, q = self.check_inputs(base_xytheta, q)
        frame = frame or self.ee_frame
        if not self.model.existFrame(frame):
            raise ValueError(f"frame: {frame!r} not in the robot model")
        ref = {"local": pin.ReferenceFrame.LOCAL, "world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED}
        if reference not in ref:
            raise ValueError(f"reference: must be 'local' or 'world_aligned', got {reference!r}")
        J = pin.computeFrameJacobian(self.model, self.data, self.to_pin(base, q), self.model.getFrameId(frame),
                                     ref[reference])
        return np.asarray(J)

    def arm_base_pose_M(self) -> np.ndarray:
        """X_M<arm base> (4, 4): where the arm is mounted on the base."""
        return self.frame_pose(np.zeros(3), self.posture_q, self.arm_base_frame)


@lru_cache(maxsize=1)
def load_default_robot() -> RobotModel:
    """The reference robot: xArm 7 on a mecanum base, D435i on the last link, parallel gripper."""
    return RobotModel.from_urdf(DEFAULT_URDF)
