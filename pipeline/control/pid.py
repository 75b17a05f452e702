"""The paper's PID law (Eq. 1), vectorised over channels (e.g. the four wheels):

    u = Kp e + Ki * integral(e dt) + Kd de/dt

with output saturation |u| <= u_max and anti-windup, so the integrator does not charge while the
actuator is saturated (the cause of the long overshoot after a saturated transient):
``clamp`` (conditional integration: stop integrating when saturated and the error would push
further into saturation) or ``back_calculation`` (bleed the integral term toward the saturated
output at rate kb: d(I)/dt = Ki e + kb (u_sat - u)). The derivative acts on the error through a
first-order low-pass (time constant ``derivative_filter_s``) and is zero on the first step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ANTI_WINDUP_MODES", "PidConfig", "PidState", "pid_law", "pid_init", "pid_step"]

ANTI_WINDUP_MODES = ("none", "clamp", "back_calculation")


@dataclass(frozen=True)
class PidConfig:
    """Gains in output units per error unit: kp [u/e], ki [u/(e s)], kd [u s/e].

    u_max: symmetric output saturation [u] (inf: none). anti_windup: none | clamp |
    back_calculation. tracking_gain_per_s: back-calculation gain kb [1/s]; None uses ki/kp
    (1/Ti, Astrom's rule of thumb), or 10/s for a pure I controller. derivative_filter_s: time
    constant of the derivative's low-pass [s], 0 for a raw difference.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    u_max: float = float("inf")
    anti_windup: str = "back_calculation"
    tracking_gain_per_s: float | None = None
    derivative_filter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "derivative_filter_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        if not self.u_max > 0:
            raise ValueError(f"u_max: expected > 0, got {self.u_max!r}")
        if self.anti_windup not in ANTI_WINDUP_MODES:
            raise ValueError(f"anti_windup: must be one of {ANTI_WINDUP_MODES}, got {self.anti_windup!r}")
        if self.tracking_gain_per_s is not None and not self.tracking_gain_per_s > 0:
            raise ValueError(f"tracking_gain_per_s: expected > 0, got {self.tracking_gain_per_s!r}")

    @property
    def kb_per_s(self) -> float:
        if self.tracking_gain_per_s is not None:
            return float(self.tracking_gain_per_s)
        return self.ki / self.kp if self.kp > 0 and self.ki > 0 else 10.0


@dataclass(frozen=True)
class PidState:
    """Per-channel state (n,): integral term Ki*integral(e) [u], last error [e], filtered de/dt [e/s]."""

    integral_term: np.ndarray
    previous_error: np.ndarray
    derivative: np.ndarray
    started: bool = False


def pid_law(error: np.ndarray, error_integral: np.ndarray, error_rate: np.ndarray, config: PidConfig) -> np.ndarray:
    """Eq. 1 as written: u = Kp e + Ki int(e) + Kd de/dt (no saturation)."""
    return config.kp * np.asarray(error) + config.ki * np.asarray(error_integral) + config.kd * np.asarray(error_rate)


def pid_init(n_channels: int) -> PidState:
    zeros = np.zeros(int(n_channels))
    return PidState(integral_term=zeros, previous_error=zeros, derivative=zeros, started=False)


def pid_step(config: PidConfig, state: PidState, error: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, PidState]:
    """One control period: returns (u_saturated (n,), u_unsaturated (n,), next state)."""
    if not dt_s > 0:
        raise ValueError(f"dt_s: expected > 0, got {dt_s!r}")
    error = np.asarray(error, dtype=float)
    if error.shape != state.integral_term.shape:
        raise ValueError(f"error: expected shape {state.integral_term.shape}, got {error.shape}")
    if state.started:
        tau = config.derivative_filter_s
        derivative = (tau * state.derivative + (error - state.previous_error)) / (tau + dt_s)
    else:
        derivative = np.zeros_like(error)
    # Forward-Euler integral, then the law; anti-windup decides what the integrator keeps.
    integral_candidate = state.integral_term + config.ki * error * dt_s
    u_raw = config.kp * error + integral_candidate + config.kd * derivative
    u_sat = np.minimum(np.maximum(u_raw, -config.u_max), config.u_max)  # np.clip's values, without its wrapper
    if config.anti_windup == "clamp":
        pushing_out = (u_raw != u_sat) & (np.sign(error) == np.sign(u_raw))
        integral_term = np.where(pushing_out, state.integral_term, integral_candidate)
    elif config.anti_windup == "back_calculation":
        kb_dt = min(config.kb_per_s * dt_s, 1.0)  # > 1 would over-correct and oscillate
        integral_term = integral_candidate + kb_dt * (u_sat - u_raw)
    else:
        integral_term = integral_candidate
    next_state = PidState(integral_term=integral_term, previous_error=error, derivative=derivative, started=True)
    return u_sat, u_raw, next_state
