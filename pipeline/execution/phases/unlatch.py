"""Turn the handle and unlatch: the bolt pulled or pushed clear of the strike, judged by the
leaf's opening as the door model reads the hand; one more turn when it did not give. A handle
that does not turn, or a leaf that does not give, is answered by the executor's regrasp retry
(``Latched``), and after that bounded try by the robot's verdict :func:`locked_cause`: the door
is locked, reported, never forced."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.execution.passage import LOCKED_CAUSE_PREFIX
from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.interrupts import Latched, Stall
from pipeline.execution.phases.probe import SwingFound, planned_push, probe_swing
from pipeline.execution.phases.swing import PASS_CONTACT_PARTS

__all__ = ["HandleTries", "handle_tries", "turn_and_unlatch", "turn_further", "leaf_has_given", "locked_cause"]

# the handles that turn (a bar is pressed or pulled)
_TURNING = ("lever", "knob")


@dataclass
class HandleTries:
    """What the robot did to the handle, as its own sensors read it, for its "locked" verdict:
    turns: how many turns were begun; turned_rad: per turn that ran to its end, how far the hand
    turned [rad] (encoders and the nominal kinematics); unlatches: how many times the leaf was
    pulled or pushed against the strike."""

    turns: int = 0
    turned_rad: list[float] = field(default_factory=list)
    unlatches: int = 0


def handle_tries(ex) -> HandleTries:
    """The executor's record of its tries (made on first use: it lives on the executor)."""
    tries = getattr(ex, "handle_tries", None)
    if tries is None:
        tries = ex.handle_tries = HandleTries()
    return tries


def _hand_turn_rad(X0: np.ndarray, X1: np.ndarray) -> float:
    """The angle [rad] the hand's orientation turned through from X0 to X1 (4, 4)."""
    R = X0[:3, :3].T @ X1[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def leaf_has_given(ex) -> bool:
    """Whether the leaf has opened past ``locked_leaf_rad`` as the door model reads the hand
    (below it, a bolt still in the strike or a lock is what the robot must believe)."""
    return ex.door_model.leaf_angle(ex.measured_hand()[:3, 3]) > ex.config.locked_leaf_rad


def turn_and_unlatch(ex) -> None:
    """Turn the handle (when the plan does), probe the swing by touch (where the settings ask:
    :mod:`.probe`, which raises ``SwingFound`` on a swing other than the plan's), then pull or
    push the bolt clear of the strike; one
    retry with the handle turned further when the leaf did not give. A turn that stalls, or a
    stall or a leaf still not opened after that retry, raises ``Latched`` (as the follower does
    for a hand pressing hard or slipping off before the leaf gave): the executor regrasps once,
    then reports the door locked."""
    c = ex.config
    tries = handle_tries(ex)
    unlatch = ex.ref.phase_span("unlatch")
    turn = ex.ref.phase_span("turn")
    if turn is not None:
        X0 = ex.measured_hand().copy()
        tries.turns += 1
        try:
            follow(ex, turn[1])
        except Stall as stall:
            if stall.phase != "turn" or not ex.holding:
                raise
            raise Latched("turn", f"the handle does not turn ({stall.why})") from stall
        tries.turned_rad.append(_hand_turn_rad(X0, ex.measured_hand()))
    if unlatch is None:
        return
    if c.swing_probe and not ex.swing_found:
        ex.swing_found = probe_swing(ex)
        planned = "push" if planned_push(ex) else "pull"
        if ex.swing_found in ("push", "pull") and ex.swing_found != planned:
            raise SwingFound(ex.swing_found, planned)
    if ex.plan.base_pushes:  # the base's front presses the leaf open (pass_through.plan_body_push)
        ex.io.allow_door_contact(PASS_CONTACT_PARTS)
        # the wheels spin on where a leaf that does not give holds the base: dead reckoning would
        # believe it moved on, the scans do not (the base held back is the leaf not giving)
        ex.io.set_localisation_mode("global")
    # where the base pushes the leaf open, a retry is the executor's regrasp (which drives the
    # base back), not a further turn from where the base now stands
    retries = 0 if ex.plan.base_pushes else c.retries
    for attempt in range(retries + 1):
        tries.unlatches += 1
        try:
            follow(ex, unlatch[1])
        except Stall as stall:
            if stall.phase != "unlatch":
                raise
            if attempt >= retries:
                if leaf_has_given(ex):
                    raise
                raise Latched("unlatch", f"the leaf does not give ({stall.why})") from stall
            turn_further(ex, unlatch[0], stall.why)
            continue
        if ex.door_model.leaf_angle(ex.measured_hand()[:3, 3]) >= c.unlatch_open_rad:
            return
        if attempt >= retries:
            raise Latched("unlatch", "the leaf did not open")
        turn_further(ex, unlatch[0], "the leaf did not open")


def turn_further(ex, unlatch_start: float, why: str) -> None:
    """One retry of the unlatch with the handle turned (pressed) further."""
    ex.retries.append(("unlatch", f"{why}: turn further"))
    ex.record.event(ex.time_s, f"unlatch retry: {why}")
    ex.extra_turn += ex.config.retry_overturn_rad
    ex.extra_depress += ex.config.retry_overdepress_m
    ex.tau = unlatch_start


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


def locked_cause(ex) -> str:
    """The robot's verdict after its bounded try, saying what it tried and the largest hand force
    of those tries, e.g. "locked: the handle turned twice and the leaf did not give (peak 48 N)",
    "locked: the handle did not turn, tried twice (peak 33 N)" (every turn stalled or slipped);
    starts with :data:`pipeline.execution.passage.LOCKED_CAUSE_PREFIX`. How far the hand turned
    is said, not judged: a lever or knob held by a pinch slides between the pads when it is
    blocked, so the hand turns nearly as far on a locked latch bolt as on a deadbolt."""
    tries = handle_tries(ex)
    peak = max([0.0] + [ex.phase_peaks.get(p, 0.0) for p in ("turn", "unlatch", "swing")])
    if ex.handle.type in _TURNING:
        begun, done = max(tries.turns, 1), len(tries.turned_rad)
        turned = f"; the hand turned {np.rad2deg(max(tries.turned_rad)):.0f}°" if done else ""
        if done == 0:  # every turn stalled or slipped off: the handle itself held
            return f"{LOCKED_CAUSE_PREFIX}: the handle did not turn, tried {_times(begun)} (peak {peak:.0f} N)"
        what = f"the handle turned {_times(done)}" + (f" in {begun} tries" if done < begun else "")
    else:
        verb = "pressed" if ex.handle.type == "push_bar" else "tried"
        what, turned = f"the bar was {verb} {_times(max(tries.unlatches, 1))}", ""
    return f"{LOCKED_CAUSE_PREFIX}: {what} and the leaf did not give (peak {peak:.0f} N{turned})"
