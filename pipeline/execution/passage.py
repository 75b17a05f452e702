"""Did the robot get through? The referee's verdict on a trial beside the paper's "opened".

- ``opened``: the leaf reached its passable angle and nothing stopped the robot before the hand
  let go (the paper's measure; :func:`pipeline.execution.trial.judge_opening`);
- ``passed``: the robot's whole footprint ended beyond the doorway, on the wall's far side from
  where it started, with no stop in any phase (a stop while letting go is a failure here);
- the robot's own verdict ``reported_locked``: it tried the handle a bounded number of times,
  the leaf did not give, and it said "locked" instead of forcing the door.

The outcome a user sees is one of :data:`OUTCOMES` (the console's colours follow it):
``passed`` (through the door), ``opened`` (opened, no pass asked for), ``opened_stopped``
(opened, then a stop: why is in the trial's cause or ``after_open``), ``not_opened``,
``locked`` (the robot reported the door locked; right or wrong is the ``locked`` truth beside it).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.footprint import footprint_corners_W
from pipeline.geometry.se3 import invert
from pipeline.io.door_spec import DoorSpec

__all__ = ["OUTCOMES", "LOCKED_CAUSE_PREFIX", "footprint_corners_W", "footprint_beyond_doorway", "start_side",
           "classify_outcome", "is_locked_report"]

OUTCOMES = ("passed", "opened", "opened_stopped", "not_opened", "locked")
# the executor's stop cause when it gives up on a latch that does not release (phases/unlatch.py)
LOCKED_CAUSE_PREFIX = "locked"


def start_side(door: DoorSpec, base_xytheta: np.ndarray) -> float:
    """+1 when the base's centre is on D's +y side of the wall, -1 on its -y side."""
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    p = np.asarray(base_xytheta, dtype=float)
    y_D = X_DW[1, 0] * p[0] + X_DW[1, 1] * p[1] + X_DW[1, 3]
    return 1.0 if y_D >= 0.0 else -1.0


def footprint_beyond_doorway(door: DoorSpec, base_xytheta: np.ndarray, footprint_m: tuple[float, float],
                             side_from: float, wall_half_thickness_m: float, margin_m: float = 0.0) -> bool:
    """Whether every corner of the footprint lies beyond the wall's far face (D's y past
    ``-side_from · (wall_half_thickness_m + margin_m)``), the robot having started on ``side_from``
    (+1: D's +y side). Through a wall there is no other way than the doorway."""
    if side_from not in (1.0, -1.0):
        raise ValueError(f"side_from: +1 or -1, got {side_from}")
    if not wall_half_thickness_m >= 0.0:
        raise ValueError(f"wall_half_thickness_m: must be >= 0, got {wall_half_thickness_m}")
    X_DW = invert(np.asarray(door.X_WD, dtype=float))
    corners = footprint_corners_W(base_xytheta, footprint_m)
    y_D = corners @ X_DW[1, :2] + X_DW[1, 3]
    return bool(np.all(side_from * y_D < -(wall_half_thickness_m + margin_m)))


def is_locked_report(stop_cause: str) -> bool:
    """Whether the executor's stop is the robot's verdict "this door is locked"."""
    return stop_cause.startswith(LOCKED_CAUSE_PREFIX)


def classify_outcome(opened: bool, passed: bool | None, stop_cause: str, after_open: str) -> str:
    """One of :data:`OUTCOMES` from the referee's verdicts (``passed`` None: no pass was asked
    for) and the executor's stop (cause, or "" when it ran to the end; ``after_open`` a stop
    while letting go or passing, after the opening)."""
    if is_locked_report(stop_cause):
        return "locked"
    if passed:
        return "passed"
    if opened:
        return "opened" if passed is None and not after_open else "opened_stopped"
    return "not_opened"
