"""Acceleration pass of the time parametrisation: known optimum, limits met, stops, bad input."""

import numpy as np
import pytest

from pipeline.planning.timing import AccelerationLimits, limit_acceleration, waypoint_accelerations


def test_straight_move_from_rest_to_rest_is_close_to_bang_bang():
    # 1 m in 40 equal steps at a = 0.5 m/s²: the time-optimal profile takes 2 sqrt(L / a) = 2.83 s
    x = np.linspace(0.0, 1.0, 41)[:, None]
    dt = limit_acceleration(x, np.full(40, 1e-3), AccelerationLimits((0.5,)))
    acc = waypoint_accelerations(x, dt, np.zeros(41, bool))
    assert np.max(np.abs(acc)) <= 0.5 * (1 + 1e-9)
    assert 2 * np.sqrt(1.0 / 0.5) <= dt.sum() <= 1.06 * 2 * np.sqrt(1.0 / 0.5)
    v = np.diff(x[:, 0]) / dt
    peak = int(np.argmax(v))
    assert np.all(np.diff(v[:peak + 1]) >= -1e-12) and np.all(np.diff(v[peak:]) <= 1e-12)  # up, then down


def test_random_paths_meet_every_limit_and_only_lengthen_segments():
    rng = np.random.default_rng(7)
    for trial in range(5):
        n, d = rng.integers(5, 120), rng.integers(1, 10)
        x = np.cumsum(rng.normal(0.0, 0.05, (n, d)), axis=0)
        dt0 = rng.uniform(0.005, 0.2, n - 1)
        a_max = rng.uniform(0.5, 8.0, d)
        rest = rng.random(n) < 0.1
        dt = limit_acceleration(x, dt0, AccelerationLimits(tuple(a_max)), rest=rest)
        assert np.all(dt >= dt0)
        acc = waypoint_accelerations(x, dt, rest)
        assert np.all(np.abs(acc) <= a_max * (1 + 1e-9)), trial


def test_gentle_trajectories_are_left_alone_and_stops_slow_the_robot():
    x = np.linspace(0.0, 0.01, 11)[:, None]
    dt0 = np.full(10, 1.0)
    np.testing.assert_array_equal(limit_acceleration(x, dt0, AccelerationLimits((1.0,))), dt0)
    fast = np.linspace(0.0, 2.0, 21)[:, None]
    free = limit_acceleration(fast, np.full(20, 0.01), AccelerationLimits((1.0,)))
    rest = np.zeros(21, bool)
    rest[10] = True
    stopped = limit_acceleration(fast, np.full(20, 0.01), AccelerationLimits((1.0,)), rest=rest)
    assert stopped.sum() > free.sum()  # two 1 m moves, each from rest, take longer than one 2 m move
    assert stopped.sum() == pytest.approx(2 * 2 * np.sqrt(1.0), rel=0.06)


def test_bad_input_is_refused_with_a_reason():
    with pytest.raises(ValueError, match="a_max"):
        AccelerationLimits((1.0, 0.0))
    with pytest.raises(ValueError, match="positions"):
        limit_acceleration(np.zeros((3, 1)), np.ones(3), AccelerationLimits((1.0,)))
    with pytest.raises(ValueError, match="a_max"):
        limit_acceleration(np.zeros((3, 2)), np.ones(2), AccelerationLimits((1.0,)))
    with pytest.raises(ValueError, match="durations"):
        limit_acceleration(np.zeros((3, 1)), np.array([1.0, 0.0]), AccelerationLimits((1.0,)))
