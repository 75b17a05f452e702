"""The executor's safety monitors as small pure pieces, fed one control period at a time, so each
stop's exact rule can be read and tested apart from the physics (the executor raises the stop;
see :mod:`pipeline.execution.executor`).

- :class:`ForceLimitMonitor`: the hand force's mean over a hold window above the limit;
- :class:`SaturationMonitor`: a joint at its torque limit for a hold time;
- :func:`joint_at_limit`: a joint within a tolerance of its range's ends;
- :func:`forbidden_contact`: a robot part on a wall, or anything but the hand on the door.
"""

from __future__ import annotations

from collections import deque
from typing import Iterable

import numpy as np

__all__ = ["ForceLimitMonitor", "SaturationMonitor", "joint_at_limit", "forbidden_contact", "hold_periods",
           "ALLOWED_LEAF_CONTACT"]

# robot bodies that may touch the leaf and the handles (the hand); anything else there is a collision
ALLOWED_LEAF_CONTACT = ("finger_left", "finger_right", "gripper_base", "tcp")


def hold_periods(hold_s: float, dt_s: float) -> int:
    """Whole control periods in ``hold_s`` [s] at period ``dt_s`` [s] (at least one)."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s: the control period must be positive, got {dt_s}")
    if not hold_s >= 0.0:
        raise ValueError(f"hold_s: must be >= 0, got {hold_s}")
    return max(1, int(round(hold_s / dt_s)))


class ForceLimitMonitor:
    """Stops when the mean of the last ``n = hold_periods(hold_s, dt_s)`` hand-force magnitudes
    is strictly above ``limit_n`` [N], once n periods have been seen. A mean rather than "every
    sample above", so a force chattering above the limit every other period stops as a steady one
    does; the price is that a force already near the limit needs less than the whole window over
    it (79 → 81 N stops once more than half the window reads 81 N)."""

    def __init__(self, limit_n: float, hold_s: float, dt_s: float):
        self.limit_n = float(limit_n)
        self.window_n = hold_periods(hold_s, dt_s)
        self._window: deque[float] = deque(maxlen=self.window_n)

    def update(self, force_n: float) -> float | None:
        """Add one period's force magnitude [N]; returns the window's mean [N] when it stops the
        robot, else None."""
        self._window.append(float(force_n))
        if len(self._window) < self.window_n:
            return None
        mean = sum(self._window) / self.window_n
        return mean if mean > self.limit_n else None

    def reset(self) -> None:
        self._window.clear()


class SaturationMonitor:
    """Stops when one joint has been saturated (its actuator force at ≥ ``threshold`` of its
    limit) for ``hold_periods(hold_s, dt_s)`` consecutive periods; one period below resets that
    joint's count."""

    def __init__(self, n_joints: int, hold_s: float, dt_s: float, threshold: float = 0.999):
        self.threshold = float(threshold)
        self.hold_n = hold_periods(hold_s, dt_s)
        self._count = np.zeros(int(n_joints), dtype=int)

    def update(self, saturation: np.ndarray) -> int | None:
        """Add one period's |actuator force| / limit per joint (n,) [1]; returns the index of the
        joint saturated longest when the robot stops, else None."""
        sat = np.asarray(saturation, dtype=float) >= self.threshold
        if sat.shape != self._count.shape:
            raise ValueError(f"saturation: expected {self._count.shape[0]} joints, got shape {sat.shape}")
        self._count = np.where(sat, self._count + 1, 0)
        if np.any(self._count >= self.hold_n):
            return int(np.argmax(self._count))
        return None


def joint_at_limit(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray, tol_rad: float = 1e-3) -> int | None:
    """Index of the first joint within ``tol_rad`` [rad] of (or past) an end of its range, else None."""
    q = np.asarray(q, dtype=float)
    at = (q <= np.asarray(q_lower) + tol_rad) | (q >= np.asarray(q_upper) - tol_rad)
    return int(np.argmax(at)) if np.any(at) else None


def forbidden_contact(contacts: Iterable, allowed_on_door: tuple[str, ...] = ALLOWED_LEAF_CONTACT):
    """The first contact that stops the robot: any robot part on the walls (env "walls"), or a
    part not in ``allowed_on_door`` on the leaf or a handle. Contacts have ``robot_part`` and
    ``env`` (:class:`pipeline.physics.world.Contact`); None when all are allowed."""
    for contact in contacts:
        if contact.env == "walls" or contact.robot_part not in allowed_on_door:
            return contact
    return None
