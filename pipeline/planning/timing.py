"""Acceleration limits on a piecewise-linear trajectory (the second pass of time parametrisation).

The planner first gives each segment the shortest duration its speed limits allow; this pass then
lengthens segments until the accelerations at the waypoints respect per-coordinate limits, after
MoveIt's iterative parabolic time parametrisation. Waypoint k's acceleration is the change of the
segment velocities around it over the mean of their durations,

    a_k = (v_k - v_{k-1}) / ((dt_{k-1} + dt_k) / 2),   v_k = (x_{k+1} - x_k) / dt_k,

and at the ends and at every ``rest`` waypoint (where the robot stops, e.g. to close the gripper)
the speed must ramp from or to zero within half a segment: |v| <= a_max dt / 2.

Order of the passes: the rest ramps first (closed form, dt >= sqrt(2 |dx| / a_max)); then a
forward pass stretches the later segment where the robot speeds up, and a backward pass the
earlier segment where it slows down, each to the shortest duration (on a 2 % grid) that meets
every coordinate's limit at that waypoint. Stretching one segment to fix waypoint k cannot break
a waypoint the backward pass has already fixed, so one forward and one backward pass suffice.
Durations only grow, so the speed limits of the first pass still hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AccelerationLimits", "limit_acceleration", "waypoint_accelerations"]


@dataclass(frozen=True)
class AccelerationLimits:
    """a_max: per-coordinate acceleration limits (D,), each finite and > 0 [m/s² or rad/s²];
    grid_step: relative resolution of the duration search [1]."""

    a_max: tuple[float, ...]
    grid_step: float = 0.02

    def __post_init__(self) -> None:
        if len(self.a_max) == 0 or any(not np.isfinite(a) or a <= 0 for a in self.a_max):
            raise ValueError(f"a_max: every acceleration limit must be finite and > 0, got {self.a_max}")
        if not 0.0 < self.grid_step < 1.0:
            raise ValueError(f"grid_step: must be in (0, 1), got {self.grid_step}")


def waypoint_accelerations(positions: np.ndarray, durations: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Accelerations (K + 1, D) at the waypoints of ``positions`` (K + 1, D) with segment
    ``durations`` (K,) [s], at rest at waypoint 0, K and where ``rest`` (K + 1,) bool is set.

    Positions must be unwrapped (angles continuous) by the caller."""
    velocity = np.diff(positions, axis=0) / durations[:, None]
    half = 0.5 * durations[:, None]
    acc = np.zeros_like(positions, dtype=np.float64)
    if len(durations) >= 2:
        acc[1:-1] = (velocity[1:] - velocity[:-1]) / (half[:-1] + half[1:])
    # at a rest point the robot stops: it leaves from, and arrives at, zero speed within half a segment
    leave = np.zeros_like(acc)
    arrive = np.zeros_like(acc)
    leave[:-1] = np.abs(velocity) / half
    arrive[1:] = np.abs(velocity) / half
    at_rest = np.asarray(rest, dtype=bool).copy()
    at_rest[[0, -1]] = True
    return np.where(at_rest[:, None], np.maximum(leave, arrive), acc)


def _shortest_duration(dt_other: float, v_other: np.ndarray, delta: np.ndarray, a_max: np.ndarray,
                       u0: float, grid_step: float) -> float:
    """Smallest u >= u0 with |delta / u - v_other| <= a_max (dt_other + u) / 2 for every coordinate:
    the duration of the segment beside a waypoint whose other segment (dt_other, v_other) stays."""
    def ok(u: np.ndarray) -> np.ndarray:
        return np.all(np.abs(delta[None, :] / u[:, None] - v_other[None, :])
                      <= a_max[None, :] * (dt_other + u[:, None]) / 2 + 1e-12, axis=1)

    if ok(np.array([u0]))[0]:
        return u0
    # feasible for sure: a u / 2 >= |v_other| + sqrt(2 a |delta|) >= |v_other| + |delta| / u
    u_hi = float(np.max(2.0 * np.abs(v_other) / a_max + 2.0 * np.sqrt(2.0 * np.abs(delta) / a_max)))
    u_hi = max(u_hi, u0) * (1.0 + grid_step)
    n = int(np.ceil(np.log(u_hi / u0) / np.log1p(grid_step))) + 1
    grid = u0 * (1.0 + grid_step) ** np.arange(1, n + 1)
    feasible = ok(grid)
    return float(grid[np.argmax(feasible)]) if feasible.any() else float(grid[-1])


def limit_acceleration(positions: np.ndarray, durations: np.ndarray, limits: AccelerationLimits,
                       rest: np.ndarray | None = None) -> np.ndarray:
    """Segment durations (K,) [s], each >= the given one, under which every waypoint's acceleration
    (``waypoint_accelerations``) is within ``limits.a_max``.

    positions (K + 1, D) unwrapped coordinates; durations (K,) > 0 [s]; rest (K + 1,) bool: waypoints
    where the trajectory stops (its ends always do)."""
    positions = np.asarray(positions, dtype=np.float64)
    dt = np.asarray(durations, dtype=np.float64).copy()
    if positions.ndim != 2 or len(positions) != len(dt) + 1:
        raise ValueError(f"positions: expected ({len(dt) + 1}, D) for {len(dt)} durations, got {positions.shape}")
    a_max = np.asarray(limits.a_max, dtype=np.float64)
    if positions.shape[1] != len(a_max):
        raise ValueError(f"a_max: {len(a_max)} limits for {positions.shape[1]} coordinates")
    if len(dt) == 0:
        return dt
    if not np.all(np.isfinite(dt)) or np.any(dt <= 0):
        raise ValueError("durations: every segment duration must be finite and > 0")
    at_rest = np.zeros(len(positions), dtype=bool) if rest is None else np.asarray(rest, dtype=bool).copy()
    if at_rest.shape != (len(positions),):
        raise ValueError(f"rest: expected ({len(positions)},) bool, got {at_rest.shape}")
    at_rest[[0, -1]] = True
    delta = np.diff(positions, axis=0)
    # ramps to and from rest: |dx| / dt <= a dt / 2
    ramp = np.sqrt(2.0 * np.max(np.abs(delta) / a_max, axis=1))
    touches_rest = at_rest[:-1] | at_rest[1:]
    dt = np.where(touches_rest, np.maximum(dt, ramp), dt)
    K = len(dt)
    for k in range(1, K):  # forward: speeding up at waypoint k -> stretch segment k
        if at_rest[k]:
            continue
        v_prev, v_next = delta[k - 1] / dt[k - 1], delta[k] / dt[k]
        if np.linalg.norm(v_next) > np.linalg.norm(v_prev):
            dt[k] = _shortest_duration(dt[k - 1], v_prev, delta[k], a_max, dt[k], limits.grid_step)
    for k in range(K - 1, 0, -1):  # backward: what is left -> stretch segment k - 1
        if at_rest[k]:
            continue
        dt[k - 1] = _shortest_duration(dt[k], delta[k] / dt[k], delta[k - 1], a_max, dt[k - 1], limits.grid_step)
    return dt
