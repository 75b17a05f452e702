"""Closed-loop path tracking of the mecanum base with per-wheel PID."""

import numpy as np
import pytest

from pipeline.control.mecanum import MecanumConfig
from pipeline.control.tracking import TrackConfig, track_path


def _smooth(n, duration):
    t = np.linspace(0.0, duration, n)
    s = t / duration
    return t, 3 * s ** 2 - 2 * s ** 3  # zero velocity at both ends


def test_straight_path_is_tracked_within_a_centimetre():
    t, s = _smooth(61, 6.0)
    path = np.column_stack([3.0 * s, 0.5 * s, np.zeros_like(s)])
    result = track_path(path, t, TrackConfig(seed=1))
    assert result.max_position_error_m < 0.01
    assert result.final_position_error_m < 0.003
    assert result.max_heading_error_rad < np.deg2rad(0.5)
    assert result.saturated_fraction == 0.0


def test_curved_path_with_turning_and_strafing_is_tracked():
    t, s = _smooth(81, 8.0)
    phi = s * np.pi / 2
    path = np.column_stack([1.5 * np.sin(phi), 1.5 * (1 - np.cos(phi)), np.pi - 0.8 * phi])  # heading crosses +-pi
    result = track_path(path, t, TrackConfig(slip_std=0.05, seed=2))
    assert result.max_position_error_m < 0.015
    assert result.final_position_error_m < 0.003
    assert result.max_heading_error_rad < np.deg2rad(1.0)


def test_start_offset_is_corrected_and_noise_is_seeded():
    t, s = _smooth(41, 4.0)
    path = np.column_stack([2.0 * s, np.zeros_like(s), np.zeros_like(s)])
    result = track_path(path, t, TrackConfig(seed=3), start_xytheta=np.array([0.0, 0.1, 0.1]))
    assert result.position_error_m[0] == pytest.approx(0.1)
    assert result.final_position_error_m < 0.003
    again = track_path(path, t, TrackConfig(seed=3), start_xytheta=np.array([0.0, 0.1, 0.1]))
    other = track_path(path, t, TrackConfig(seed=4), start_xytheta=np.array([0.0, 0.1, 0.1]))
    np.testing.assert_array_equal(result.pose_xytheta, again.pose_xytheta)
    assert not np.array_equal(result.pose_xytheta, other.pose_xytheta)


def test_too_fast_path_saturates_wheels_but_respects_limits():
    t = np.linspace(0.0, 2.0, 21)
    path = np.column_stack([np.linspace(0.0, 3.0, 21), np.linspace(0.0, -3.0, 21), np.zeros(21)])
    config = TrackConfig(base=MecanumConfig(max_wheel_speed_rad_s=12.0), seed=5)
    result = track_path(path, t, config)
    assert np.abs(result.wheel_setpoint_rad_s).max() <= 12.0 + 1e-9
    assert np.abs(result.command).max() <= 1.0
    assert result.max_position_error_m > 0.3  # it cannot keep up, and says so in the errors
    # Saturated direction is kept: the base moves along the diagonal, not off it.
    assert np.abs(result.pose_xytheta[:, 0] + result.pose_xytheta[:, 1]).max() < 0.02


def test_bad_paths_raise_naming_the_field():
    with pytest.raises(ValueError, match="path_xytheta"):
        track_path(np.zeros((5, 2)), np.arange(5.0))
    with pytest.raises(ValueError, match="times"):
        track_path(np.zeros((5, 3)), np.array([0.0, 1.0, 1.0, 2.0, 3.0]))
