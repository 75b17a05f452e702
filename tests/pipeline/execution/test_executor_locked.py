"""The robot's own verdict on a locked door, in physics with the standard door mechanics: after its
bounded try (the handle turned or the bar worked, a regrasp and one more try) it stops and says
"locked", with its pushing and pulling kept well under the hand force limit; a door that is not
locked and opens is not reported locked. Every error source off, planned on the true door (the
trial's public pieces only, as in test_executor_stops.py)."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.execution.errors import ErrorConfig
from pipeline.execution.executor import ExecutorConfig
from pipeline.execution.passage import LOCKED_CAUSE_PREFIX
from pipeline.execution.trial import TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.physics.dynamics import DynamicsRanges, sample_door_dynamics
from pipeline.robot.model import load_default_robot

EXACT = ErrorConfig(prior=False, localisation=False, arm_kinematics=False, camera_mount=False, door_dynamics=False)
# plain scenes: these doors were picked for what the tries do on them, and a dressed scene's cabinet in
# the map moves the localiser's belief by a millimetre and the tries' forces with it (dressed, door 0's
# deadbolt tries peak at 76 N: docs/trials.md#scenes-with-what-real-doors-have-around-them)
ORACLE = TrialConfig(mode="oracle", errors=EXACT, dynamics=DynamicsRanges.standard(), scene="plain")
LIMIT_N = ExecutorConfig().hand_force_limit_n
# "well under the limit": the tries are capped at latched_cap_force_n (55 N); a period's overshoot
# past it is allowed, the limit's last 15 % is not
BOUND_N = 0.85 * LIMIT_N


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def _trial(robot, index: int, draw: int, **dynamics):
    """Door ``index`` (TRIAL_COMBINATIONS' order) with the standard profile's draw ``draw``,
    changed by ``dynamics``."""
    case = make_trial_case(index, trial_seed(0, index))
    handle = case.door.handle_on(case.face)
    dyn = replace(sample_door_dynamics(np.random.default_rng(draw), case.door, handle.type, DynamicsRanges.standard()),
                  **dynamics)
    result, _ = run_trial(index, trial_seed(0, index), ORACLE, robot=robot, case=case, dynamics=dyn)
    return result


@pytest.mark.parametrize("lock_type", [1.0, 2.0])
def test_a_locked_lever_door_is_reported_locked_after_two_tries_under_the_force_bound(robot, lock_type):
    # door 0: a lever on a pull door, a size 3 closer and a bolt with friction (draw 0); lock 1:
    # the handle does not turn (the lever slides in the pinch), 2: a deadbolt, the handle turns
    r = _trial(robot, 0, 0, locked=1.0, lock_type=lock_type)
    assert r.locked and r.reported_locked and r.outcome == "locked", (r.outcome, r.cause)
    assert r.cause.startswith(f"{LOCKED_CAUSE_PREFIX}: the handle turned twice and the leaf did not give"), r.cause
    assert not r.success and not r.opened and r.max_leaf_angle_deg < 1.0
    assert len(r.retries) == 1 and r.stopped_phase in ("turn", "unlatch", "swing")
    assert r.peak_force_n < BOUND_N, f"the tries pushed to {r.peak_force_n:.0f} N"
    assert f"(peak {r.peak_force_n:.0f} N" in r.cause


def test_a_locked_pull_bar_door_is_reported_locked_not_pulled_to_the_limit(robot):
    # door 2: a pull bar on a pull door, a deadbolt (a pull bar's lock; the draw has no closer)
    r = _trial(robot, 2, 0, locked=1.0, lock_type=2.0)
    assert r.reported_locked and r.outcome == "locked", (r.outcome, r.cause)
    assert r.cause.startswith(f"{LOCKED_CAUSE_PREFIX}: the bar was tried twice and the leaf did not give"), r.cause
    assert r.peak_force_n < BOUND_N and not r.opened


def test_an_unlocked_standard_door_that_opens_is_not_reported_locked(robot):
    # door 4: a knob on a push door, no closer, a leaf that rubs its frame (draw 4)
    r = _trial(robot, 4, 4)
    assert not r.locked and r.dynamics["rub_moment_nm"] > 0.0
    assert r.opened and r.success and not r.reported_locked and r.outcome == "opened", (r.outcome, r.cause)
    assert not r.cause.startswith(LOCKED_CAUSE_PREFIX)


def test_a_lever_that_does_not_turn_is_reported_locked_saying_so(robot):
    # door 14 of seed 2 in prior mode (the map's errors on), its standard draw 14 with the latch
    # bolt locked: the lever slides out of the pinch while the hand turns it, twice
    index, seed = 14, trial_seed(2, 14)
    case = make_trial_case(index, seed)
    assert case.door.handle_on(case.face).type == "lever"
    dyn = replace(sample_door_dynamics(np.random.default_rng(index), case.door, "lever", DynamicsRanges.standard()),
                  locked=1.0, lock_type=1.0)
    # a plain scene: this door was picked for what its grasp does, and a cabinet in the map moves
    # the localiser's scans and with them the grasp (the dressed door is reported locked at the unlatch)
    r, _ = run_trial(index, seed, TrialConfig(mode="prior", dynamics=DynamicsRanges.standard(), scene="plain"),
                     robot=robot, case=case, dynamics=dyn)
    assert r.reported_locked and r.stopped_phase == "turn", (r.outcome, r.cause)
    assert r.cause.startswith(f"{LOCKED_CAUSE_PREFIX}: the handle did not turn, tried twice"), r.cause
    assert "slid out of the grip while turning" in r.retries[0][1] and r.peak_force_n < BOUND_N


def test_the_hand_keeps_a_lever_turned_about_its_spindle_while_it_pulls(robot):
    """Stiff about the lever's spindle in the unlatch (the planned handle's axis), not about the
    reference's last rotation step, which the unlatch's first centimetres tilt: held about that,
    this lever (seed 1 door 0: a 2 N·m spring, the bolt out only past 89 % of its travel) sprang
    back 13° in the hand as the pull began."""
    index, seed = 0, trial_seed(1, 0)
    case = make_trial_case(index, seed)
    _, record = run_trial(index, seed, TrialConfig(mode="oracle", record=True, dynamics=DynamicsRanges.standard()),
                          robot=robot)
    handle = case.door.handle_on(case.face)
    assert handle.type == "lever"
    spindle = (case.door.X_WD @ handle.X_DH)[:3, 2]
    phase = np.asarray(record.phase)
    q, base = record.arrays["q"], record.arrays["base_xytheta"]

    def turned_deg(k: int, k0: int) -> float:  # the hand's rotation about the spindle since sample k0
        R0 = robot.ee_pose(base[k0], q[k0])[:3, :3]
        R = R0.T @ robot.ee_pose(base[k], q[k])[:3, :3]
        w = R0 @ np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        return float(np.rad2deg(np.arcsin(np.clip(0.5 * w @ spindle, -1.0, 1.0))))

    turn = np.flatnonzero(phase == "turn")
    first_turn = turn[: int(np.argmax(np.diff(turn) > 1)) + 1] if np.any(np.diff(turn) > 1) else turn
    k0 = int(first_turn[0])
    pull = np.flatnonzero(phase == "unlatch")
    pull = pull[pull > first_turn[-1]][:60]  # the first try's pull, its first 1.2 s
    at_turn_end = abs(turned_deg(int(pull[0]) - 1, k0))
    assert at_turn_end > 40.0  # the plan's 40° and the executor's overturn
    held = [abs(turned_deg(int(k), k0)) for k in pull]
    assert at_turn_end - min(held) < 5.0, (at_turn_end, min(held))

