"""A pass through a push door in MuJoCo: the robot holds the leaf wide open, drives into the
doorway, lets go and drives through, or leans on the closed leaf with its base and pushes it open
(a closer too strong for the hand); the referee judges the true base's footprint beyond it."""

from dataclasses import replace

import numpy as np

from pipeline.execution.passage import footprint_beyond_doorway, start_side
from pipeline.execution.trial import TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.physics.dynamics import DynamicsRanges, nominal_door_dynamics, sample_door_dynamics
from pipeline.planning.scenarios import door_in_wall_map, make_case


def test_the_robot_gets_through_a_push_door_against_its_closer():
    index, seed = 8, trial_seed(1, 8)  # cw/+y knob: a push door
    case = make_trial_case(index, seed)
    # standard mechanics, drawn: an EN 1154 size-3 closer on a 50-kg leaf
    dynamics = sample_door_dynamics(np.random.default_rng(0), case.door, "knob", DynamicsRanges.standard())
    assert dynamics.closer_size == 3 and not dynamics.locked
    # the hand holds the leaf open (the body push, the first way, is the next test's)
    config = TrialConfig(mode="oracle", pass_through=True, record=True,
                         plan=replace(TrialConfig().plan, pass_body_push=False))
    result, record = run_trial(index, seed, config, dynamics=dynamics)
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


def test_the_base_pushes_open_a_door_too_heavy_for_the_hand_and_drives_through():
    index, seed = 7, trial_seed(1, 7)  # cw/+y lever: a push door
    config = TrialConfig(mode="oracle", pass_through=True, record=True, dynamics=DynamicsRanges.standard())
    result, record = run_trial(index, seed, config)
    # an EN 1154 size-4 closer on this leaf: a person needs over 60 N at the handle, more than the
    # still-latched check lets the hand push (the hand swing calls it locked)
    assert result.dynamics["closer_size"] == 4 and result.force_to_open_n > 60.0 and not result.locked
    assert result.passed and result.outcome == "passed", result.cause
    assert result.peak_force_n < 60.0  # the base, not the hand, moved the leaf
    phases = list(dict.fromkeys(record.phase))
    assert "hold_open" not in phases and phases.index("unlatch") < phases.index("pass")
    latched = record.arrays["latched"][np.isin(record.phase, ["swing", "release", "retreat", "pass"])]
    assert not latched.any()  # the bolt stayed out once the base had the leaf off the strike


def test_a_locked_door_the_base_leans_on_is_reported_locked():
    index, seed = 5, trial_seed(0, 5)  # ccw/-y pull bar on a push door, with a deadbolt
    result, _ = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, dynamics=DynamicsRanges.standard()))
    assert result.locked and result.reported_locked and result.outcome == "locked", result.cause
    assert not result.opened and not result.passed
    assert result.max_leaf_angle_deg < 1.0


def test_a_pull_door_without_a_closer_is_left_open_and_passed_round_its_edge():
    index, seed = 13, trial_seed(1, 13)  # cw/-y pull bar, no closer
    result, record = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, record=True,
                                                        dynamics=DynamicsRanges.standard()))
    assert not result.push and result.dynamics["closer_size"] == 0
    assert result.passed and result.outcome == "passed", result.cause
    assert any("pulls towards closed" in e for _, e in record.events)
    leaf = record.arrays["leaf_angle_rad"][np.asarray(record.phase) == "pass"]
    assert leaf.min() > np.deg2rad(80.0)  # it stood open while the base went round and through


def test_a_pull_door_a_closer_would_shut_is_let_go_and_not_driven_round():
    index, seed = 15, trial_seed(1, 15)  # ccw/+y knob, EN 1154 size-3 closer
    result, record = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, record=True,
                                                        dynamics=DynamicsRanges.standard()))
    assert not result.push and result.dynamics["closer_size"] == 3
    assert result.opened and not result.passed and result.outcome == "opened_stopped"
    assert "a closer pulls the pull door's leaf back" in result.cause
    assert "pass" not in set(record.phase)  # the base never set off round the closing leaf


def test_a_pull_bar_catch_the_pinch_slips_on_is_pulled_open_by_a_hook():
    index, seed = 16, trial_seed(0, 16)  # ccw/+y pull bar on a pull door: a 54 N roller catch, no closer
    hooked, _ = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, dynamics=DynamicsRanges.standard()))
    assert hooked.handle_release_force_n > 50.0 and not hooked.locked
    assert hooked.passed and hooked.outcome == "passed", hooked.cause
    # the pinch from the front slides along the bar before the catch lets go: the robot gives up
    plan = replace(TrialConfig().plan, pull_bar_hook=False)
    pinched, _ = run_trial(index, seed, TrialConfig(mode="oracle", pass_through=True, plan=plan,
                                                    dynamics=DynamicsRanges.standard()))
    assert not pinched.opened and pinched.outcome in ("locked", "not_opened"), pinched.cause


def test_a_pull_door_in_a_corridor_is_passed_by_a_sideways_strafe():
    door = make_case(0, ("ccw", "+y", "lever")).door  # a pull door from +y
    # the corridor's far wall 0.65 m past the leaf's reach at 90°: round the leaf's edge there is
    # no room to turn the base to face through, so it strafes through side-on
    wall_y = door.width + 0.65
    occupancy = door_in_wall_map(np.asarray(door.X_WD), door.width, boxes_D=((-3.0, wall_y, 4.0, wall_y + 0.1),))
    yaw_WD = float(np.arctan2(door.X_WD[1][0], door.X_WD[0][0]))
    p = np.asarray(door.X_WD) @ np.array([door.width / 2.0, 1.0, 0.0, 1.0])
    case = replace(make_trial_case(0, trial_seed(1, 0)), door=door, face="+y", occupancy=occupancy,
                   start_xytheta=np.array([p[0], p[1], yaw_WD - np.pi / 2.0]))
    result, record = run_trial(0, trial_seed(1, 0), TrialConfig(mode="oracle", pass_through=True, record=True,
                                                                scene="plain"),
                               case=case, dynamics=nominal_door_dynamics(door, "lever"))
    assert result.passed and result.outcome == "passed", result.cause
    passing = np.asarray(record.phase) == "pass"
    headings = record.arrays["base_xytheta"][passing, 2] - yaw_WD
    assert np.all(np.cos(headings) > np.cos(np.deg2rad(10.0)))  # side-on all the way through
