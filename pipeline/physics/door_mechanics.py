"""The standard profile's door mechanics in MuJoCo, applied every physics step from the state:
what a hinge joint's constant damping, friction and spring cannot say.

- the EN 1154 closer: its spring as a generalised force on the hinge (``qfrc_applied``), its
  efficiency loss as dry friction (``dof_frictionloss``), its hydraulics as damping
  (``dof_damping``) that depends on the direction of motion and the angle: light opening, heavier
  past the backcheck angle, the set closing damping, less in the latching zone;
- the draught seal's drag over the first degrees and a rubbing leaf, as dry friction on the hinge;
- the latch bolt's friction in the strike: while the bolt is in, the handle's joint meets dry
  friction ``bolt_friction · N · bolt_lever_m``, N the force of the leaf on the strike (the
  latch constraint's torque over the leaf width), so a handle turned while the leaf is pushed or
  pulled binds.

MuJoCo's dry friction and damping are constraint and implicit terms, so changing their size each
step keeps the integration as stable as the constant ones. A gentle door (no effect on) builds no
:class:`DoorMechanics` and runs exactly as before.
"""

from __future__ import annotations

import math

import mujoco

from pipeline.physics.dynamics import DoorDynamics

__all__ = ["DoorMechanics"]

_HALF_PI = 0.5 * math.pi


class DoorMechanics:
    """Per-step forces of one door. ``hinge_dof``: the leaf's dof; ``handle_dofs``: the handles'
    dofs (lever, knob, push bar); ``latch_arm_m``: hinge to bolt [m] (the leaf width)."""

    def __init__(self, model: mujoco.MjModel, dyn: DoorDynamics, hinge_dof: int, handle_dofs: list[int],
                 latch_arm_m: float):
        self.model, self.dyn = model, dyn
        self.hinge_dof, self.handle_dofs = int(hinge_dof), [int(d) for d in handle_dofs]
        self.latch_arm_m = float(latch_arm_m)
        self.bind_per_nm = dyn.bolt_friction * dyn.bolt_lever_m / max(self.latch_arm_m, 1e-3)
        self.strike_load_nm = 0.0  # the last step's load on the strike [N·m about the hinge]

    def bolt_friction(self, strike_load_nm: float) -> float:
        """The handle's dry friction [N·m or N] with the leaf pressing the strike with ``strike_load_nm``."""
        return self.bind_per_nm * max(0.0, strike_load_nm)

    def closer_moments(self, phi: float) -> tuple[float, float]:
        """(spring, loss) [N·m] of the closer at ``phi``: it closes with spring − loss, opens at spring + loss."""
        d = self.dyn
        if d.closer_size <= 0:
            return 0.0, 0.0
        m = d.closer_moment_closed_nm + (d.closer_moment_90_nm - d.closer_moment_closed_nm) * phi / _HALF_PI
        m = max(m, min(d.closer_moment_closed_nm, d.closer_moment_90_nm))  # as closers.closer_closing_moment_nm
        m_open = m / d.closer_efficiency
        return 0.5 * (m_open + m), 0.5 * (m_open - m)

    def hinge_friction(self, phi: float, closer_loss: float) -> float:
        d = self.dyn
        f = d.hinge_friction_nm + closer_loss
        if d.seal_extent_rad > 0 and phi < d.seal_extent_rad:
            f += d.seal_moment_nm * (1.0 - max(phi, 0.0) / d.seal_extent_rad)
        if d.rub_extent_rad > 0 and phi <= d.rub_extent_rad:
            f += d.rub_moment_nm
        return f

    def hinge_damping(self, phi: float, rate: float) -> float:
        d = self.dyn
        c = d.hinge_damping_nms
        if d.closer_size <= 0:
            return c
        if rate > 0.0:  # opening: the check valve lets oil by, the backcheck does not
            c += d.closer_damping_open_nms
            if d.backcheck_from_rad > 0 and phi > d.backcheck_from_rad:
                c += d.backcheck_damping_nms
        else:
            c += d.latch_zone_damping_nms if phi < d.latch_zone_rad else d.closer_damping_close_nms
        return c

    def apply(self, data: mujoco.MjData, phi: float, rate: float, bolt_in: bool, strike_load_nm: float) -> None:
        """Set this step's hinge force, friction and damping and the handles' bolt friction."""
        m, h = self.model, self.hinge_dof
        spring, loss = self.closer_moments(phi)
        data.qfrc_applied[h] = -spring
        m.dof_frictionloss[h] = self.hinge_friction(phi, loss)
        m.dof_damping[h] = self.hinge_damping(phi, rate)
        self.strike_load_nm = strike_load_nm if bolt_in else 0.0
        bind = self.bolt_friction(self.strike_load_nm)
        for dof in self.handle_dofs:
            m.dof_frictionloss[dof] = bind
