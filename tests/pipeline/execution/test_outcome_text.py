"""The outcome sentence the job log, the recording and the 3D view's panel say: every outcome in its
words, a stop after the opening never said as a clean opening, older results without an outcome
(the panel's own line: tests/web/test_trial_console.py)."""

import pytest

from pipeline.execution.outcome_text import outcome_of_result, outcome_sentence

BASE = {"mode": "perception", "time_to_open_s": 17.44, "peak_force_n": 90.2, "after_open": "", "cause": "",
        "retries": [], "stopped_phase": ""}


def test_each_outcome_in_its_words():
    assert outcome_sentence(dict(BASE, outcome="passed", success=True, passed=True)) == (
        "passed through the door, opened in 17.4 s, peak hand force 90 N")
    assert outcome_sentence(dict(BASE, outcome="opened", success=True)) == "opened in 17.4 s, peak hand force 90 N"
    after = "hand force over the limit (90 N mean over 50 ms > 80 N)"
    assert outcome_sentence(dict(BASE, outcome="opened_stopped", success=True, after_open=after)) == (
        f"opened in 17.4 s, then stopped: {after}, peak hand force 90 N")
    locked = dict(BASE, outcome="locked", success=False, time_to_open_s=None, locked=True, retries=[["unlatch", "x"]],
                  cause="locked: the handle turned twice and the leaf did not give (peak 52 N)")
    assert outcome_sentence(locked) == ("locked: the robot tried the handle twice and reported the door locked, "
                                        "peak hand force 90 N")
    assert "(the door was not locked)" in outcome_sentence(dict(locked, locked=False))
    assert outcome_sentence(dict(BASE, outcome="not_opened", cause="stalled: the leaf does not follow")) == (
        "not opened: stalled: the leaf does not follow")
    with pytest.raises(ValueError, match="result.outcome"):
        outcome_of_result(dict(BASE, outcome="ajar"))


def test_results_stored_before_outcomes():
    old = {k: v for k, v in BASE.items()}
    assert outcome_of_result(dict(old, success=True)) == "opened"
    assert outcome_of_result(dict(old, success=True, after_open="robot touched the wall (link2)")) == "opened_stopped"
    assert outcome_of_result(dict(old, success=False, cause="stalled")) == "not_opened"
