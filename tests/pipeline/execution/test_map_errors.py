"""A map that can be wrong (pipeline.execution.map_errors): the gross draw is seeded, takes nothing
from the trial's other draws and changes one thing of the map's door; perception finds a handle
mapped 10 cm too high and the robot plans on where it is; a latch edge 10 cm off the map is taken
as the leaf's width."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.execution.map_errors import (GROSS_KINDS, GrossMapError, GrossMapErrorConfig, apply_gross_error,
                                           draw_gross_error, gross_error_rng, other_face)
from pipeline.execution.trial import TrialConfig, draw_map_errors, make_trial_case, run_trial, trial_seed
from pipeline.io.door_spec import door_spec_to_dict, parse_door_spec
from pipeline.planning.replan import door_on_estimate
from pipeline.robot.model import load_default_robot


def _is_push(swing: str, face: str) -> bool:
    return (face == "+y") != (swing == "ccw")


def _handle_W(door, face) -> np.ndarray:
    return (door.X_WD @ door.handle_on(face).X_DH)[:3, 3]


def _leaf_corners_W(door) -> np.ndarray:
    """The closed leaf's two vertical edges at the floor (2, 3), in W, in no order."""
    pts = [door.X_WD @ np.array([x, 0.0, 0.0, 1.0]) for x in (0.0, door.width)]
    return np.array(sorted((tuple(np.round(p[:3], 9)) for p in pts)))


def test_the_gross_draw_is_seeded_shares_a_fifth_and_leaves_every_other_draw_alone():
    robot = load_default_robot()
    kinds = []
    for i in range(200):
        seed = trial_seed(5, i)
        case = make_trial_case(i, seed)
        first = draw_gross_error(gross_error_rng(seed, 0, GrossMapErrorConfig()), case.door, case.face)
        again = draw_gross_error(gross_error_rng(seed, 0, GrossMapErrorConfig()), case.door, case.face)
        assert first == again
        kinds.append(first.kind)
    share = np.mean([k != "" for k in kinds])
    assert 0.12 <= share <= 0.28, share
    assert set(kinds) == set(GROSS_KINDS) | {""}

    for i in (0, 8, 9, 11):  # seed 0: a height, a width, a height, a swing error, the rest bounded
        seed = trial_seed(0, i)
        case = make_trial_case(i, seed)
        draws = {m: draw_map_errors(np.random.default_rng(seed), case, robot, TrialConfig(map_errors=m), seed)
                 for m in ("none", "bounded", "gross")}
        for m in ("none", "gross"):
            a, b = draws["bounded"][0], draws[m][0]
            np.testing.assert_array_equal(a.joint_offsets_rad, b.joint_offsets_rad)
            np.testing.assert_array_equal(a.camera_error, b.camera_error)
            np.testing.assert_array_equal(a.start_guess_xytheta, b.start_guess_xytheta)
            assert a.odometry_radius_error == b.odometry_radius_error
        assert draws["none"][0].prior is case.door and draws["none"][0].prior_error_m == 0.0
        assert draws["gross"][1].kind and draws["bounded"][1].kind == ""
        # the gross door is the bounded one with the gross error applied
        gross_prior, face = apply_gross_error(draws["bounded"][0].prior, case.face, draws["gross"][1])
        assert door_spec_to_dict(gross_prior) == door_spec_to_dict(draws["gross"][0].prior)
        assert face == draws["gross"][2]


@pytest.mark.parametrize("kind", GROSS_KINDS)
def test_each_kind_changes_only_its_part_of_the_map(kind):
    case = make_trial_case(8, trial_seed(0, 8))  # cw/+y/knob: a push door
    door, face = case.door, case.face
    handle = door.handle_on(face)
    error = GrossMapError(kind, 0.10 if kind in ("handle_height", "leaf_width") else 0.0,
                          "lever" if kind == "handle_type" else "")
    wrong, wrong_face = apply_gross_error(door, face, error)
    parse_door_spec(door_spec_to_dict(wrong))  # still a valid map entry
    before, after = door_spec_to_dict(door), door_spec_to_dict(wrong)
    changed = {k for k in before if before[k] != after[k]}
    if kind == "handle_height":
        assert changed == {"handles"} and wrong_face == face
        d = wrong.handle_on(face).X_DH - handle.X_DH
        assert d[2, 3] == pytest.approx(0.10) and np.count_nonzero(np.abs(d) > 1e-12) == 1
    elif kind == "leaf_width":
        assert changed == {"width"} and wrong.width == pytest.approx(door.width + 0.10)
    elif kind == "swing":
        assert changed == {"swing"} and _is_push(wrong.swing, face) != _is_push(door.swing, face)
    elif kind == "handle_type":
        assert changed == {"handles"} and wrong.handle_on(face).type == "lever" != handle.type
        mapped = wrong.handle_on(face)
        # the lever's spindle (its grip's far end from the grasp point) where the knob is, at its height
        spindle = mapped.X_DH[:3, 3] - 0.5 * mapped.length * mapped.X_DH[:3, 0]
        np.testing.assert_allclose(spindle[[0, 2]], handle.X_DH[:3, 3][[0, 2]], atol=1e-9)
    else:  # hinge_side: the same closed leaf, hinged at its other edge, opening the same way
        assert changed == {"X_WD", "swing", "handles"} and wrong_face == other_face(face)
        np.testing.assert_allclose(_leaf_corners_W(wrong), _leaf_corners_W(door), atol=1e-9)
        np.testing.assert_allclose(wrong.X_WD[:3, 3], (door.X_WD @ [door.width, 0, 0, 1])[:3], atol=1e-9)
        assert _is_push(wrong.swing, wrong_face) == _is_push(door.swing, face)
        # the handle as far from the map's hinge as it is from the true one, on the robot's side of the wall
        p_true, p_map = _handle_W(door, face), _handle_W(wrong, wrong_face)
        assert np.linalg.norm(p_map[:2] - wrong.X_WD[:2, 3]) == pytest.approx(np.linalg.norm(p_true[:2] - door.X_WD[:2, 3]))
        n_true = door.X_WD[:3, :3] @ handle.normal_D
        assert (p_map - door.X_WD[:3, 3]) @ n_true == pytest.approx((p_true - door.X_WD[:3, 3]) @ n_true)
        assert p_map[2] == pytest.approx(p_true[2])


def test_a_latch_edge_10_cm_off_the_map_is_taken_as_the_leaf_width():
    case = make_trial_case(1, trial_seed(0, 1))
    door, face = case.door, case.face
    X_WH = door.X_WD @ door.handle_on(face).X_DH
    latch = door.width - door.handle_on(face).X_DH[0, 3]  # the true distance from the grasp point to the edge
    for delta in (0.10, -0.10):
        wrong, _ = apply_gross_error(door, face, GrossMapError("leaf_width", delta))
        seen, note = door_on_estimate(wrong, face, X_WH, latch_distance_m=latch, max_width_correction_m=0.15)
        assert seen.width == pytest.approx(door.width) and "leaf width" in note
        np.testing.assert_allclose(seen.X_WD, door.X_WD, atol=1e-9)  # hinge and handle kept
        kept, note = door_on_estimate(wrong, face, X_WH, latch_distance_m=latch)  # the old bound: refused
        assert kept.width == wrong.width and "refused" in note
    # a bounded misfit stays the handle's offset on the leaf, the width kept
    small, _ = door_on_estimate(door, face, X_WH, latch_distance_m=latch - 0.02, max_width_correction_m=0.15)
    assert small.width == door.width and small.handle_on(face).X_DH[0, 3] == pytest.approx(door.handle_on(face).X_DH[0, 3] + 0.02)


def test_a_handle_mapped_10_cm_too_high_is_found_and_the_robot_plans_on_where_it_is():
    """Perception mode, ray cast, plain scene: the map's box misses the handle, the wider search on
    the same frames finds it, the plan is rebuilt on the seen handle, and the door opens."""
    config = TrialConfig(mode="perception", renderer="raycast", scene="plain", map_errors="gross", record=True,
                         gross=GrossMapErrorConfig(share=1.0, kinds=("handle_height",), seed=1))
    result, record = run_trial(0, trial_seed(0, 0), config)
    assert result.map_error == "handle_height +0.10 m"
    looks = [e for e in record.estimates if e["stage"] == "look"]
    assert [e["found"] for e in looks] == [False, True], looks  # the map's box: nothing; around it: the handle
    assert looks[1]["error_mm"] < 20.0  # the seen handle, against the truth as the robot's frame has it
    assert any("searched 15 cm around it: found" in text for _, text in record.events)
    assert any(text.startswith("perception: replanned") for _, text in record.events)
    assert result.success and result.estimate_error_mm < 20.0, result.cause
    # without the wider search the map's handle stands: no estimate, the blind plan grasps the air
    narrow = replace(config, perception=replace(config.perception, wide_prior_uncertainty_m=0.0), record=False)
    blind, _ = run_trial(0, trial_seed(0, 0), narrow)
    assert blind.estimate_found is False and not blind.success


def test_what_a_look_finds_beyond_the_maps_leaf_is_not_taken_for_the_handle():
    """A map with the hinge on the wrong side: the wider search around the mirrored handle finds
    the jamb and casing by the real hinge, ~0.8 m from the handle and beyond the map's leaf; it is
    refused, the robot keeps the map's plan and fails on it (not caught, as documented)."""
    config = TrialConfig(mode="perception", renderer="raycast", scene="plain", map_errors="gross", record=True,
                         gross=GrossMapErrorConfig(share=1.0, kinds=("hinge_side",)))
    result, record = run_trial(0, trial_seed(0, 0), config)
    assert result.map_error == "hinge_side"
    looks = [e for e in record.estimates if e["stage"] == "look"]
    assert looks[-1]["found"] and looks[-1]["error_mm"] > 500.0  # something was boxed, not the handle
    assert "beyond the map's leaf" in looks[-1]["refused"]
    assert result.estimate_found is False and not result.success


def test_a_leaf_mapped_10_cm_too_narrow_is_seen_at_its_latch_edge_and_its_handle_kept():
    """Perception mode, ray cast, plain scene: the map's leaf ends 10 cm short (its handle past its
    own latch edge); the handle found there is the handle (not "beyond the map's leaf"), and the
    latch edge seen in depth gives the width back to within the bounded error."""
    config = TrialConfig(mode="perception", renderer="raycast", scene="plain", map_errors="gross", record=True,
                         gross=GrossMapErrorConfig(share=1.0, kinds=("leaf_width",)))
    result, record = run_trial(1, trial_seed(0, 1), config)
    assert result.map_error == "leaf_width -0.10 m"
    looks = [e for e in record.estimates if e["stage"] == "look"]
    assert looks[0]["found"] and "refused" not in looks[0] and looks[0]["error_mm"] < 20.0
    widths = [float(text.split("leaf width ")[1].split(" mm")[0]) for _, text in record.events if "leaf width " in text]
    assert len(widths) == 1 and 60.0 <= widths[0] <= 140.0, widths  # +100 mm, within the map's 3 cm / 3°
    assert result.success, result.cause
