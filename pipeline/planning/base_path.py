"""Base approach: a collision-free SE(2) path for the mecanum base from its start to the grasp
pose, checked against the 2D distance field (walls + closed leaf) with the footprint.

A straight segment is tried first; OMPL's RRTConnect (SE2 state space) plans around obstacles
when it is blocked, and the path is simplified and re-checked densely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.planning.world import PlanningWorld

__all__ = ["FootprintChecker", "plan_base_path"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class FootprintChecker:
    """The footprint (length, width) [m], centred on M, sampled on a grid of ``spacing_m``; a pose
    is valid when every sample keeps its half-diagonal plus ``clearance_m`` [m] from the nearest
    obstacle cell (so the samples' discs cover the whole rectangle)."""

    world: PlanningWorld
    length_m: float
    width_m: float
    clearance_m: float
    spacing_m: float = 0.1
    front_extra_m: float = 0.0  # what the driving posture holds out beyond the front edge

    def __post_init__(self) -> None:
        object.__setattr__(self, "_samples", self._make_samples())

    def samples_M(self) -> tuple[np.ndarray, float]:
        """(K, 2) sample points in M [m] and the radius [m] each must keep clear."""
        return self._samples

    def _make_samples(self) -> tuple[np.ndarray, float]:
        length = self.length_m + self.front_extra_m
        nx = max(1, int(np.ceil(length / self.spacing_m)))
        ny = max(1, int(np.ceil(self.width_m / self.spacing_m)))
        sx, sy = length / nx, self.width_m / ny
        gx, gy = np.meshgrid(-self.length_m / 2 + sx * (np.arange(nx) + 0.5),
                             -self.width_m / 2 + sy * (np.arange(ny) + 0.5))
        return np.column_stack([gx.ravel(), gy.ravel()]), float(np.hypot(sx, sy) / 2.0)

    def valid(self, poses_xytheta: np.ndarray) -> np.ndarray:
        """(N,) bool for base poses (N, 3)."""
        poses = np.asarray(poses_xytheta, dtype=float).reshape(-1, 3)
        pts, radius = self.samples_M()
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        px = poses[:, 0:1] + c * pts[None, :, 0] - s * pts[None, :, 1]
        py = poses[:, 1:2] + s * pts[None, :, 0] + c * pts[None, :, 1]
        d = self.world.distance_m(np.column_stack([px.ravel(), py.ravel()])).reshape(px.shape)
        # a cell's centre can lie res/√2 from its nearest point
        need = radius + self.clearance_m + self.world.resolution_m * 0.7072
        return np.all(d > need, axis=1)


def densify(path: np.ndarray, step_m: float, step_rad: float) -> np.ndarray:
    """(N, 3) SE(2) waypoints -> interpolated (M, 3) with every step ≤ step_m and ≤ step_rad."""
    path = np.asarray(path, dtype=float)
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        dth = float(_wrap(b[2] - a[2]))
        n = int(max(1, np.ceil(np.linalg.norm(b[:2] - a[:2]) / step_m), np.ceil(abs(dth) / step_rad)))
        s = np.linspace(0.0, 1.0, n + 1)[1:, None]
        seg = np.column_stack([a[:2] + s * (b[:2] - a[:2]), a[2] + s[:, 0] * dth])
        out.append(seg)
    result = np.vstack(out)
    result[:, 2] = _wrap(result[:, 2])
    return result


def plan_base_path(checker: FootprintChecker, start: np.ndarray, goal: np.ndarray, *, time_limit_s: float,
                   step_m: float, step_rad: float, seed: int) -> tuple[np.ndarray | None, str]:
    """(path (N, 3) or None, reason). The path starts at ``start`` and ends at ``goal``."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    if not checker.valid(start)[0]:
        return None, "the base's start pose collides with a wall"
    if not checker.valid(goal)[0]:
        return None, "no room for the base in front of the handle (footprint hits a wall or the leaf)"
    # the footprint contains a disc of half its width: if no such disc can slide from start to
    # goal, no path exists (cheap necessary condition; shrunk by 1.5 cells for the grid lookups)
    inscribed = min(checker.length_m, checker.width_m) / 2.0 + checker.clearance_m - 1.5 * checker.world.resolution_m
    if not checker.world.same_free_region(start[:2], goal[:2], inscribed):
        return None, "no collision-free base path to the door (the start is walled off from it)"
    straight = densify(np.vstack([start, goal]), step_m, step_rad)
    if np.all(checker.valid(straight)):
        return straight, "straight"
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:  # pragma: no cover - ompl is a declared dependency
        return None, "the straight approach is blocked and OMPL is not installed"
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    if hasattr(ou, "RNG"):  # OMPL honours the seed only before its first random generator exists
        ou.RNG.setSeed(int(seed) + 1)
    space = ob.SE2StateSpace()
    lo, hi = checker.world.bounds_xy()
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, float(lo[0])); bounds.setHigh(0, float(hi[0]))
    bounds.setLow(1, float(lo[1])); bounds.setHigh(1, float(hi[1]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def is_valid(state) -> bool:
        return bool(checker.valid(np.array([state.getX(), state.getY(), state.getYaw()]))[0])

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    extent = float(np.linalg.norm(hi - lo))
    si.setStateValidityCheckingResolution(min(0.5, step_m / max(extent, 1e-6)))
    s0, s1 = space.allocState(), space.allocState()
    # SE2's yaw bounds are [-pi, pi]: a start believed at 3.17 rad is out of them, and OMPL then
    # gives up at once
    s0.setX(float(start[0])); s0.setY(float(start[1])); s0.setYaw(float(_wrap(start[2])))
    s1.setX(float(goal[0])); s1.setY(float(goal[1])); s1.setYaw(float(_wrap(goal[2])))
    ss.setStartAndGoalStates(s0, s1)
    ss.setPlanner(og.RRTConnect(si))
    solved = ss.solve(float(time_limit_s))
    if not solved or not ss.haveExactSolutionPath():
        return None, "no collision-free base path to the door (OMPL RRTConnect found none)"
    ss.simplifySolution(min(0.2, float(time_limit_s)))
    states = ss.getSolutionPath().getStates()
    coarse = np.array([[st.getX(), st.getY(), st.getYaw()] for st in states])
    coarse[0], coarse[-1] = start, goal
    path = densify(coarse, step_m, step_rad)
    if not np.all(checker.valid(path)):
        return None, "the simplified base path touches a wall"
    return path, "ompl"
