"""Closed-loop execution: the pieces (admittance, hinge fit, reference, localiser) and whole trials
in physics (every handle type opens, the same seed gives the same outcome, compliance against a
hinge that is not where the plan thinks)."""

from dataclasses import replace

import numpy as np
import pytest

from leaf_passage import passage_angle_rad  # this folder
from pipeline.control.mecanum import mecanum_config_from_base
from pipeline.eval.sweep import load_detector
from pipeline.execution.compliance import Admittance, ComplianceConfig, contact_wrench_W
from pipeline.execution.door_model import OnlineDoorModel, fit_hinge
from pipeline.execution.errors import ErrorConfig
from pipeline.execution.executor import ExecutorConfig
from pipeline.execution.localiser import Localiser, LocaliserConfig
from pipeline.execution.reference import PlanReference
from pipeline.execution.trial import AFTER_OPEN_PHASES, TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.physics.dynamics import nominal_door_dynamics
from pipeline.planning.door_plan import plan_door_opening
from pipeline.robot.model import load_default_robot

EXACT = ErrorConfig(prior=False, localisation=False, arm_kinematics=False, camera_mount=False, door_dynamics=False)
TIMING = ("wall_time_s", "cpu_time_s", "real_time_factor")


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


@pytest.fixture(scope="module")
def detector():
    return load_detector("learned")


def test_admittance_settles_at_force_over_stiffness_per_axis():
    c = ComplianceConfig()
    adm = Admittance(c)
    f = np.array([10.0, 5.0, 0.0])
    along = np.array([1.0, 0.0, 0.0])
    for _ in range(3000):  # 30 s at 100 Hz: far past both time constants
        adm.update(f, np.zeros(3), 0.01, motion_dir_W=along)
    expected = (10.0 - c.deadband_n * 10.0 / np.linalg.norm(f)) / c.task_stiffness_n_per_m
    assert adm.dp[0] == pytest.approx(expected, rel=1e-3)
    assert adm.dp[1] == pytest.approx((5.0 - c.deadband_n * 5.0 / np.linalg.norm(f)) / c.stiffness_n_per_m, rel=1e-3)
    X = adm.apply(np.eye(4))
    np.testing.assert_allclose(X[:3, 3], adm.dp)
    adm.reset()
    assert not adm.dp.any()


def test_admittance_is_stiff_along_each_of_several_task_directions():
    c = ComplianceConfig()
    adm = Admittance(c)
    f = np.array([10.0, 10.0, 10.0])
    # the unlatch's frame: stiff along the leaf normal and along the lever's arc, soft across both
    stiff = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    for _ in range(3000):
        adm.update(f, np.zeros(3), 0.01, motion_dir_W=stiff)
    scale = 1.0 - c.deadband_n / np.linalg.norm(f)
    np.testing.assert_allclose(adm.dp, 10.0 * scale / np.array([c.stiffness_n_per_m, c.task_stiffness_n_per_m,
                                                                 c.task_stiffness_n_per_m]), rtol=1e-3)
    one = Admittance(c)
    for _ in range(3000):
        one.update(f, np.zeros(3), 0.01, motion_dir_W=stiff[0])
    assert one.dp[2] == pytest.approx(10.0 * scale / c.stiffness_n_per_m, rel=1e-3)


def test_contact_wrench_removes_the_tool_weight_and_refers_torque_to_the_tcp():
    R = rot_z(0.7)[:3, :3] @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
    X_WS = make_transform(R, [0.3, 0.2, 1.0])
    m, com_S = 0.9, np.array([0.0, 0.0, 0.07])
    g_S = R.T @ np.array([0.0, 0.0, -9.81 * m])
    # the flange holds the weight and a contact force F_env at the TCP 0.155 m down the tool axis
    p_WE = X_WS[:3, 3] + R @ np.array([0.0, 0.0, 0.155])
    F_env_W = np.array([3.0, -4.0, 12.0])
    F_env_S = R.T @ F_env_W
    r_S = np.array([0.0, 0.0, 0.155])
    f_S = -(g_S + F_env_S)
    t_S = -(np.cross(com_S, g_S) + np.cross(r_S, F_env_S))
    f_W, t_W = contact_wrench_W(f_S, t_S, X_WS, p_WE, m, com_S)
    np.testing.assert_allclose(f_W, F_env_W, atol=1e-9)
    np.testing.assert_allclose(t_W, 0.0, atol=1e-9)  # a pure force at the TCP has no torque about it


def test_hinge_fit_recovers_a_circle_from_a_short_noisy_arc():
    rng = np.random.default_rng(3)
    centre, radius = np.array([1.2, -0.4]), 0.82
    angles = np.linspace(0.1, 0.1 + np.deg2rad(20.0), 60)
    pts = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)]) + rng.normal(0, 0.001, (60, 2))
    est = fit_hinge(pts, centre + [0.03, -0.02], radius + 0.03)
    assert np.linalg.norm(est.centre_W - centre) < 0.01
    assert abs(est.radius_m - radius) < 0.01
    assert est.arc_rad == pytest.approx(np.deg2rad(20.0), abs=np.deg2rad(1.0))


def test_door_model_correction_moves_a_planned_pose_onto_the_estimated_arc(robot):
    case = make_trial_case(0, trial_seed(0, 0))
    door = case.door
    model = OnlineDoorModel(door)
    X = np.eye(4)
    X[:3, 3] = (door.X_WD @ door.handles[0].X_DH)[:3, 3]
    model.start(X, X)  # grasped exactly where planned
    np.testing.assert_allclose(model.correction(0.4), np.eye(4), atol=1e-12)  # no fit yet: the plan's arc
    np.testing.assert_allclose(model.hinge_correction(0.4), np.eye(4), atol=1e-12)


def test_reference_passes_through_the_waypoints_with_a_continuous_velocity(robot):
    case = make_trial_case(0, trial_seed(0, 0))
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    ref = PlanReference(plan)
    for w in plan.waypoints[1:-1:5]:
        s = ref.sample(w.t)
        np.testing.assert_allclose(s.q, w.a, atol=1e-9)
        np.testing.assert_allclose(s.base_xytheta[:2], w.base_xytheta[:2], atol=1e-9)
    times = np.array([w.t for w in plan.waypoints])
    t_mid = times[10]
    v_before = ref.sample(t_mid - 1e-6).base_velocity_W
    v_after = ref.sample(t_mid + 1e-6).base_velocity_W
    np.testing.assert_allclose(v_before, v_after, atol=1e-3)


def test_localiser_frozen_follows_odometry_alone(robot):
    case = make_trial_case(0, trial_seed(0, 0))
    loc = Localiser(case.occupancy, mecanum_config_from_base(robot.base), case.start_xytheta)
    for _ in range(40):  # standing still: the filter settles
        loc.step(np.zeros(4), 0.01, case.start_xytheta)
    loc.freeze()
    before, n_updates = loc.estimate.copy(), loc.n_updates
    wheels = np.full(4, 2.0)  # straight ahead at 2 rad/s on every wheel: 0.15 m/s
    for _ in range(100):
        loc.step(wheels, 0.01, case.start_xytheta)  # the scans would pull it back to the start
    assert loc.n_updates == n_updates, "a frozen localiser does not run its filter"
    travelled = np.linalg.norm(loc.estimate[:2] - before[:2])
    assert travelled == pytest.approx(1.0 * 2.0 * loc.base.wheel_radius_m, rel=1e-6)


def test_localiser_following_slowly_bounds_the_odometry_drift_at_a_limited_rate(robot):
    case = make_trial_case(0, trial_seed(0, 0))
    config = LocaliserConfig(odometry_radius_error=0.08)  # odometry believes 8 % more travel
    runs = {}
    for slow in (False, True):
        loc = Localiser(case.occupancy, mecanum_config_from_base(robot.base), case.start_xytheta, config)
        for _ in range(40):
            loc.step(np.zeros(4), 0.01, case.start_xytheta)
        loc.freeze()
        if slow:
            loc.follow_filter_slowly()
        wheels = np.full(4, 2.0)
        true = case.start_xytheta.copy()
        v = 2.0 * robot.base.wheel_radius_m  # what the wheels really move the base by [m/s]
        worst_jump = 0.0
        for _ in range(600):  # 6 s straight ahead
            true = true + 0.01 * v * np.array([np.cos(true[2]), np.sin(true[2]), 0.0])
            odom_before, belief_before = loc.odom.copy(), loc.estimate.copy()
            loc.step(wheels, 0.01, true)
            # the belief's step beyond the odometry's: the slow correction alone
            extra = (loc.estimate[:2] - belief_before[:2]) - (loc.odom[:2] - odom_before[:2])
            worst_jump = max(worst_jump, float(np.linalg.norm(extra)))
        runs[slow] = (float(np.linalg.norm(loc.estimate[:2] - true[:2])), worst_jump)
    drift, _ = runs[False]
    bounded, jump = runs[True]
    assert drift > 0.06  # 8 % of 0.9 m
    assert bounded < 0.5 * drift
    assert jump <= config.slow_follow_max_mps * 0.01 + 1e-9  # millimetres per second, never a jump
    with pytest.raises(ValueError, match="freeze"):
        Localiser(case.occupancy, mecanum_config_from_base(robot.base), case.start_xytheta).follow_filter_slowly()


@pytest.mark.parametrize("index", [0, 1, 2, 6])  # lever, knob, pull bar, push bar
def test_a_trial_in_perception_mode_opens_each_handle_type(index, robot, detector):
    # every control period recorded (telemetry_every=1), for the force check below
    config = TrialConfig(mode="perception", record=True, executor=ExecutorConfig(telemetry_every=1))
    result, record = run_trial(index, trial_seed(0, index), config, detector=detector, robot=robot)
    assert result.success, f"{result.label}: {result.cause}"
    # the success angle against the rotated leaf's, computed independently of the trial's
    door = make_trial_case(index, trial_seed(0, index)).door
    independent = passage_angle_rad(door, robot.base.footprint_m[1] + 2 * TrialConfig().success_clearance_m)
    assert result.success_angle_deg == pytest.approx(np.rad2deg(min(independent, np.deg2rad(80.0))), abs=1e-6)
    assert result.max_leaf_angle_deg >= result.success_angle_deg
    # what the success promises of the force, from the record: until the hand let go, no 50 ms
    # mean of the filtered hand force over the limit, and the reported peak is the recorded one
    # (that the monitor stops a force over it: test_executor_stops.py, test_monitors.py)
    limit = ExecutorConfig().hand_force_limit_n
    f = np.linalg.norm(record.arrays["force_W"], axis=1)
    opening = ~np.isin(np.asarray(record.phase), AFTER_OPEN_PHASES)
    last = int(np.flatnonzero(opening)[-1])
    means = np.convolve(f[:last + 1], np.ones(5) / 5.0, mode="valid")
    assert means.max() <= limit, means.max()
    assert result.peak_force_n == pytest.approx(f[opening].max(), rel=1e-12)
    assert result.replans >= 1 and result.estimate_found
    # every look left the frame it saw in the record, its error the estimate entry's
    assert [f.stage for f in record.frames] == [e["stage"] for e in record.estimates]
    for f, e in zip(record.frames, record.estimates):
        assert f.found == e["found"] and f.error_mm == pytest.approx(e["error_mm"]) and len(f.jpeg) < 20_000
        assert e["t"] - 1.0 < f.t_s <= e["t"]  # captured before the estimate was in
    look = record.frames[0]
    assert look.found and 0 <= look.uv_true[0] < look.width and 0 <= look.uv_true[1] < look.height
    assert record.arrays["leaf_angle_rad"].max() >= np.deg2rad(result.success_angle_deg)
    assert record.arrays["t_s"].shape[0] == len(record.phase) > 100
    plan = record.meta["plan"]
    if result.push:  # the swing runs on past the plan's aim, as margin for a pushed leaf's lag
        assert plan["aim_angle_rad"] < plan["opening_angle_rad"]


def test_a_far_look_overruled_by_two_agreeing_close_looks_replans_the_grasp(robot, detector):
    # door 191: the far look is ~4 cm off (the wrist's joint offsets, amplified over half a metre
    # of viewing distance); from the pre-grasp the camera is where the grasp puts it
    index = 191
    result, record = run_trial(index, trial_seed(0, index), TrialConfig(mode="perception", record=True),
                               detector=detector, robot=robot)
    events = " | ".join(text for _, text in record.events)
    looks = [e for e in record.estimates if e["stage"] == "refine"]
    assert len(looks) == 2 and "two close looks agree" in events, events
    assert looks[0]["error_mm"] < 20.0 < record.estimates[0]["error_mm"]
    assert result.success, result.cause


def test_the_same_seed_gives_the_same_outcome(robot):
    a, _ = run_trial(3, trial_seed(0, 3), TrialConfig(mode="prior"), robot=robot)
    b, _ = run_trial(3, trial_seed(0, 3), TrialConfig(mode="prior"), robot=robot)
    ja, jb = a.to_json(), b.to_json()
    for k in TIMING:
        ja.pop(k), jb.pop(k)
    assert ja == jb


def _hinge_off(door, offset_m: float):
    """The door the robot believes: the hinge ``offset_m`` [m] off along the face normal, the
    handle exactly where it is (as after a perception fix of the handle alone)."""
    h = door.handles[0]
    n = h.normal_D
    return replace(door, X_WD=door.X_WD @ make_transform(None, -offset_m * n),
                   handles=(replace(h, X_DH=make_transform(None, offset_m * n) @ h.X_DH,
                                    standoff=h.standoff + offset_m),))


def test_compliance_takes_a_hinge_three_centimetres_off_the_stiff_execution_does_not(robot):
    index = 1  # a knob on a pull door: the pinch holds the hinge's mismatch, nothing slides to absorb it
    case = make_trial_case(index, trial_seed(0, index))
    believed = _hinge_off(case.door, 0.03)
    runs = {}
    for compliant in (True, False):
        config = TrialConfig(mode="oracle", errors=EXACT, compliance=compliant,
                             executor=ExecutorConfig(online_door_model=compliant))
        runs[compliant], _ = run_trial(index, trial_seed(0, index), config, robot=robot, case=case,
                                       planned_door=believed)
    soft, stiff = runs[True], runs[False]
    assert soft.success, soft.cause
    assert soft.peak_force_n < 45.0
    # stiff, the servos' stiffness alone takes up the 3 cm: the door still opens (no force stop),
    # with well over 1.5 times the compliant peak (measured: 55 against 29 N)
    assert stiff.success, stiff.cause
    assert stiff.peak_force_n > 1.5 * soft.peak_force_n, (soft.peak_force_n, stiff.peak_force_n)


@pytest.mark.parametrize("index, symptom", [(157, "still latched"),  # push: the leaf does not give
                                            (0, "slid out of the grip")])  # pull: the lever slides out of the pinch
def test_a_bolt_the_first_turn_does_not_clear_is_regrasped_and_turned_further(index, symptom, robot):
    # a lever door whose bolt clears the strike only at 97 % of a 50° travel: the plan's turn and
    # the executor's overturn leave the lever short of it (the pinch lags under the spring), and
    # only the retry (regrasp, turn further) opens the door
    case = make_trial_case(index, trial_seed(0, index))
    assert case.door.handles[0].type == "lever"
    stiff_latch = replace(nominal_door_dynamics(case.door, "lever"), latch_release_fraction=0.97,
                          handle_travel=float(np.deg2rad(50.0)))
    runs = {}
    for retries in (1, 0):
        config = TrialConfig(mode="oracle", errors=EXACT, executor=ExecutorConfig(retries=retries))
        runs[retries], _ = run_trial(index, trial_seed(0, index), config, robot=robot, case=case,
                                     dynamics=stiff_latch)
    retried, once = runs[1], runs[0]
    # with no retry left the robot cannot tell this bolt from a lock: it says "locked", not forcing
    assert not once.success and once.reported_locked and once.cause.startswith("locked: the handle turned once"), \
        once.cause
    assert retried.success, retried.cause
    assert len(retried.retries) == 1 and "turn further" in retried.retries[0][1], retried.retries
    assert symptom in retried.retries[0][1], retried.retries
