"""The executor's safety monitors on synthetic streams: each stop's threshold and window pinned
exactly (the physics trials that make each one fire are in test_executor_stops.py)."""

import numpy as np
import pytest

from pipeline.execution.executor import ExecutorConfig
from pipeline.execution.monitors import (ALLOWED_LEAF_CONTACT, ForceLimitMonitor, SaturationMonitor,
                                         forbidden_contact, hold_periods, joint_at_limit)
from pipeline.physics.world import Contact


def _first_stop(monitor: ForceLimitMonitor, forces_n) -> int | None:
    """1-based period at which the stream stops the robot, or None."""
    for k, f in enumerate(forces_n, start=1):
        if monitor.update(f) is not None:
            return k
    return None


def _executor_force_monitor(dt_s: float | None = None) -> ForceLimitMonitor:
    c = ExecutorConfig()
    return ForceLimitMonitor(c.hand_force_limit_n, c.force_limit_hold_s, dt_s or c.dt_s)


def test_the_executor_limit_is_80_n_as_a_mean_over_five_periods_at_100_hz():
    c = ExecutorConfig()
    assert (c.hand_force_limit_n, c.force_limit_hold_s, c.control_rate_hz) == (80.0, 0.05, 100.0)
    assert _executor_force_monitor().window_n == 5


def test_79_n_sustained_never_stops_81_n_stops_at_the_end_of_the_50_ms_window():
    assert _first_stop(_executor_force_monitor(), [79.0] * 10_000) is None
    # from rest, 81 N: the fifth period (50 ms at 100 Hz) is the first whose window is all 81 N
    assert _first_stop(_executor_force_monitor(), [0.0] * 20 + [81.0] * 100) == 20 + 5
    m = _executor_force_monitor()
    for f in [0.0] * 20 + [81.0] * 4:
        assert m.update(f) is None
    assert m.update(81.0) == pytest.approx(81.0)  # the mean it stops on


def test_at_1_khz_81_n_for_49_ms_does_not_stop_for_50_ms_it_does():
    ms = 0.001
    assert _executor_force_monitor(ms).window_n == 50
    assert _first_stop(_executor_force_monitor(ms), [0.0] * 100 + [81.0] * 49 + [0.0] * 1000) is None
    assert _first_stop(_executor_force_monitor(ms), [0.0] * 100 + [81.0] * 50 + [0.0] * 1000) == 150


def test_the_limit_is_strict_and_the_window_must_be_full():
    assert _first_stop(_executor_force_monitor(), [80.0] * 1000) is None
    assert _first_stop(_executor_force_monitor(), [80.0 + 1e-9] * 1000) == 5
    # the first four periods of a run cannot stop it, whatever the force
    m = _executor_force_monitor()
    assert [m.update(1000.0) for _ in range(4)] == [None] * 4
    assert m.update(1000.0) == pytest.approx(1000.0)
    m.reset()
    assert m.update(1000.0) is None


def test_the_limit_is_on_the_mean_one_spike_and_a_chatter_count_by_their_share_of_the_window():
    # one period of 400 N among zeros averages exactly 80 N: no stop; 401 N stops
    assert _first_stop(_executor_force_monitor(), [0.0] * 10 + [400.0] + [0.0] * 10) is None
    assert _first_stop(_executor_force_monitor(), [0.0] * 10 + [401.0] + [0.0] * 10) == 11
    # 0 / 170 N every other period: windows of two and three 170s (68 and 102 N mean)
    chatter = [0.0, 170.0] * 20
    assert _first_stop(_executor_force_monitor(), chatter) == 6  # the first window holding three
    # near the limit less than a full window over it suffices: 79 -> 81 N stops when more than
    # half the window reads 81 N (26 of 50 periods at 1 kHz: 80.04 N; 25 of 50 is exactly 80 N)
    assert _first_stop(_executor_force_monitor(0.001), [79.0] * 100 + [81.0] * 100) == 100 + 26


def test_torque_saturation_stops_after_twenty_saturated_periods_in_a_row():
    c = ExecutorConfig()
    assert hold_periods(c.torque_saturation_s, c.dt_s) == 20  # 0.2 s at 100 Hz
    m = SaturationMonitor(7, c.torque_saturation_s, c.dt_s)
    sat = np.zeros(7)
    sat[6] = 1.0
    for _ in range(19):
        assert m.update(sat) is None
    assert m.update(np.zeros(7)) is None  # one period below resets the count
    for _ in range(19):
        assert m.update(sat) is None
    assert m.update(sat) == 6
    # 0.999 of the limit counts as saturated, 0.9989 does not
    m = SaturationMonitor(7, c.torque_saturation_s, c.dt_s)
    assert all(m.update(np.full(7, 0.9989)) is None for _ in range(100))
    m = SaturationMonitor(7, c.torque_saturation_s, c.dt_s)
    assert [m.update(np.full(7, 0.999)) for _ in range(20)][-1] is not None
    with pytest.raises(ValueError, match="7 joints"):
        m.update(np.zeros(6))


def test_the_joint_saturated_longest_is_named():
    m = SaturationMonitor(3, 0.05, 0.01)  # 5 periods
    assert m.update([0.0, 1.0, 0.0]) is None
    assert m.update([0.0, 1.0, 0.0]) is None
    for _ in range(2):
        assert m.update([1.0, 1.0, 0.0]) is None
    assert m.update([1.0, 1.0, 1.0]) == 1


def test_joint_at_limit_within_a_milliradian_of_either_end():
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    assert joint_at_limit(np.zeros(3), lo, hi) is None
    assert joint_at_limit(np.array([0.0, 2.0 - 1.1e-3, -3.0 + 1.1e-3]), lo, hi) is None
    assert joint_at_limit(np.array([0.0, 2.0 - 0.9e-3, 0.0]), lo, hi) == 1
    assert joint_at_limit(np.array([0.0, 0.0, -3.0 + 0.9e-3]), lo, hi) == 2
    assert joint_at_limit(np.array([1.5, -2.5, 0.0]), lo, hi) == 0  # past both: the first


def test_only_the_hand_may_touch_the_door_and_nothing_may_touch_a_wall():
    hand_on_door = [Contact(part, env, 5.0) for part in ALLOWED_LEAF_CONTACT for env in ("leaf", "handle")]
    assert forbidden_contact(hand_on_door) is None
    for part in ("link5", "link7", "camera_link", "base_link"):
        for env in ("leaf", "handle"):
            c = Contact(part, env, 1.0)
            assert forbidden_contact(hand_on_door + [c]) is c
    for part in ("finger_left", "gripper_base", "link3", "base_link"):
        c = Contact(part, "walls", 1.0)
        assert forbidden_contact([c]) is c
    first, second = Contact("link4", "leaf", 1.0), Contact("link2", "walls", 1.0)
    assert forbidden_contact([Contact("tcp", "handle", 1.0), first, second]) is first


@pytest.mark.parametrize("hold_s, dt_s", [(0.05, 0.0), (0.05, -0.01), (-0.1, 0.01), (float("nan"), 0.01)])
def test_hold_periods_refuses_a_bad_period_or_hold(hold_s, dt_s):
    with pytest.raises(ValueError):
        hold_periods(hold_s, dt_s)
