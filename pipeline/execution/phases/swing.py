"""The swing, and the release after it (at the plan's aim, or where the plan lets go)."""

from __future__ import annotations

import numpy as np

from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.grasp import back_off, open_gripper

__all__ = ["swing", "release", "PASS_CONTACT_PARTS"]

# the robot's parts the leaf may rest on once the hand has let go in a pass: the base's body
PASS_CONTACT_PARTS = ("base_link",)


def swing(ex) -> bool:
    """Follow the swing; True when the leaf reached the plan's aim before the swing's end."""
    ex.phase = "swing"
    if ex.config.swing_follows_filter and not ex.plan.base_pushes:  # (a body push is in global localisation)
        ex.io.set_localisation_mode("following")  # the base drives now: bound the odometry's drift
    aim = ex.plan.aim_angle_rad
    until = None
    passes = ex.ref.phase_span("pass") is not None  # the plan lets go where it has it, then passes
    if ex.config.let_go_at_aim and not passes and aim is not None and aim < ex.plan.opening_angle_rad - 1e-9:
        # the plan's aim reached (less a little), as the door model reads the hand
        until = lambda: (ex.door_model.leaf_angle(ex.measured_hand()[:3, 3])  # noqa: E731
                         >= aim - ex.config.let_go_before_aim_rad)
    return follow(ex, ex.end_of("swing") or ex.tau, until=until)


def release(ex, at_aim: bool) -> None:
    """Let go: at the plan's aim (``at_aim``), open, back off and retreat to the tuck; else where
    the plan releases, then the rest of the plan (the retreat) in global localisation. A plan
    that passes through the doorway (pipeline.planning.pass_through) holds the leaf open first
    while the base drives into the doorway, then lets go onto the base's side and drives through."""
    hold_open = ex.ref.phase_span("hold_open")
    if ex.ref.phase_span("pass") is not None:
        # from here on the leaf may rest on the base's side (the hand-over) or be pushed on by it
        ex.io.allow_door_contact(PASS_CONTACT_PARTS)
        at_aim = False
    if hold_open is not None:
        ex.record.event(ex.time_s, "swing done: holding the leaf open while the base drives into the doorway")
        ex.tau = max(ex.tau, hold_open[0])
        follow(ex, hold_open[1])
    if at_aim:
        ex.record.event(ex.time_s, f"the leaf is at the plan's aim ({np.rad2deg(ex.plan.aim_angle_rad):.0f}°): "
                                             "letting go before the swing's margin")
        ex.phase = "release"
        open_gripper(ex)
        back_off(ex, ex.config.backoff_m)
        ex.io.set_localisation_mode("global")
        ex.joint_move(ex.robot.tuck_q, "retreat")
        ex.hold(ex.config.arrive_settle_s, "retreat")  # the base settles, as at a plan's end
        return
    ex.record.event(ex.time_s, "swing done")
    end_release = ex.end_of("release")
    if end_release is not None:
        ex.tau = ex.ref.phase_span("release")[0]
        ex.phase = "release"
        open_gripper(ex)
        follow(ex, end_release)
    ex.io.set_localisation_mode("global")
    follow(ex, ex.ref.duration_s)
