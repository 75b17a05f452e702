"""The IK's null-space wall term for the door-opening planner: arm joints and points around the
base that come near a wall or a jamb are pushed away from it (``solve_ik(secondary=...)``)."""

from __future__ import annotations

import numpy as np

from pipeline.planning.world import PlanningWorld
from pipeline.robot.model import RobotModel

__all__ = ["WallRepulsion"]


class WallRepulsion:
    """Null-space secondary task for the IK: the wrist and forearm joints and points around the
    base that come within ``influence_m`` [m] of a wall get a velocity away from it (2D distance
    field gradient), mapped to the joints by the transpose of their point Jacobians."""

    def __init__(self, robot: RobotModel, world: PlanningWorld, gain: float, influence_m: float):
        import pinocchio as pin

        self.pin = pin
        self.world = world
        self.gain = gain
        self.influence = influence_m
        model = robot.model
        # arm joints from the third on (elbow, forearm, wrist), by pinocchio joint id
        self.arm_joints = [model.getJointId(j) for j in robot.arm_joint_names[2:]]
        L, W = robot.base.footprint_m
        pts = [(x, y, 0.2) for x in (-L / 2, 0.0, L / 2) for y in (-W / 2, 0.0, W / 2) if x or y]
        self.base_points_M = np.array(pts)
        self.base_joint = 1  # the planar root joint

    def __call__(self, model, data, qp):
        pin = self.pin
        oMb = data.oMi[self.base_joint]
        p_base = self.base_points_M @ oMb.rotation.T + oMb.translation
        p_W = np.concatenate([[data.oMi[j].translation for j in self.arm_joints], p_base])
        d, g = self.world.wall_distance_gradient(p_W[:, :2])
        near = np.flatnonzero((d < self.influence) & (np.abs(g).sum(axis=1) > 1e-9))
        if len(near) == 0:
            return None
        n_arm = len(self.arm_joints)
        v = np.zeros(model.nv)
        for k in near:
            j = self.arm_joints[k] if k < n_arm else self.base_joint
            J = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            r = p_W[k] - data.oMi[j].translation
            Jp = J[:3] - np.cross(r, J[3:].T).T if k >= n_arm else J[:3]
            u = np.array([g[k, 0], g[k, 1], 0.0]) / np.linalg.norm(g[k]) * (self.influence - d[k]) / self.influence
            v += Jp.T @ u
        return self.gain * v
