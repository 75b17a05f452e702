"""The swing probe: which way the leaf opens, found by touch (issue 29, a map that can be wrong).

With the handle held turned (a bar pressed), the bolt out of the strike and the leaf still closed,
the hand makes a guarded push into the leaf along its closed normal, a few centimetres at a slow
pace with the hand force capped well below the hand force limit, and reads from its own sensors
(encoders and the localised base: the hand's path; the wrist: the force) whether the leaf gave;
back to where it started; if it did not give, a guarded pull the same way. A leaf that opens the
probed way moves with the hand at a modest force (its closer, hinge friction and inertia); the
other way it rests on its stop in the frame: the force rises at once and the hand does not move
beyond the arm's and the pinch's give and the base's creep (1-4 mm measured). A closer too strong for the cap, a
bolt that binds or a lock hold the leaf both ways: the probe says "neither" and the executor goes
on with the map's swing (the locked logic then judges the door as before).

The probe runs in phase "probe" (the record's phase, and an event with the reading), only where
``ExecutorConfig.swing_probe`` says. When it finds the other swing than the planned door's, it
raises :class:`SwingFound`: the executor lets go and asks the trial for a plan on the door with
its swing flipped (:mod:`pipeline.execution.swing_replan`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.execution.phases.contact import contact_targets, unlatch_task_frame
from pipeline.execution.phases.follow import follow
from pipeline.geometry.se3 import make_transform

__all__ = ["PROBE_PHASE", "ProbeReading", "SwingFound", "probe_start", "probe_swing", "planned_push", "swing_text",
           "back_away"]

PROBE_PHASE = "probe"


class SwingFound(Exception):
    """The probe found the leaf opening the other way than the planned door: ``found`` is "push"
    or "pull" (from the robot's side)."""

    def __init__(self, found: str, planned: str):
        super().__init__(found)
        self.found, self.planned = found, planned

    @property
    def cause(self) -> str:
        return swing_text(self.found, self.planned)


def swing_text(found: str, planned: str) -> str:
    """The typed outcome, e.g. "swing: found pull by touch, the map says push"."""
    return f"swing: found {found} by touch, the map says {planned}"


@dataclass(frozen=True)
class ProbeReading:
    """One guarded line of the probe: direction "push" or "pull"; moved_m: the hand's largest
    displacement along the probed direction [m] (encoders, localised base, nominal kinematics);
    peak_force_n: the largest filtered hand force against the motion, beyond the handle's own load
    on the hand when the probe began [N]; gave: the leaf gave (moved at least
    ``probe_gives_m`` under the cap)."""

    direction: str
    moved_m: float
    peak_force_n: float
    gave: bool


def planned_push(ex) -> bool:
    """Whether the planned door opens away from the robot (a push) on the plan's face."""
    return (ex.plan.face == "+y") != (ex.planned_door.swing == "ccw")


def _face_normal_W(ex) -> np.ndarray:
    """The closed leaf's outward normal on the robot's side (3,) in W (the planned door's D)."""
    y = ex.planned_door.X_WD[:3, 1]
    return y if ex.plan.face == "+y" else -y


def probe_start(ex) -> float | None:
    """Plan time [s] where the probe goes: the unlatch's last sample before the planned leaf
    starts to open (the handle turned, a bar pressed); where the base pushes the leaf open (a body
    push), now; None when the plan has no unlatch."""
    span = ex.ref.phase_span("unlatch")
    if span is None:
        return None
    if ex.plan.base_pushes:  # the base drives to the leaf in the unlatch: the probe goes before
        return ex.tau
    t, door = ex.ref.t, ex.ref.door
    inside = np.flatnonzero((t >= span[0] - 1e-9) & (t <= span[1] + 1e-9))
    opening = inside[door[inside] > 1e-6]
    if not len(opening):
        return span[0]
    before = inside[inside < opening[0]]
    return float(t[before[-1]]) if len(before) else span[0]


def _line(ex, X_ref0: np.ndarray, base_ref: np.ndarray, q_posture: np.ndarray, d_W: np.ndarray,
          s_from: float, s_to: float, p0: np.ndarray, F0: np.ndarray, stiff, about) -> tuple[float, float, float]:
    """Move the hand reference from ``s_from`` to ``s_to`` [m] along ``d_W`` (3,) from ``X_ref0``
    at the probe's pace, guarded: a hand force over the cap ends the line at once. Returns (the
    largest measured displacement along the line's direction from ``p0`` [m], the largest force
    against the motion beyond ``F0`` (3,), the hand's load before the probe began [N], where the
    reference ended [m]). A total hand force over ``probe_total_force_n`` ends it too. The pace is
    not slowed under load: a leaf that gives keeps up with the reference at a modest force, a leaf
    on its stop does not, and the force reaches the cap within millimetres (a base that creeps
    under a steady push, as a wheeled one does, adds only millimetres in that time)."""
    c = ex.config
    step = np.sign(s_to - s_from) * c.probe_speed_m_s * ex.dt
    n = max(1, int(np.ceil(abs(s_to - s_from) / (c.probe_speed_m_s * ex.dt))))
    moved, peak, s = -np.inf, 0.0, s_from
    for k in range(1, n + 1):
        s = s_to if k == n else s_from + k * step
        X = _compliant(ex, make_transform(None, d_W * s) @ X_ref0, stiff, about)
        ex._tick(ex._solve(X, q_posture), base_ref, np.zeros(3))
        # the leaf's resistance to the line: the wrench's component against the motion, beyond
        # what the handle held turned or pressed loaded the hand with before the probe began
        f = max(0.0, -float((ex.force_W - F0) @ d_W) * float(np.sign(step)))
        peak = max(peak, f)
        moved = max(moved, float((ex.measured_hand()[:3, 3] - p0) @ d_W) * float(np.sign(step)))
        if f > c.probe_force_n or float(np.linalg.norm(ex.force_W)) > c.probe_total_force_n:
            break
    return moved, peak, s


def _compliant(ex, X_ref: np.ndarray, stiff, about) -> np.ndarray:
    """The hand reference through the admittance (stiff along the leaf's normal and, for a lever,
    along its arc; stiff about the handle's axis, holding it turned), as in the unlatch."""
    if not ex.config.compliance:
        return X_ref
    grip = ex.X_WE_measured[:3, 0] if ex.holding and not ex.plan.grasp_pivots else None
    ex.admittance.update(ex.force_W, ex.torque_W, ex.dt, stiff, about, grip)
    return ex.admittance.apply(X_ref)


def _still(ex, X_ref: np.ndarray, base_ref: np.ndarray, q_posture: np.ndarray, stiff, about) -> None:
    """Hold the hand at ``X_ref`` for ``probe_settle_s``."""
    for _ in range(max(1, int(round(ex.config.probe_settle_s / ex.dt)))):
        ex._tick(ex._solve(_compliant(ex, X_ref, stiff, about), q_posture), base_ref, np.zeros(3))


def _reseat(ex, sample, base_ref: np.ndarray, stiff, about) -> tuple[np.ndarray, np.ndarray]:
    """Turn the hand ``probe_reseat_rad`` further over 0.3 s and hold it still: a lever held
    turned slides back between the pads under its spring while the hand presses the leaf (on
    the stop, 0.1 rad in a second of the push), and the bolt would drop back into the strike
    before the pull. Returns the new hold reference (4, 4) and the hand's load there (3,)."""
    c = ex.config
    e0, n = ex.extra_turn, max(1, int(round(0.3 / ex.dt)))
    for k in range(1, 2 * n + 1):
        ex.extra_turn = e0 + c.probe_reseat_rad * min(1.0, k / n)
        X_ref0, _ = contact_targets(ex, sample)
        ex._tick(ex._solve(_compliant(ex, X_ref0, stiff, about), sample.q), base_ref, np.zeros(3))
    return X_ref0, ex.force_W.copy()


def probe_swing(ex) -> str:
    """The probe (module doc), from the plan's probe point: "push", "pull" or "neither"; the
    hand ends back where it began, the handle still held turned."""
    c = ex.config
    t0 = probe_start(ex)
    if t0 is None:
        return "neither"
    follow(ex, t0)
    ex.phase = PROBE_PHASE
    sample = ex.ref.sample(ex.tau)
    X_ref0, base_ref = contact_targets(ex, sample)
    stiff, about = unlatch_task_frame(ex, 0.0)
    normal = _face_normal_W(ex)
    # the hand still first, so the handle's load is read settled (a bar's probe follows its grasp
    # at once, the fingers' closing still ringing in the wrist)
    _still(ex, X_ref0, base_ref, sample.q, stiff, about)
    p0 = ex.measured_hand()[:3, 3].copy()
    F0 = ex.force_W.copy()  # the handle's own load on the hand (its spring, a bar pressed)
    readings: list[ProbeReading] = []
    # a push bar's side opens away from the robot (exit devices are fitted so): only the push is
    # read there, as a pull would let the bar back out and move the hand by its travel
    directions = ("push",) if ex.handle.type == "push_bar" else ("push", "pull")
    found = "neither"
    for k, direction in enumerate(directions):
        d = -normal if direction == "push" else normal
        if k and ex.handle.type == "lever" and c.probe_reseat_rad > 0:
            X_ref0, F0 = _reseat(ex, sample, base_ref, stiff, about)
        moved, peak, s_end = _line(ex, X_ref0, base_ref, sample.q, d, 0.0, c.probe_distance_m, p0, F0, stiff, about)
        gave = moved >= c.probe_gives_m
        readings.append(ProbeReading(direction, moved, peak, gave))
        ex.record.event(ex.time_s, f"probe {direction}: the hand moved {moved * 1e3:.0f} mm "
                                   f"(peak {peak:.0f} N){': the leaf gives' if gave else ''}")
        # back to where the probe began at the same pace (the leaf with it, the handle held
        # turned), and still again: a load let go at once springs the arm back through the wrist
        _line(ex, X_ref0, base_ref, sample.q, d, s_end, 0.0, p0, F0, stiff, about)
        _still(ex, X_ref0, base_ref, sample.q, stiff, about)
        if gave:
            found = direction
            break
    ex.probe_readings = tuple(readings)
    planned = "push" if planned_push(ex) else "pull"
    ex.record.event(ex.time_s, f"probe: found {found} by touch (the plan says {planned})")
    return found


def back_away(ex, distance_m: float, speed_m_s: float = 0.15) -> None:
    """Drive the base ``distance_m`` [m] straight back from the closed leaf (along its normal on
    the robot's side, the heading kept, the arm where it is), after letting go: room for a plan
    that needs another stance (a push door's stance can sit within a pull plan's wall margin)."""
    ex.phase = PROBE_PHASE
    n = _face_normal_W(ex)
    start = ex.base_est.copy()
    steps = max(1, int(np.ceil(distance_m / (speed_m_s * ex.dt))))
    vel = np.array([n[0], n[1], 0.0]) * speed_m_s
    for k in range(1, steps + 1):
        ref = start + np.array([n[0], n[1], 0.0]) * (distance_m * k / steps)
        ex._tick(ex.q_cmd, ref, vel if k < steps else np.zeros(3))
    ex.hold(ex.config.arrive_settle_s, PROBE_PHASE)
