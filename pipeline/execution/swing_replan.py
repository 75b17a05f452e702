"""The trial's answer to the swing probe (pipeline.execution.phases.probe): a plan on the door with
its swing flipped, from where the robot stands once it has let go (issue 29: the robot finds the
swing by touch, then replans), and when the probe runs (:data:`SWING_PROBE`)."""

from __future__ import annotations

from dataclasses import replace

from pipeline.execution.phases.probe import back_away
from pipeline.io.door_spec import DoorSpec

__all__ = ["SWING_PROBE", "MAPLESS_MODES", "flipped_swing", "probe_runs", "SwingReplan"]

# when a trial's executor probes the swing: "auto" where the map may be grossly wrong
# (--map-errors gross) or says nothing of the door (a mode without a map), "always", "never"
SWING_PROBE = ("auto", "always", "never")
# the trial modes that plan without the map's door (none yet: issue 29's --modes nomap is to come)
MAPLESS_MODES = ("nomap",)


def probe_runs(setting: str, map_errors: str, mode: str = "") -> bool:
    """Whether the swing probe runs under ``setting`` (one of SWING_PROBE) with ``map_errors``
    in trial ``mode``."""
    if setting not in SWING_PROBE:
        raise ValueError(f"swing_probe: must be one of {SWING_PROBE}, got {setting!r}")
    return setting == "always" or (setting == "auto" and (map_errors == "gross" or mode in MAPLESS_MODES))


def flipped_swing(door: DoorSpec) -> DoorSpec:
    """The door with its swing label flipped (push where it said pull, from either side)."""
    return replace(door, swing="cw" if door.swing == "ccw" else "ccw")


class SwingReplan:
    """``reswing(executor, found)`` for :meth:`Executor.run`: plans on the executor's door with the
    swing flipped, from the localised base and the encoders, by ``search`` (the trial's
    _PlanSearch, its memory of the last candidate cleared: another swing is another door), and
    hands the plan to the executor; where there is none from there, it drives the base
    ``back_away_m`` [m] back from the leaf and tries once more; False (the run stops with the
    probe's finding) when there is still none. ``replans`` lists (found, the plan's reason or
    refusal) per try."""

    def __init__(self, search, robot, occupancy, back_away_m: float = 0.3):
        self.search, self.robot, self.occupancy, self.back_away_m = search, robot, occupancy, back_away_m
        self.replans: list[tuple[str, str]] = []

    def _plan(self, ex, door: DoorSpec, found: str):
        self.search.last = None
        plan = self.search.first_plan(door, ex.plan.face, self.robot, self.occupancy, ex.base_est, ex.read_q())
        self.replans.append((found, plan.reason))
        return plan

    def __call__(self, ex, found: str) -> bool:
        door = flipped_swing(ex.planned_door)
        plan = self._plan(ex, door, found)
        if not plan.ok and self.back_away_m > 0:
            ex.record.event(ex.time_s, f"probe: no plan for the door as a {found} door from here ({plan.reason}); "
                                       f"backing away {self.back_away_m * 100:.0f} cm")
            back_away(ex, self.back_away_m)
            plan = self._plan(ex, door, found)
        if not plan.ok:
            ex.record.event(ex.time_s, f"probe: no plan for the door as a {found} door ({plan.reason})")
            return False
        ex.replace_plan(plan, door)
        ex.record.event(ex.time_s, f"probe: replanned as a {found} door ({plan.duration_s:.1f} s)")
        return True
