"""The planner's input bounds (pipeline/planning/plan_bounds.py) and its time limit: a setting outside
its range, a start off the map or far from the door, a door kilometres away or lying down are refused
naming the field; a plan past PlanConfig.time_limit_s stops with the reason instead of running on."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import door_spec_to_dict, parse_door_spec
from pipeline.io.ros_map import load_ros_map
from pipeline.planning.door_plan import PlanConfig, plan_door_opening
from pipeline.planning.plan_bounds import (ACCEL_FRACTION_MIN, SCALAR_BOUNDS, TUPLE_BOUNDS, USER_SETTINGS,
                                           range_text)

OFFICE = Path(__file__).resolve().parents[3] / "maps" / "office"
BASE = np.array([1.975, 4.5, 1.5708])
# legal settings, each at its finest, with every strategy failing late: ≈ 100 s of planning unbounded
SLOW = dict(swing_step_rad=SCALAR_BOUNDS["swing_step_rad"][0], turn_step_rad=SCALAR_BOUNDS["turn_step_rad"][0],
            collision_step_rad=0.01, collision_step_m=0.005, cartesian_step_m=0.002, max_joint_jump_rad=0.05,
            max_step_halvings=5, opening_angle_rad=3.14, stop_when_passable=False)


@pytest.fixture(scope="module")
def office():
    door = parse_door_spec(json.loads((OFFICE / "doors" / "office-n1.json").read_text()))
    return door, load_ros_map(OFFICE / "office.yaml")


@pytest.mark.parametrize("name, value", [
    ("swing_step_rad", 1e-5), ("swing_step_rad", 0.0), ("speed_fraction", 0.0), ("opening_angle_rad", -1.0),
    ("opening_angle_rad", 4.0), ("turn_step_rad", 0.0), ("cartesian_step_m", 0.0), ("collision_step_rad", 0.0),
    ("max_hand_speed_mps", 0.0), ("wall_influence_m", 0.0), ("min_segment_s", -1.0), ("ik_damping", 0.0),
    ("max_step_halvings", 50), ("approach_time_limit_s", 1e6), ("accel_fraction", 1e-6),
    ("swing_step_rad", math.nan), ("speed_fraction", math.inf), ("max_step_halvings", 2.5),
    ("swing_step_rad", "0.05"), ("swing_step_rad", True), ("time_limit_s", 0.0),
    ("yaw_follow_options", 1.0), ("yaw_follow_options", ()), ("yaw_follow_options", (2.0,)),
    ("base_offsets_m", ((0.0, 0.0), (0.0, 1e308))), ("base_offsets_m", ((0.0,),)), ("warm_start", 1),
])
def test_a_setting_outside_its_range_is_refused_naming_it(name, value):
    with pytest.raises(ValueError, match=rf"^{name}(\[\d+\])?: ") as err:
        PlanConfig(**{name: value})
    if name in SCALAR_BOUNDS:  # the range, in the field's units
        low, high, unit, _ = SCALAR_BOUNDS[name]
        text = range_text(ACCEL_FRACTION_MIN if name == "accel_fraction" else low, high, unit)
        assert text in str(err.value)


def test_every_default_and_every_range_end_is_accepted():
    PlanConfig()
    for name, (low, high, _, _) in SCALAR_BOUNDS.items():
        for value in (low, high):
            assert getattr(PlanConfig(**{name: value}), name) == value
    for name, (low, high, _, least, most) in TUPLE_BOUNDS.items():
        item = (low, high) if name == "base_offsets_m" else high
        assert len(getattr(PlanConfig(**{name: (item,) * most}), name)) == most
    every = {f.name for f in dataclasses.fields(PlanConfig)}
    assert set(USER_SETTINGS) <= every and set(SCALAR_BOUNDS) | set(TUPLE_BOUNDS) <= every


@pytest.mark.parametrize("start, message", [
    ([1e308, 4.5, 0.0], "outside the world's extent"), ([1.975, -2000.0, 0.0], "outside the world's extent"),
    ([1.975, 4.5, 1e308], "theta"), ([61.975, 4.5, 0.0], "from the door's hinge"),
])
def test_a_start_off_the_world_or_far_from_the_door_is_refused(robot, office, start, message):
    door, occupancy = office
    with pytest.raises(ValueError, match=rf"^base_start_xytheta: .*{message}"):
        plan_door_opening(door, "-y", robot, occupancy, np.array(start))


def test_a_door_kilometres_away_or_lying_down_is_refused_naming_X_WD(office):
    spec = door_spec_to_dict(office[0])
    for X_WD, message in ((make_transform(None, [1e308, 0.0, 0.0]), "beyond the plausible extent"),
                          (make_transform(None, [0.0, 1500.0, 0.0]), "beyond the plausible extent"),
                          (make_transform(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [2.0, 5.0, 0.0]),
                           "from vertical"),
                          (np.diag([2.0, 1.0, 1.0, 1.0]), "not orthonormal")):
        with pytest.raises(ValueError, match=rf"^X_WD: .*{message}"):
            parse_door_spec({**spec, "X_WD": np.asarray(X_WD).tolist()})
    far_but_on_site = make_transform(rot_z(0.3), [900.0, -900.0, 0.0])
    assert parse_door_spec({**spec, "X_WD": far_but_on_site.tolist()}).X_WD[0, 3] == 900.0


def test_a_plan_past_its_time_limit_stops_with_the_reason(robot, office):
    door, occupancy = office
    t0 = time.perf_counter()
    result = plan_door_opening(door, "-y", robot, occupancy, BASE, config=PlanConfig(**SLOW, time_limit_s=0.5))
    elapsed = time.perf_counter() - t0
    assert not result.ok and result.reason.startswith("time limit: planning stopped after 0.5 s")
    assert not result.waypoints and result.face == "-y"
    assert elapsed < 30.0  # stopped, not the ≈ 100 s these settings take unbounded


def test_a_time_limit_that_is_not_reached_changes_nothing(robot, office):
    door, occupancy = office
    free = plan_door_opening(door, "-y", robot, occupancy, BASE)
    limited = plan_door_opening(door, "-y", robot, occupancy, BASE, config=PlanConfig(time_limit_s=600.0))
    assert free.ok and limited.ok
    strip = lambda r: {k: v for k, v in r.to_json().items() if k != "timing_ms"}  # noqa: E731
    assert strip(limited) == strip(free)
