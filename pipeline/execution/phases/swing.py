"""The swing, and the release after it (at the plan's aim, or where the plan lets go)."""

from __future__ import annotations

import numpy as np

from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.grasp import back_off, open_gripper
from pipeline.execution.phases.interrupts import Stop
from pipeline.execution.phases.probe import planned_push
from pipeline.geometry.se3 import make_transform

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
        if not planned_push(ex):
            _left_open_or_stop(ex)
    if hold_open is not None:
        ex.record.event(ex.time_s, "swing done: holding the leaf open while the base drives into the doorway")
        ex.tau = max(ex.tau, hold_open[0])
        follow(ex, hold_open[1])
    if at_aim:
        ex.record.event(ex.time_s, f"the leaf is at the plan's aim ({np.rad2deg(ex.plan.aim_angle_rad):.0f}°): "
                                             "letting go before the swing's margin")
        _let_go_and_tuck(ex)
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


def closing_pull_n(ex) -> float:
    """The force [N] with which the held leaf pulls the hand towards closed while the hand yields
    ``ExecutorConfig.pull_pass_yield_m`` that way along the leaf's arc (at a tenth of the back-off's
    speed), read over the yield's second half: > 0 where something (a closer) closes the leaf harder
    than its hinges' friction holds it, so let go it would close; about 0 or below (the hand has to
    drag it) where it stays. Wrist wrench and encoders only."""
    c = ex.config
    X0 = ex.measured_hand()
    sign = 1.0 if ex.planned_door.swing == "ccw" else -1.0
    a = sign * ex.door_model.leaf_angle(X0[:3, 3])
    closing_W = ex.planned_door.X_WD[:3, :3] @ (sign * np.array([np.sin(a), -np.cos(a), 0.0]))
    n = max(2, int(np.ceil(c.pull_pass_yield_m / 0.01 / ex.dt)))  # at 1 cm/s
    pulls = []
    for k in range(1, n + 1):
        X = make_transform(None, closing_W * c.pull_pass_yield_m * k / n) @ X0
        ex._tick(ex._solve(X, ex.q_cmd), ex.base_ref, np.zeros(3))
        if k > n // 2:
            # the wrench is what the load exerts on the hand: a leaf that pulls reads along the
            # closing direction, one the hand drags against its hinges' friction against it
            pulls.append(float(ex.force_W @ closing_W))
    return float(np.mean(pulls))


def _left_open_or_stop(ex) -> None:
    """A pull door's pass leaves the leaf standing open (pipeline.planning.pull_pass): feel first
    whether it would stay; where it would close, let go, retreat and stop (the base must not drive
    round the edge of a closing leaf)."""
    pull = closing_pull_n(ex)
    angle = np.rad2deg(ex.door_model.leaf_angle(ex.measured_hand()[:3, 3]))
    ex.record.event(ex.time_s, f"the held leaf pulls towards closed with {pull:.1f} N at {angle:.0f}°")
    if pull <= ex.config.pull_pass_closer_force_n:
        return
    _let_go_and_tuck(ex)
    raise Stop(f"pass: a closer pulls the pull door's leaf back ({pull:.0f} N at the handle at {angle:.0f}°); let go "
               "it would close before the base is round its edge (handing it over to the base is not done yet)",
               "retreat")


def _let_go_and_tuck(ex) -> None:
    """Open, back off along the approach, and tuck the arm (the base in global localisation)."""
    ex.phase = "release"
    open_gripper(ex)
    back_off(ex, ex.config.backoff_m)
    ex.io.set_localisation_mode("global")
    ex.joint_move(ex.robot.tuck_q, "retreat")
