"""The PID law (Eq. 1) and its anti-windup."""

import numpy as np
import pytest

from pipeline.control.pid import PidConfig, pid_init, pid_law, pid_step


def test_unsaturated_step_is_eq1_with_euler_integral_and_difference():
    config = PidConfig(kp=1.3, ki=0.7, kd=0.05, anti_windup="none")
    dt = 0.01
    errors = np.random.default_rng(0).normal(size=(50, 3))
    state = pid_init(3)
    for k, e in enumerate(errors):
        u, u_raw, state = pid_step(config, state, e, dt)
        rate = np.zeros(3) if k == 0 else (e - errors[k - 1]) / dt
        expected = pid_law(e, errors[: k + 1].sum(axis=0) * dt, rate, config)
        np.testing.assert_allclose(u, expected, atol=1e-12)
        np.testing.assert_allclose(u_raw, u)


def _run_first_order_plant(mode, setpoints, dt=0.01, tau=0.05, gain=20.0):
    """Speed loop on a first-order motor; returns (speeds, integral terms)."""
    config = PidConfig(kp=0.15, ki=3.0, u_max=1.0, anti_windup=mode)
    state, speed = pid_init(1), np.zeros(1)
    speeds, integrals = [], []
    lag = np.exp(-dt / tau)
    for target in setpoints:
        u, _, state = pid_step(config, state, np.array([target]) - speed, dt)
        speed = lag * speed + (1 - lag) * gain * u
        speeds.append(speed[0])
        integrals.append(state.integral_term[0])
    return np.array(speeds), np.array(integrals)


@pytest.mark.parametrize("mode", ["clamp", "back_calculation"])
def test_anti_windup_bounds_the_integrator_and_the_overshoot(mode):
    # 2 s asking for 30 rad/s from a motor that reaches 20 at full command, then 10 rad/s.
    setpoints = np.r_[np.full(200, 30.0), np.full(300, 10.0)]
    speeds_none, integral_none = _run_first_order_plant("none", setpoints)
    speeds, integral = _run_first_order_plant(mode, setpoints)
    assert integral_none[199] > 15.0  # the plain integrator charges ~ki * 10 rad/s * 2 s
    assert np.abs(integral[:200]).max() <= 1.0 + 1e-9  # held at the actuator's range
    # After the drop, the wound-up loop stays at full speed; the protected one settles at once.
    assert speeds_none[200:260].max() > 19.0
    assert np.abs(speeds[260:] - 10.0).max() < 0.05
    assert np.argmax(np.abs(speeds_none[200:] - 10.0) < 0.5) > 5 * np.argmax(np.abs(speeds[200:] - 10.0) < 0.5)


def test_output_saturates_and_bad_config_is_named():
    config = PidConfig(kp=10.0, u_max=0.5)
    u, u_raw, _ = pid_step(config, pid_init(2), np.array([1.0, -1.0]), 0.01)
    np.testing.assert_allclose(u, [0.5, -0.5])
    np.testing.assert_allclose(u_raw, [10.0, -10.0])
    with pytest.raises(ValueError, match="anti_windup"):
        PidConfig(kp=1.0, anti_windup="magic")
    with pytest.raises(ValueError, match="kp"):
        PidConfig(kp=-1.0)
    with pytest.raises(ValueError, match="dt_s"):
        pid_step(config, pid_init(2), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="error"):
        pid_step(config, pid_init(2), np.zeros(3), 0.01)
