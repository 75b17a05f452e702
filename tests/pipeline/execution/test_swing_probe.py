"""The swing found by touch (issue 29): after the handle is turned, a guarded push, then a pull,
read from the wrist force and the hand's path; a swing other than the map's is a replan on the
door with its swing flipped. MuJoCo trials on light doors (gentle mechanics, a small closer)."""

import numpy as np
import pytest

from pipeline.execution.executor_config import ExecutorConfig
from pipeline.execution.map_errors import GrossMapErrorConfig
from pipeline.execution.swing_replan import flipped_swing, probe_runs
from pipeline.execution.trial import TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.physics.dynamics import mechanics_ranges

CAP = ExecutorConfig().probe_force_n


def _config(swing_error: bool, probe: str = "auto") -> TrialConfig:
    return TrialConfig(mode="prior", scene="plain", map_errors="gross", swing_probe=probe, record=True,
                       gross=GrossMapErrorConfig(share=1.0 if swing_error else 0.0, kinds=("swing",)),
                       dynamics=mechanics_ranges("gentle"))


def _push_resistance(record, case) -> np.ndarray:
    """The wrist force's component resisting a push into the leaf [N], per sample of the probe."""
    n_face = case.door.X_WD[:3, 1] * (1.0 if case.face == "+y" else -1.0)  # the robot's side's normal
    probe = np.asarray(record.phase) == "probe"
    return record.arrays["force_W"][probe] @ n_face


def test_a_pull_door_the_map_calls_push_is_found_by_touch_never_pushed_hard_and_opened():
    index, seed = 0, trial_seed(0, 0)  # ccw/+y lever: a pull door, a 4 N·m closer
    case = make_trial_case(index, seed)
    result, record = run_trial(index, seed, _config(swing_error=True), case=case)
    assert result.map_error == "swing" and not result.push
    assert result.swing_by_touch == "pull" and result.swing_by_touch_right is True
    assert result.success and result.replans >= 1, result.cause
    events = [text for _, text in record.events]
    assert "swing: found pull by touch, the map says push" in events
    assert events.index("swing: found pull by touch, the map says push") < events.index("plan done")
    # the push came first, on the stop: it did not give, and was capped far below the limit
    push, pull = result.probe_readings
    assert push[0] == "push" and not push[3] and push[1] < 6.0
    assert pull[0] == "pull" and pull[3] and pull[1] >= 12.0
    resist = _push_resistance(record, case)
    assert resist.size and resist.max() <= CAP + 8.0  # the cap, with one filtered period's overshoot
    probe = np.asarray(record.phase) == "probe"
    assert np.linalg.norm(record.arrays["force_W"][probe], axis=1).max() < 80.0
    # the true leaf: on its stop through the push (a pull door does not open away from the robot)
    assert record.arrays["leaf_angle_rad"][probe].min() > -np.deg2rad(0.5)
    # without the probe the same map fails this door
    blind, _ = run_trial(index, seed, _config(swing_error=True, probe="never"), case=case)
    assert not blind.success and blind.swing_by_touch == ""


def test_a_push_door_the_map_calls_pull_is_found_by_touch_and_opened():
    index, seed = 3, trial_seed(0, 3)  # ccw/-y lever: a push door, a 5 N·m closer
    result, record = run_trial(index, seed, _config(swing_error=True))
    assert result.map_error == "swing" and result.push
    assert result.swing_by_touch == "push" and result.swing_by_touch_right is True
    assert result.success and result.replans >= 1, result.cause
    assert [r[0] for r in result.probe_readings] == ["push"]  # it gave at once: no pull
    assert "swing: found push by touch, the map says pull" in [text for _, text in record.events]


def test_on_a_rightly_mapped_door_the_probe_finds_the_maps_swing_and_the_plan_goes_on():
    index, seed = 2, trial_seed(0, 2)  # ccw/+y pull bar: a pull door
    case = make_trial_case(index, seed)
    result, record = run_trial(index, seed, _config(swing_error=False, probe="always"), case=case)
    assert result.map_error == "none" and not result.push
    assert result.swing_by_touch == "pull" and result.swing_by_touch_right is True
    assert result.success and result.replans == 0, result.cause
    # a pull door pushed first: the push stays at the cap
    assert _push_resistance(record, case).max() <= CAP + 8.0
    assert "probe" in record.phase and not any(t.startswith("swing: found") for _, t in record.events)


def test_when_the_probe_runs_and_what_a_flip_changes():
    assert probe_runs("auto", "gross") and not probe_runs("auto", "bounded") and not probe_runs("auto", "none")
    assert probe_runs("always", "bounded") and not probe_runs("never", "gross")
    assert probe_runs("auto", "none", "nomap") and not probe_runs("never", "none", "nomap")  # no map, no swing
    with pytest.raises(ValueError, match="swing_probe"):
        TrialConfig(swing_probe="sometimes")
    door = make_trial_case(0, trial_seed(0, 0)).door
    flipped = flipped_swing(door)
    assert flipped.swing != door.swing and flipped_swing(flipped).swing == door.swing
    assert np.array_equal(flipped.X_WD, door.X_WD) and flipped.handles is door.handles


def test_the_report_counts_the_swings_found_by_touch():
    from pipeline.execution.trial import TrialResult
    from pipeline.execution.trials import TrialEntry
    from pipeline.execution.trials_report import markdown_trials_report, summarise_trials

    def entry(index, push, found, right, opened, map_error, readings):
        result = TrialResult(
            index=index, seed=index, mode="prior", compliance=True, label="ccw/+y/lever", handle_type="lever",
            push=push, success=opened, cause="" if opened else "locked: …", after_open="", stopped_phase="",
            time_to_open_s=10.0 if opened else None, plan_duration_s=10.0, peak_force_n=30.0,
            peak_force_after_open_n=0.0, peak_force_phase="swing", max_leaf_angle_deg=85.0 if opened else 1.0,
            success_angle_deg=80.0, sim_time_s=14.0, wall_time_s=7.0, retries=[], replans=0, prior_error_mm=20.0,
            estimate_error_mm=None, estimate_found=None, dynamics={}, errors={}, opened=opened, map_error=map_error,
            swing_by_touch=found, swing_by_touch_right=right, probe_peak_force_n=31.0, probe_readings=readings)
        return TrialEntry(variant="prior", prior_scale=1.0, result=result)

    entries = [entry(0, False, "pull", True, True, "swing", [["push", 2.0, 26.5, False], ["pull", 22.0, 9.0, True]]),
               entry(1, True, "push", True, False, "swing", [["push", 21.0, 8.0, True]]),
               entry(2, True, "neither", None, False, "none", [["push", 1.0, 25.2, False], ["pull", 2.0, 25.1, False]]),
               entry(3, False, "", None, False, "swing", [])]
    report = summarise_trials(entries, {})
    g = report["variants"]["prior"]["swing_by_touch"]
    assert g == {"probed": 3, "right": 2, "wrong": 0, "neither": 1, "found_against_the_map": 2, "opened_after": 1,
                 "push_on_pull_peak_n": 26.5, "probe_peak_force_n": 31.0}
    assert "| prior | 3 | 2 | 0 | 1 | 2 (1) | 26 | 31 |" in markdown_trials_report(report)
