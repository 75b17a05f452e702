"""The plan follower every phase runs on: one control period per plan sample, free motion on
the plan's joints (blended in) or contact on the re-targeted hand pose through the admittance
and IK, with the guarded clock and the stall, lag and still-latched checks."""

from __future__ import annotations

import numpy as np

from pipeline.execution.phases.contact import (cap_base_velocity, contact_targets, guarded_rate, task_directions,
                                              unlatch_task_frame)
from pipeline.execution.passage import LOCKED_CAUSE_PREFIX
from pipeline.execution.phases.interrupts import Latched, Slip, Stall, Stop
from pipeline.execution.reference import CONTACT_PHASES

__all__ = ["follow"]


def follow(ex, t_end: float, until=None) -> bool:
    """Follow the plan from the current clock to ``t_end`` [s] of plan time, or until
    ``until()`` (checked every period) is true: then True."""
    c = ex.config
    blend_from = None
    paused = pressed = 0.0
    last_base = None
    checking_latch = False  # whether the last period was in the still-latched check's span
    while ex.tau < t_end - 1e-9:
        sample = ex.ref.sample(ex.tau)
        ex.phase = sample.phase
        if sample.phase in CONTACT_PHASES:
            blend_from = None
            X_ref, base_ref = contact_targets(ex, sample)
            task_directions(ex, X_ref)
            if c.compliance:
                # stiff along the motion (the hand must move the door); stiff in rotation only
                # while turning the handle (a knob turns by the pads' friction); soft while
                # letting go, when a closer may bring the leaf back against the hand
                along = None if sample.phase == "release" else ex.motion_dir
                about = _handle_turn_axis(ex) if sample.phase == "turn" else None
                if sample.phase == "turn":
                    ex.handle_axis, ex.handle_motion_dir = about, ex.motion_dir
                elif sample.phase == "unlatch":
                    along, about = unlatch_task_frame(ex, sample.door_angle_rad)
                    if about is not None and abs(float(ex.torque_W @ about)) > c.turn_hold_torque_nm:
                        about = None  # a handle held harder than its spring (locked, at a stop): yield
                # a pinch cannot hold a torque about the grip's long axis: let the hand follow
                # the handle there, unless the plan means the handle to pivot in the hand
                # (then the hand keeps its heading and the handle turns between the pads)
                grip = ex.X_WE_measured[:3, 0] if ex.holding and not ex.plan.grasp_pivots else None
                if ex.holding and ex.plan.grasp_pivots and sample.phase == "swing":
                    # the planner's pivot axes (a pull bar about itself, a knob or lever
                    # about the vertical) are parallel to the hinge, whichever way the hand holds
                    about = ex.planned_door.X_WD[:3, 2]
                ex.admittance.update(ex.force_W, ex.torque_W, ex.dt, along, about, grip)
                X_ref = ex.admittance.apply(X_ref)
            q_target = ex._solve(X_ref, sample.q)
            if ex.holding and sample.phase == "swing":
                ex.door_model.add(ex.measured_hand()[:3, 3])
                if c.online_door_model and ex._tick_count % 10 == 0:
                    ex.door_model.refit()
        else:
            if blend_from is None:
                blend_from = (ex.tau, ex.q_cmd - sample.q)
                ex.admittance.reset()
            fade = max(0.0, 1.0 - (ex.tau - blend_from[0]) / c.blend_s)
            q_target = sample.q + fade * blend_from[1]
            base_ref = sample.base_xytheta
        if last_base is None:
            vel = sample.base_velocity_W
        else:
            d = base_ref - last_base
            d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
            vel = d / ex.dt
        vel = cap_base_velocity(ex, vel)
        last_base = base_ref
        try:
            ex._tick(q_target, base_ref, vel)
        except Slip as slip:
            # off the handle while turning it, or pulled or pushed off before the leaf gave (as
            # last read): the handle or the bolt held
            if not (checking_latch or sample.phase == "turn"):
                raise
            why = "while turning it" if sample.phase == "turn" else "and the leaf did not give"
            raise Latched(sample.phase, f"the handle slid out of the grip {why}") from slip
        pushing = ex.plan.base_pushes and sample.phase in ("unlatch", "swing")
        pace = 1.0
        if sample.phase == "pass" or pushing:
            # the base drives the leaf on or rests it on its side: a leaf it cannot move (latched
            # again, a stop; in a body push a bolt still in or a lock) holds the base back, and the
            # robot must not force it
            behind = float(np.linalg.norm(base_ref[:2] - ex.base_est[:2]))
            if pushing and behind > c.push_blocked_m:
                raise Latched(sample.phase, f"the leaf does not give: the base is held back {behind * 100:.0f} cm")
            if pushing and behind > c.push_pace_m:
                pace = 0.0  # the hand rides on the handle where the base has put the leaf: the plan waits for the base
            if behind > c.pass_blocked_m:
                if ex.plan.base_pushes:  # the base has leant on the leaf from closed and it has not given
                    raise Stop(f"{LOCKED_CAUSE_PREFIX}: the leaf does not give to the base's push (the base held back "
                               f"{behind * 100:.0f} cm)", "pass")
                raise Stop(f"pass: the base is held back {behind * 100:.0f} cm behind its path (the leaf does not "
                           "give)", "pass")
        rate = min(guarded_rate(ex, sample.phase), pace)
        # the leaf's opening as the hand's path reads it, once a period while swinging it
        leaf_read = ex.door_model.leaf_angle(ex.measured_hand()[:3, 3]) \
            if ex.holding and sample.phase == "swing" else None
        checking_latch = ex.holding and (
            sample.phase == "unlatch" or (leaf_read is not None and leaf_read < c.latched_check_until_rad))
        if checking_latch:
            f = float(np.linalg.norm(ex.force_W))
            pressed = pressed + ex.dt if f > c.latched_force_n else 0.0
            if pressed >= c.latched_hold_s:
                raise Latched(sample.phase, f"the leaf does not give (hand force over {c.latched_force_n:.0f} N "
                                             f"for {c.latched_hold_s:.1f} s): still latched")
            if f > c.latched_cap_force_n:  # the try stays bounded
                raise Latched(sample.phase, f"the leaf does not give (hand force {f:.0f} N > "
                                             f"{c.latched_cap_force_n:.0f} N): still latched")
        else:
            pressed = 0.0
        paused = paused + ex.dt if rate <= 0.0 else 0.0
        if paused >= c.stall_s:
            raise Stall(sample.phase, f"the robot could not move on for {c.stall_s:.1f} s "
                                       f"(hand force {np.linalg.norm(ex.force_W):.0f} N)")
        if leaf_read is not None:
            lag = sample.door_angle_rad - leaf_read
            if lag > c.lag_limit_rad:
                raise Stall(sample.phase, f"the leaf does not follow (behind the plan by {np.rad2deg(lag):.0f}°)")
        ex.tau = min(ex.tau + rate * ex.dt, t_end)
        if until is not None and until():
            return True
    return False


def _handle_turn_axis(ex) -> np.ndarray | None:
    """The axis (3,) in W the handle turns about: a lever's or knob's spindle, the planned handle's
    z in the planned door (the turn happens on the closed leaf), rather than the reference's last
    rotation step, whose axis the first centimetres of the unlatch already tilt (measured 16° off
    the spindle on seed 1 door 0: the unlatch then held the lever stiffly about that axis and let
    it spring back 10° about the rest, below its release); other handles: the reference's."""
    if ex.handle.type not in ("lever", "knob"):
        return ex.turn_axis
    return np.asarray(ex.planned_door.X_WD, dtype=float)[:3, :3] @ np.asarray(ex.handle.X_DH, dtype=float)[:3, 2]
