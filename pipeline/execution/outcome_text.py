"""A trial's outcome in one plain sentence, as the console, the job log and the 3D view's panel say
it (web/js/outcome.js says the same in the browser): passed through, opened, opened but stopped
(and why), not opened, or locked. From a result as ``TrialResult.to_json()`` writes it; a result
stored before outcomes existed gets its outcome from success, cause and after_open."""

from __future__ import annotations

from pipeline.execution.passage import OUTCOMES, classify_outcome, is_locked_report

__all__ = ["outcome_of_result", "outcome_sentence"]


def outcome_of_result(result: dict) -> str:
    """One of :data:`pipeline.execution.passage.OUTCOMES`."""
    outcome = result.get("outcome") or ""
    if outcome in OUTCOMES:
        return outcome
    if outcome:
        raise ValueError(f"result.outcome: one of {OUTCOMES}, got {outcome!r}")
    cause = str(result.get("cause") or "")
    opened = bool(result.get("success")) if result.get("opened") is None else bool(result["opened"])
    return classify_outcome(opened, result.get("passed"), cause if is_locked_report(cause) else "",
                            str(result.get("after_open") or ""))


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


def outcome_sentence(result: dict) -> str:
    """E.g. "passed through the door, opened in 12.4 s, peak hand force 38 N"; "opened in 17.4 s,
    then stopped: hand force over the limit (90 N), …"; "locked: the robot tried the handle twice
    and reported the door locked, …"; "not opened: why"."""
    outcome = outcome_of_result(result)
    force = f"peak hand force {float(result.get('peak_force_n') or 0.0):.0f} N"
    t_open = result.get("time_to_open_s")
    opened = f"opened in {t_open:.1f} s" if t_open is not None else "opened"
    cause = str(result.get("cause") or "")
    if outcome == "passed":
        return f"passed through the door, {opened}, {force}"
    if outcome == "opened":
        return f"{opened}, {force}"
    if outcome == "opened_stopped":
        why = result.get("after_open") or cause or "the robot did not get through the doorway"
        return f"{opened}, then stopped: {why}, {force}"
    if outcome == "locked":
        tries = _times(len(result.get("retries") or []) + 1)
        wrong = " (the door was not locked)" if result.get("locked") is False else ""
        return f"locked: the robot tried the handle {tries} and reported the door locked{wrong}, {force}"
    return f"not opened: {cause}"
