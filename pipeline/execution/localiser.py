"""Where the executor believes the base is: wheel odometry (encoders, with a wheel-radius
calibration error) dead-reckoned between updates of the AMCL-style particle filter on the
simulated corner LiDARs, which scan the map from the true pose. Never the true pose itself.

The LiDARs see the occupancy map, not the physics world: the door leaf (one small moving object)
is not in their scans.

While the hand works at the door the belief is *frozen* to odometry (:meth:`freeze`): the
filter's pose at that moment moved by the encoders alone, as ROS manipulation holds map→odom
still once a target is perceived. The filter's estimate jitters by a centimetre from update to
update; hand–eye coordination on it would jerk the arm by as much. The filter pauses meanwhile
and is followed again after :meth:`unfreeze`.

Once the hand holds the door and the base drives with the swing, odometry alone drifts (wheel
slip, the radius error: 5–8 cm over a swing on a mecanum base), and a hand commanded from a
drifting base lags or leads the leaf it holds. :meth:`follow_filter_slowly` keeps the freeze's
smoothness but lets the belief drift towards the filter's: the filter runs again, and the
correction between dead reckoning and it is low-passed (``slow_follow_time_s``) and rate-limited,
so the hand moves by millimetres per second, never by the filter's jumps.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.control.mecanum import MecanumConfig, fk_matrix
from pipeline.io.ros_map import OccupancyMap
from pipeline.localisation.lidar import LidarConfig, RayCaster, scan_points_M, simulate_scans
from pipeline.localisation.particle_filter import ParticleFilter, ParticleFilterConfig, wrap_angle

__all__ = ["LocaliserConfig", "Localiser"]


@dataclass(frozen=True)
class LocaliserConfig:
    """update_period_s: time between filter updates [s]; initial_std_xytheta: spread of the
    initial particle cloud around the believed start [m, m, rad]; odometry_radius_error: relative
    error of the wheel radius the odometry assumes [1]; n_particles: initial cloud size;
    lidar, filter: sensor and filter settings; slow_follow_time_s: time constant of the slow
    correction towards the filter while frozen [s]; slow_follow_max_mps [m/s],
    slow_follow_max_radps [rad/s]: its largest rate; seed: scans and filter."""

    update_period_s: float = 0.2
    initial_std_xytheta: tuple[float, float, float] = (0.05, 0.05, 0.03)
    odometry_radius_error: float = 0.02
    n_particles: int = 500
    lidar: LidarConfig = field(default_factory=lambda: LidarConfig(angular_resolution_rad=float(np.deg2rad(3.0))))
    filter: ParticleFilterConfig = field(default_factory=lambda: ParticleFilterConfig(n_min=200, n_max=800))
    slow_follow_time_s: float = 1.5
    slow_follow_max_mps: float = 0.02
    slow_follow_max_radps: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        if self.slow_follow_time_s <= 0 or self.slow_follow_max_mps < 0 or self.slow_follow_max_radps < 0:
            raise ValueError("slow_follow_*: the time constant must be > 0 and the rates >= 0")


class Localiser:
    """Odometry + particle filter. ``estimate`` (3,) is the belief after the latest step."""

    def __init__(self, occupancy: OccupancyMap, base: MecanumConfig, start_guess_xytheta: np.ndarray,
                 config: LocaliserConfig = LocaliserConfig()):
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self.base = replace(base, wheel_radius_m=base.wheel_radius_m * (1.0 + config.odometry_radius_error))
        self._fk_T = fk_matrix(self.base).T  # forward_kinematics' matrix, built once (this runs at 100 Hz)
        self.caster = RayCaster(occupancy)
        self.pf = ParticleFilter(occupancy, replace(config.filter, seed=config.seed + 1))
        self.odom = np.asarray(start_guess_xytheta, dtype=float).copy()
        self.pf.initialise(self.odom, np.asarray(config.initial_std_xytheta), self.odom, n=config.n_particles)
        self._pf_pose = self.odom.copy()
        self._odom_at_pf = self.odom.copy()
        self._since = 0.0
        self.estimate = self.odom.copy()
        self.covariance = np.diag(np.square(np.asarray(config.initial_std_xytheta, dtype=float)))
        self.updated_at_s = 0.0  # time of the filter's latest update, counted in steps' dt [s]
        self._clock_s = 0.0
        self.n_updates = 0
        self._frozen: tuple[np.ndarray, np.ndarray] | None = None  # (belief, odometry) at the freeze
        self._slow = False  # while frozen: follow the filter slowly
        self._correction = np.zeros(3)  # belief − dead reckoning while following slowly [m, m, rad]

    def freeze(self) -> None:
        """From now on the belief follows odometry only (see module doc)."""
        self._frozen = (self.estimate.copy(), self.odom.copy())
        self._slow, self._correction = False, np.zeros(3)

    def follow_filter_slowly(self) -> None:
        """While frozen, let the belief drift towards the filter's, slowly (module doc)."""
        if self._frozen is None:
            raise ValueError("localiser: follow_filter_slowly needs a frozen belief (call freeze first)")
        if not self._slow:
            # the filter restarts from the belief: what it corrects from here is the drift since
            self.pf.initialise(self.estimate, np.asarray(self.config.initial_std_xytheta) * 0.2, self.odom,
                               n=self.config.n_particles)
            self._pf_pose, self._odom_at_pf, self._since = self.estimate.copy(), self.odom.copy(), 0.0
        self._slow = True

    def unfreeze(self) -> None:
        self._frozen, self._slow = None, False

    def step(self, measured_wheel_speeds: np.ndarray, dt_s: float, true_xytheta: np.ndarray) -> np.ndarray:
        """Integrate the encoders over ``dt_s`` and, when due, update the filter with scans taken
        at the true pose (what the sensors see). Returns the belief (3,)."""
        vx, vy, wz = np.asarray(measured_wheel_speeds, dtype=float) @ self._fk_T
        h = self.odom[2] + 0.5 * wz * dt_s
        self.odom = self.odom + dt_s * np.array([np.cos(h) * vx - np.sin(h) * vy, np.sin(h) * vx + np.cos(h) * vy, wz])
        self._since += dt_s
        self._clock_s += dt_s
        # while frozen the filter's estimate is not used: it skips its updates (one update with
        # the whole odometry increment follows the unfreeze)
        if (self._frozen is None or self._slow) and self._since >= self.config.update_period_s - 1e-9:
            self._since = 0.0
            scans = simulate_scans(self.caster, np.asarray(true_xytheta, dtype=float), self.config.lidar, self.rng)
            est = self.pf.update(self.odom, scan_points_M(scans, self.config.filter.max_beams_per_sensor))
            self._pf_pose, self._odom_at_pf = est.xytheta.copy(), self.odom.copy()
            self.covariance, self.updated_at_s = np.asarray(est.covariance, dtype=float).copy(), self._clock_s
            self.n_updates += 1
        if self._frozen is None:
            self.estimate = self._compose(self._pf_pose, self._odom_at_pf)
        elif not self._slow:
            self.estimate = self._compose(*self._frozen)
        else:
            dead = self._compose(*self._frozen)
            gap = self._compose(self._pf_pose, self._odom_at_pf) - dead
            gap[2] = float(wrap_angle(gap[2]))
            c = self.config
            step = (gap - self._correction) * min(1.0, dt_s / c.slow_follow_time_s)
            xy = float(np.linalg.norm(step[:2]))
            if xy > c.slow_follow_max_mps * dt_s:
                step[:2] *= c.slow_follow_max_mps * dt_s / xy
            step[2] = float(np.clip(step[2], -c.slow_follow_max_radps * dt_s, c.slow_follow_max_radps * dt_s))
            self._correction = self._correction + step
            self.estimate = dead + self._correction
            self.estimate[2] = float(wrap_angle(self.estimate[2]))
        return self.estimate

    def _compose(self, pose: np.ndarray, odom_then: np.ndarray) -> np.ndarray:
        """``pose`` moved by the odometry increment since ``odom_then`` (in its own frame)."""
        d = self.odom - odom_then
        c, s = np.cos(odom_then[2]), np.sin(odom_then[2])
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        cp, sp = np.cos(pose[2]), np.sin(pose[2])
        out = pose + np.array([cp * local[0] - sp * local[1], sp * local[0] + cp * local[1], d[2]])
        out[2] = float(wrap_angle(out[2]))
        return out
