"""Replanning when the handle estimate moves by more than xi."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.geometry.se3 import invert, make_transform, rotation_about_axis, rot_z, se3_distance
from pipeline.planning.door_plan import plan_door_opening
from pipeline.planning.validate import validate_plan
from pipeline.planning.replan import (corrected_door, door_on_estimate, replan_if_needed, state_at,
                                      upright_handle_pose)
from pipeline.planning.scenarios import door_in_wall_map
from plan_helpers import make_door, start_in_front  # this folder
from pipeline.robot.model import load_default_robot


@pytest.fixture(scope="module")
def setup():
    robot = load_default_robot()
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width, room_half_m=5.0)
    plan = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y", distance=2.5))
    assert plan.ok, plan.reason
    X_WH = door.X_WD @ door.handle_on("+y").X_DH
    return robot, door, occupancy, plan, X_WH


def test_small_moves_keep_the_plan(setup):
    robot, door, occupancy, plan, X_WH = setup
    X_new = X_WH.copy()
    X_new[0, 3] += 0.004
    assert replan_if_needed(plan, 1.0, X_WH, X_new, xi_m=0.01, door=door, robot=robot, occupancy=occupancy) is None


def test_large_move_rebuilds_from_the_current_state(setup):
    robot, door, occupancy, plan, X_WH = setup
    approach = [w for w in plan.waypoints if w.phase == "approach"]
    t_now = approach[len(approach) // 2].t
    now = state_at(plan, t_now)
    shift = make_transform(rot_z(0.03), [0.05, -0.03, 0.0])
    X_new = shift @ X_WH
    assert se3_distance(X_WH, X_new) > 0.02
    new = replan_if_needed(plan, t_now, X_WH, X_new, xi_m=0.02, door=door, robot=robot, occupancy=occupancy)
    assert new is not None and new.ok, new.reason if new else None
    np.testing.assert_allclose(new.waypoints[0].base_xytheta, now.base_xytheta, atol=1e-12)
    np.testing.assert_allclose(new.waypoints[0].a, now.a, atol=1e-12)
    moved = corrected_door(door, X_WH, X_new)
    np.testing.assert_allclose(moved.X_WD @ moved.handle_on("+y").X_DH, X_new, atol=1e-12)
    # the new plan grasps the moved handle and is sound in the same map
    grasp = [w for w in new.waypoints if w.phase == "grasp"][-1]
    assert np.linalg.norm(grasp.X_WE[:3, 3] - X_new[:3, 3]) < 1e-3
    assert validate_plan(new, moved, robot, occupancy) == []


def test_no_replan_once_the_hand_holds_the_handle(setup):
    robot, door, occupancy, plan, X_WH = setup
    t_swing = next(w.t for w in plan.waypoints if w.phase == "swing")
    X_new = make_transform(None, [0.1, 0, 0]) @ X_WH
    res = replan_if_needed(plan, t_swing, X_WH, X_new, xi_m=0.02, door=door, robot=robot, occupancy=occupancy)
    assert res is not None and not res.ok and "swing" in res.reason


@pytest.mark.parametrize("face", ["+y", "-y"])
def test_upright_pose_puts_a_tilted_map_door_back_plumb_through_the_seen_handle(face):
    true = make_door(face=face)
    handle = true.handle_on(face)
    X_WH_true = true.X_WD @ handle.X_DH
    # the map's door: 2 deg rolled about its face normal through the handle, 2 deg yawed, 3 cm off
    tilt = make_transform(rotation_about_axis(X_WH_true[:3, 2], np.deg2rad(2.0)) @ rot_z(np.deg2rad(2.0)))
    pivot = make_transform(None, X_WH_true[:3, 3])
    mapped = true.with_pose(make_transform(None, [0.03, -0.02, 0.01]) @ pivot @ tilt @ invert(pivot) @ true.X_WD)
    X_WH_mapped = mapped.X_WD @ handle.X_DH
    # a camera sees the handle point and the leaf's normal exactly
    X_WH_seen = upright_handle_pose(mapped, face, X_WH_true[:3, 3], X_WH_true[:3, 2])
    fixed = corrected_door(mapped, X_WH_mapped, X_WH_seen)
    assert np.allclose(fixed.X_WD, true.X_WD, atol=1e-9)
    # carrying the map's roll about the normal instead leaves the hinge centimetres off
    X_WH_carried = make_transform(X_WH_mapped[:3, :3], X_WH_true[:3, 3])
    hinge_off = np.linalg.norm(corrected_door(mapped, X_WH_mapped, X_WH_carried).X_WD[:3, 3] - true.X_WD[:3, 3])
    assert hinge_off > 0.02


def test_upright_pose_refuses_a_normal_no_door_has():
    door = make_door()
    with pytest.raises(ValueError, match="horizontal"):
        upright_handle_pose(door, "+y", np.zeros(3), np.array([0.1, 0.0, 1.0]))
    with pytest.raises(ValueError, match="no handle"):
        upright_handle_pose(door, "-y", np.zeros(3), np.array([0.0, 1.0, 0.0]))


@pytest.mark.parametrize("face", ["+y", "-y"])
def test_door_on_estimate_puts_the_hinge_where_the_seen_leaf_says(face):
    true = make_door(face=face)
    handle = true.handle_on(face)
    X_WH_true = true.X_WD @ handle.X_DH
    # the map has the handle 2.2 cm too near the latch edge and 1.5 cm too far out from the face
    sign = 1.0 if face == "+y" else -1.0
    X_DH_mapped = handle.X_DH.copy()
    X_DH_mapped[0, 3] += 0.022
    X_DH_mapped[1, 3] += sign * 0.015
    mapped = replace(true, handles=(replace(handle, X_DH=X_DH_mapped),))
    # what a camera measures: the handle, the face plane (normal to the camera side) and the edge
    n_W = true.X_WD[:3, :3] @ handle.normal_D
    p_face = (true.X_WD @ np.array([0.5, sign * true.thickness / 2, 1.0, 1.0]))[:3]
    plane_W = np.append(n_W, -n_W @ p_face)
    latch = true.width - handle.X_DH[0, 3]
    seen, note = door_on_estimate(mapped, face, X_WH_true, plane_W, latch)
    np.testing.assert_allclose(seen.X_WD, true.X_WD, atol=1e-9)
    np.testing.assert_allclose(seen.X_WD @ seen.handle_on(face).X_DH, X_WH_true, atol=1e-12)
    assert "-22 mm along the leaf" in note and "60 mm off the face, not 75" in note
    # moving the door onto the seen handle alone keeps the map's offset at the hinge
    kept = corrected_door(mapped, mapped.X_WD @ X_DH_mapped, X_WH_true)
    assert np.linalg.norm(kept.X_WD[:3, 3] - true.X_WD[:3, 3]) > 0.02


def test_door_on_estimate_refuses_a_correction_larger_than_a_map_can_be_off():
    door = make_door()
    X_WH = door.X_WD @ door.handle_on("+y").X_DH
    latch = door.width - door.handle_on("+y").X_DH[0, 3]
    seen, note = door_on_estimate(door, "+y", X_WH, None, latch + 0.08)
    np.testing.assert_allclose(seen.X_WD, door.X_WD, atol=1e-12)
    assert "refused" in note
    same, note = door_on_estimate(door, "+y", X_WH, None, None)
    np.testing.assert_allclose(same.X_WD, door.X_WD, atol=1e-12)
    assert note == ""
    with pytest.raises(ValueError, match="no handle"):
        door_on_estimate(door, "-y", X_WH)
