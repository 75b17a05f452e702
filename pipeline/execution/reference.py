"""The plan as a time-continuous reference: base pose, arm joints, phase, leaf and handle angles at
any plan time τ.

The planner's segments are straight lines in joint space between waypoints; followed literally,
their velocity jumps at every waypoint, which a stiff arm holding a door turns into force
spikes. The reference is therefore a piecewise-cubic Hermite interpolant (PCHIP) through the same
waypoints at the same times: it passes through every waypoint, is C¹, and never overshoots
between them (monotone per coordinate), so it stays as close to the checked segments as the
segments' own curvature allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from pipeline.planning.door_plan import PlanResult

__all__ = ["PlanReference", "ReferenceSample", "CONTACT_PHASES"]

# phases in which the hand touches (or is about to touch) the handle: compliant execution
CONTACT_PHASES = ("grasp", "turn", "unlatch", "swing", "hold_open", "release")


@dataclass(frozen=True)
class ReferenceSample:
    """The plan at one time. t [s]; phase; base_xytheta (3,); q (n_arm,); base_velocity_W (3,)
    [m/s, m/s, rad/s]; door_angle_rad, handle_angle_rad [rad]; index: the segment's start waypoint."""

    t: float
    phase: str
    base_xytheta: np.ndarray
    q: np.ndarray
    base_velocity_W: np.ndarray
    door_angle_rad: float
    handle_angle_rad: float
    index: int


class PlanReference:
    """Interpolates a :class:`PlanResult`'s waypoints (the base heading unwrapped)."""

    def __init__(self, plan: PlanResult):
        if not plan.ok or len(plan.waypoints) < 2:
            raise ValueError("plan: needs a successful plan with at least two waypoints")
        w = plan.waypoints
        self.plan = plan
        self.t = np.array([p.t for p in w])
        if np.any(np.diff(self.t) < 0):
            raise ValueError("plan: waypoint times must not decrease")
        base = np.array([p.base_xytheta for p in w], dtype=float)
        base[:, 2] = np.unwrap(base[:, 2])
        self.base = base
        self.q = np.array([p.a for p in w], dtype=float)
        self.door = np.array([p.door_angle_rad for p in w])
        self.handle = np.array([p.handle_angle_rad for p in w])
        self.phases = [p.phase for p in w]
        self.duration_s = float(self.t[-1])
        # PCHIP needs strictly increasing knots: merge waypoints that share a time
        keep = np.concatenate([[True], np.diff(self.t) > 1e-9])
        knots = self.t[keep]
        values = np.column_stack([self.base, self.q, self.door, self.handle])[keep]
        self._knots = knots
        # cubic coefficients per interval (4, n-1, d), highest power first; evaluated by hand below
        # (scipy's evaluation costs more than the rest of a control period)
        self._coef = PchipInterpolator(knots, values, axis=0).c if len(knots) >= 2 else None
        self._values0 = values[0]
        self._n_arm = self.q.shape[1]

    def phase_span(self, phase: str) -> tuple[float, float] | None:
        """(start, end) plan time [s] of a phase: from the waypoint before its first one (where
        the motion into it starts) to its last waypoint; None if the plan has no such phase."""
        idx = [i for i, p in enumerate(self.phases) if p == phase]
        if not idx:
            return None
        return float(self.t[max(idx[0] - 1, 0)]), float(self.t[idx[-1]])

    def phase_at(self, t: float) -> str:
        """Phase of the segment that ends after ``t`` (waypoint i's phase names the motion into it)."""
        i = int(np.searchsorted(self.t, t, side="right"))
        return self.phases[min(max(i, 1), len(self.phases) - 1)]

    def sample(self, t: float) -> ReferenceSample:
        # scalar min/max, not np.clip: this runs every control period
        t = min(max(float(t), float(self.t[0])), float(self.t[-1]))
        i = min(max(int(np.searchsorted(self.t, t, side="right")) - 1, 0), len(self.t) - 2)
        if self._coef is None:
            v, vel = self._values0, np.zeros(3)
        else:
            k = min(max(int(np.searchsorted(self._knots, t, side="right")) - 1, 0), len(self._knots) - 2)
            x = t - self._knots[k]
            c3, c2, c1, c0 = self._coef[:, k]
            v = ((c3 * x + c2) * x + c1) * x + c0
            vel = np.zeros(3) if t >= self.t[-1] else ((3.0 * c3[:3] * x + 2.0 * c2[:3]) * x + c1[:3])
        n = self._n_arm
        base = v[:3].copy()
        base[2] = (base[2] + np.pi) % (2 * np.pi) - np.pi
        return ReferenceSample(t=t, phase=self.phases[i + 1], base_xytheta=base, q=v[3:3 + n].copy(),
                               base_velocity_W=np.asarray(vel, dtype=float).copy(),
                               door_angle_rad=float(v[3 + n]), handle_angle_rad=float(v[4 + n]), index=i)
