"""Rigid transforms in SE(3) as 4x4 homogeneous numpy arrays.

Monogram notation (Drake): ``X_AB`` is frame B expressed in frame A, so
``X_AC = X_AB @ X_BC`` and ``p_A = X_AB @ p_B``. Functions accept a single
transform ``(4, 4)`` or a batch ``(..., 4, 4)`` where stated.
Quaternions are ``wxyz`` (scalar first), as in Drake and viser.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "make_transform",
    "invert",
    "rotation_about_axis",
    "interpolate_pose",
    "frame_from_axis",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_to_rotation",
    "rotation_to_rpy",
    "quat_wxyz_to_rotation",
    "rotation_to_quat_wxyz",
    "rotation_angle",
    "se3_distance",
    "needs_replan",
    "transform_points",
    "validate_transform",
    "project_to_so3",
]


def make_transform(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    """Build X (4, 4) from rotation R (3, 3) and translation p (3,)."""
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = R
    if p is not None:
        X[:3, 3] = np.asarray(p, dtype=float).reshape(3)
    return X


def invert(X_AB: np.ndarray) -> np.ndarray:
    """Closed-form inverse X_BA of X_AB (..., 4, 4)."""
    X_AB = np.asarray(X_AB, dtype=float)
    R = X_AB[..., :3, :3]
    p = X_AB[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    X_BA = np.zeros_like(X_AB)
    X_BA[..., :3, :3] = Rt
    X_BA[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    X_BA[..., 3, 3] = 1.0
    return X_BA


def rotation_about_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation (3, 3) by ``angle`` [rad] about unit ``axis`` (3,)."""
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        raise ValueError("rotation axis must be non-zero")
    k = axis / norm
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def frame_from_axis(axis: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) whose third column is the unit ``axis`` (3,)."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rpy_to_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF/REP-103 fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rotation_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_rotation`; returns (roll, pitch, yaw) [rad]."""
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(np.cos(pitch)) < 1e-9:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    else:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def quat_wxyz_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) wxyz -> rotation (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def rotation_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) -> unit quaternion wxyz (4,) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle [rad] of rotation(s) R (..., 3, 3), in [0, pi]."""
    R = np.asarray(R, dtype=float)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def interpolate_pose(X_a: np.ndarray, X_b: np.ndarray, s: float) -> np.ndarray:
    """The pose (4, 4) a share ``s`` [1] of the way from X_a to X_b: positions interpolated
    linearly, the rotation turned by s of the angle between them about its axis (s = 0: X_a, 1: X_b)."""
    X_a, X_b = np.asarray(X_a, dtype=float), np.asarray(X_b, dtype=float)
    R_ab = X_a[:3, :3].T @ X_b[:3, :3]
    w = np.array([R_ab[2, 1] - R_ab[1, 2], R_ab[0, 2] - R_ab[2, 0], R_ab[1, 0] - R_ab[0, 1]])
    angle = float(np.arctan2(np.linalg.norm(w) / 2.0, (np.trace(R_ab) - 1.0) / 2.0))
    if angle < 1e-9:
        R = X_a[:3, :3]
    else:
        if np.linalg.norm(w) > 1e-9:
            axis = w / np.linalg.norm(w)
        else:  # a half turn: the axis is the column of (R + I) / 2 = a aᵀ that is not zero
            M = (R_ab + np.eye(3)) / 2.0
            axis = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
            axis = axis / np.linalg.norm(axis)
        R = X_a[:3, :3] @ rotation_about_axis(axis, s * angle)
    return make_transform(R, (1.0 - s) * X_a[:3, 3] + s * X_b[:3, 3])


def se3_distance(X: np.ndarray, Y: np.ndarray, w_m_per_rad: float = 0.1) -> float:
    """d(X, Y) = ||t_X - t_Y|| + w * angle(R_X^T R_Y)   [m]; w in m/rad."""
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    dt = np.linalg.norm(X[..., :3, 3] - Y[..., :3, 3], axis=-1)
    dR = np.swapaxes(X[..., :3, :3], -1, -2) @ Y[..., :3, :3]
    return dt + w_m_per_rad * rotation_angle(dR)


def needs_replan(X_previous: np.ndarray, X_new: np.ndarray, xi_m: float, w_m_per_rad: float = 0.1) -> bool:
    """The paper's rule: replan when the new estimate moved by more than xi under se3_distance."""
    if xi_m < 0:
        raise ValueError(f"xi_m must be >= 0, got {xi_m}")
    return bool(se3_distance(X_previous, X_new, w_m_per_rad) > xi_m)


def transform_points(X_AB: np.ndarray, points_B: np.ndarray) -> np.ndarray:
    """Apply X_AB (4, 4) to points_B (N, 3) -> points_A (N, 3)."""
    points_B = np.asarray(points_B, dtype=float)
    return points_B @ X_AB[:3, :3].T + X_AB[:3, 3]


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (3, 3) to M in the Frobenius sense (SVD with det fix)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def validate_transform(X: np.ndarray, name: str, tol: float = 1e-4,
                       max_translation_m: float | None = None) -> np.ndarray:
    """Return X as float (4, 4) or raise ValueError naming ``name`` (also for a translation longer than
    ``max_translation_m`` [m], where given)."""
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric 4x4 matrix ({exc})") from None
    if X.shape != (4, 4):
        raise ValueError(f"{name}: expected shape (4, 4), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(X[3], [0, 0, 0, 1], atol=tol):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1]")
    R = X[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=tol) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation block is not orthonormal with det +1")
    if max_translation_m is not None and np.abs(X[:3, 3]).max() > max_translation_m:
        raise ValueError(f"{name}: translation [{', '.join(f'{v:.4g}' for v in X[:3, 3])}] m is beyond the plausible "
                         f"extent (|x|, |y|, |z| <= {max_translation_m:g} m)")
    return X
