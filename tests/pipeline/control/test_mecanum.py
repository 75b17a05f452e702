"""Mecanum kinematics: round trips and the signs of the X-configuration."""

import numpy as np
import pytest

from pipeline.control.mecanum import (
    MecanumConfig,
    fk_matrix,
    forward_kinematics,
    ik_matrix,
    inverse_kinematics,
    mecanum_config_from_base,
    saturate_wheel_speeds,
)

CONFIG = MecanumConfig(wheel_radius_m=0.08, lx_m=0.3, ly_m=0.2, max_wheel_speed_rad_s=12.0)


def test_fk_of_ik_is_identity_on_twists():
    twists = np.random.default_rng(0).normal(size=(200, 3))
    np.testing.assert_allclose(forward_kinematics(inverse_kinematics(twists, CONFIG), CONFIG), twists, atol=1e-12)
    np.testing.assert_allclose(fk_matrix(CONFIG) @ ik_matrix(CONFIG), np.eye(3), atol=1e-12)


def test_ik_of_fk_projects_onto_slip_free_wheel_speeds():
    wheels = np.random.default_rng(1).normal(size=(100, 4))
    projected = inverse_kinematics(forward_kinematics(wheels, CONFIG), CONFIG)
    # Idempotent, and the removed part is the one wheel-speed pattern that moves nothing:
    # front wheels against rear wheels (+, +, -, -), which only fights the rollers.
    np.testing.assert_allclose(inverse_kinematics(forward_kinematics(projected, CONFIG), CONFIG), projected, atol=1e-12)
    residual = wheels - projected
    pattern = np.array([1.0, 1.0, -1.0, -1.0]) / 2.0
    np.testing.assert_allclose(residual, np.outer(residual @ pattern, pattern), atol=1e-12)
    np.testing.assert_allclose(forward_kinematics(pattern, CONFIG), 0.0, atol=1e-12)


def test_x_configuration_signs():
    forward = inverse_kinematics([0.8, 0.0, 0.0], CONFIG)
    np.testing.assert_allclose(forward, 10.0)  # v / r on every wheel
    left = inverse_kinematics([0.0, 0.8, 0.0], CONFIG)  # strafe +y: fl and rr backward
    np.testing.assert_allclose(left, [-10.0, 10.0, 10.0, -10.0])
    turn = inverse_kinematics([0.0, 0.0, 1.0], CONFIG)  # ccw: left wheels backward
    np.testing.assert_allclose(turn, np.array([-1.0, 1.0, -1.0, 1.0]) * 0.5 / 0.08)


def test_saturation_keeps_the_twist_direction():
    wheels = inverse_kinematics(np.array([[1.5, -1.0, 0.7], [0.1, 0.0, 0.0]]), CONFIG)
    limited = saturate_wheel_speeds(wheels, CONFIG.max_wheel_speed_rad_s)
    assert np.abs(limited[0]).max() == pytest.approx(12.0)
    np.testing.assert_allclose(limited[1], wheels[1])  # within the limit: untouched
    twist = forward_kinematics(limited[0], CONFIG)
    np.testing.assert_allclose(twist / np.linalg.norm(twist), np.array([1.5, -1.0, 0.7]) / np.linalg.norm([1.5, -1.0, 0.7]))


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="wheel_radius_m"):
        MecanumConfig(wheel_radius_m=0.0)
    with pytest.raises(ValueError, match="twist_M"):
        inverse_kinematics(np.zeros(4), CONFIG)
    with pytest.raises(ValueError, match="wheel_speeds"):
        forward_kinematics(np.zeros(3), CONFIG)


def test_config_follows_a_robot_description():
    class Base:  # the attributes the robot model's base parameters carry
        wheel_radius_m, lx_m, ly_m = 0.1, 0.3, 0.25

    config = mecanum_config_from_base(Base(), max_wheel_speed_rad_s=9.0)
    assert (config.wheel_radius_m, config.lx_m, config.ly_m, config.max_wheel_speed_rad_s) == (0.1, 0.3, 0.25, 9.0)
    with pytest.raises(ValueError, match="base"):
        mecanum_config_from_base(object())
