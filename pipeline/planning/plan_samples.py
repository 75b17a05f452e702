"""The planner's working pieces, shared by its stages (door_plan.py, pass_through.py): an
untimed sample of T, the refusals, and two small helpers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Sample", "Refusal", "OutOfTime", "wrap", "line"]


@dataclass
class Sample:
    """One untimed sample of T: phase; base (3,) [m, m, rad]; q (n_arm,) [rad]; door: the leaf's
    angle [rad]; turn: the handle's [rad]; cartesian: the hand was tied to the handle here (its
    speed cap applies)."""

    phase: str
    base: np.ndarray
    q: np.ndarray
    door: float = 0.0
    turn: float = 0.0
    cartesian: bool = False


class Refusal(Exception):
    """This candidate gives no plan: reason, the colliding pair when a collision decided it, and
    how far along the refused stretch got (fraction, to keep the most telling refusal)."""

    def __init__(self, reason: str, part: str | None = None, fraction: float | None = None):
        super().__init__(reason)
        self.reason, self.part, self.fraction = reason, part, fraction


class OutOfTime(Exception):
    """Past ``PlanConfig.time_limit_s``: ends the whole search (no Refusal, which only ends one candidate)."""


def wrap(a: float) -> float:
    """An angle [rad] wrapped to [-π, π)."""
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def line(n_steps: int) -> np.ndarray:
    """(n_steps,) fractions 1/n … 1 along a straight stretch (its start excluded)."""
    return np.linspace(0.0, 1.0, n_steps + 1)[1:]
