"""Turn the handle and unlatch: the bolt pulled or pushed clear of the strike, judged by the
leaf's opening as the door model reads the hand; one more turn when it did not give."""

from __future__ import annotations

from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.interrupts import Stall, Stop

__all__ = ["turn_and_unlatch", "turn_further"]


def turn_and_unlatch(ex) -> None:
    """Turn the handle (when the plan does), then pull or push the bolt clear of the strike; one
    retry with the handle turned further when the leaf did not give."""
    c = ex.config
    unlatch = ex.ref.phase_span("unlatch")
    turn = ex.ref.phase_span("turn")
    if turn is not None:
        follow(ex, turn[1])
    if unlatch is None:
        return
    for attempt in range(c.retries + 1):
        try:
            follow(ex, unlatch[1])
        except Stall as stall:
            if stall.phase != "unlatch" or attempt >= c.retries:
                raise
            turn_further(ex, unlatch[0], stall.why)
            continue
        if ex.door_model.leaf_angle(ex.measured_hand()[:3, 3]) >= c.unlatch_open_rad:
            return
        if attempt >= c.retries:
            raise Stop("the latch did not release (the leaf did not open)", "unlatch")
        turn_further(ex, unlatch[0], "the leaf did not open")


def turn_further(ex, unlatch_start: float, why: str) -> None:
    """One retry of the unlatch with the handle turned (pressed) further."""
    ex.retries.append(("unlatch", f"{why}: turn further"))
    ex.record.event(ex.time_s, f"unlatch retry: {why}")
    ex.extra_turn += ex.config.retry_overturn_rad
    ex.extra_depress += ex.config.retry_overdepress_m
    ex.tau = unlatch_start
