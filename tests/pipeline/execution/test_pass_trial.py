"""A pass through a push door in MuJoCo: the robot holds the leaf wide open, drives into the
doorway, lets go and drives through; the referee judges the true base's footprint beyond it."""

import numpy as np

from pipeline.execution.passage import footprint_beyond_doorway, start_side
from pipeline.execution.trial import TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.physics.dynamics import DynamicsRanges, sample_door_dynamics


def test_the_robot_gets_through_a_push_door_against_its_closer():
    index, seed = 8, trial_seed(1, 8)  # cw/+y knob: a push door
    case = make_trial_case(index, seed)
    # standard mechanics, drawn: an EN 1154 size-3 closer on a 50-kg leaf
    dynamics = sample_door_dynamics(np.random.default_rng(0), case.door, "knob", DynamicsRanges.standard())
    assert dynamics.closer_size == 3 and not dynamics.locked
    result, record = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, record=True),
                               dynamics=dynamics)
    assert result.pass_through and result.opened and result.passed, result.cause
    assert result.success and result.outcome == "passed" and result.cause == ""
    phases = set(record.phase)
    assert {"hold_open", "release", "retreat", "pass"} <= phases
    base = record.arrays["base_xytheta"]
    side = start_side(case.door, case.start_xytheta)
    assert footprint_beyond_doorway(case.door, base[-1], (0.6, 0.5), side, 0.05)
    leaf = record.arrays["leaf_angle_rad"]
    assert leaf.max() > np.deg2rad(85.0)  # wide open for the pass
    assert result.peak_force_n < 80.0


def test_without_a_pass_the_same_door_only_opens():
    index, seed = 8, trial_seed(1, 8)
    result, _ = run_trial(index, seed, TrialConfig(mode="oracle"))
    assert not result.pass_through and result.passed is None
    assert result.opened and result.success and result.outcome == "opened"
