"""The door built from one no-map look (pipeline.perception.door_from_view) on clouds of known
geometry: a leaf in its frame, a wall 3 cm proud of the face, the door gaps, sensor noise."""

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import make_X_DH
from pipeline.perception.door_from_view import DoorFromViewConfig, door_from_view, swing_for, with_handle_seen
from pipeline.perception.estimate import HandleEstimate

THICKNESS = 0.04


def _scene(width: float, handle_type: str, face: str, latch_offset: float, length: float, view_D: tuple[float, float],
           yaw: float, seed: int, panel_D: tuple[float, float] | None = None):
    """A closed leaf (D frame: hinge at x = 0, latch at x = width) seen from ``face``: the depth
    cloud in W (the door yawed by ``yaw`` about a point off the origin), the handle's estimate as
    the no-map detector gives it, and X_WD. ``view_D``: the x range the camera sees [m];
    ``panel_D``: a glass vision panel's x range (no depth on the glass, its bead 8 mm proud)."""
    rng = np.random.default_rng(seed)
    sign = 1.0 if face == "+y" else -1.0
    x, z = np.meshgrid(np.arange(*view_D, 0.004), np.arange(0.80, 1.30, 0.004))
    x, z = x.ravel(), z.ravel()
    face_y = sign * THICKNESS / 2.0
    on_leaf = (x >= 0.0) & (x <= width)
    gap = ((x > -0.003) & (x < 0.0)) | ((x > width) & (x < width + 0.003))
    y = np.where(on_leaf, face_y, sign * 0.05)  # the wall (and jamb) 3 cm proud of a 4 cm leaf's face
    keep = ~gap
    if panel_D is not None:
        glass = (x > panel_D[0] + 0.01) & (x < panel_D[1] - 0.01)
        bead = (x >= panel_D[0]) & (x <= panel_D[1]) & ~glass
        y = np.where(bead, face_y + sign * 0.008, y)
        keep &= ~glass
    points_D = np.column_stack([x, y + rng.normal(0.0, 0.001, x.shape), z])[keep]
    X_WD = make_transform(rot_z(yaw), [1.3, -0.4, 0.0])
    points_W = points_D @ X_WD[:3, :3].T + X_WD[:3, 3]
    X_DH = make_X_DH(width=width, thickness=THICKNESS, face=face, handle_type=handle_type, height=1.02,
                     latch_offset=latch_offset, standoff=0.06, length=length)
    X_WH = X_WD @ X_DH
    n_W = X_WD[:3, :3] @ np.array([0.0, sign, 0.0])
    plane_W = np.append(n_W, -n_W @ (X_WD @ np.array([0.0, face_y, 0.0, 1.0]))[:3])
    est = HandleEstimate(found=True, reason="", method="test", p_WH=X_WH[:3, 3], n_W=n_W, X_WH=X_WH,
                         plane_W=plane_W, handle_type=handle_type, frame_index=0)
    return points_W, est, X_WD, X_WH


@pytest.mark.parametrize("handle_type,face,yaw,latch_offset,length", [
    ("knob", "+y", 0.3, 0.07, 0.0), ("lever", "-y", -2.2, 0.065, 0.13), ("pull_bar", "+y", 1.4, 0.10, 0.35)])
def test_width_hinge_and_handle_from_the_two_edges(handle_type, face, yaw, latch_offset, length):
    width = 0.86
    points_W, est, X_WD, X_WH = _scene(width, handle_type, face, latch_offset, length, (-0.3, width + 0.3), yaw, 3)
    view = door_from_view(est, points_W)
    assert view.door is not None, view.reason
    door = view.door
    assert abs(door.width - width) < 0.008
    assert np.linalg.norm(door.X_WD[:3, 3] - X_WD[:3, 3]) < 0.01  # the hinge where it is
    assert door.X_WD[:3, 0] @ X_WD[:3, 0] > 0.999  # the leaf runs the same way
    assert view.face == face
    handle = door.handle_on(face)
    assert handle.type == handle_type
    assert np.linalg.norm((door.X_WD @ handle.X_DH)[:3, 3] - X_WH[:3, 3]) < 1e-6  # the seen grasp point kept
    assert abs(handle.standoff - 0.06) < 0.002
    assert abs(view.latch_distance_m - (width - (np.linalg.inv(X_WD) @ X_WH)[0, 3])) < 0.006


def test_a_vision_panel_between_handle_and_hinge_is_not_the_hinge_edge():
    width = 0.9
    points_W, est, X_WD, _ = _scene(width, "knob", "+y", 0.07, 0.0, (-0.3, width + 0.3), 0.0, 5, panel_D=(0.25, 0.55))
    view = door_from_view(est, points_W)
    assert view.door is not None, view.reason
    assert abs(view.door.width - width) < 0.008
    without = door_from_view(est, points_W, config=DoorFromViewConfig(resume_m=10.0))  # (no run of leaf that long)
    assert without.door is None and "wide" in without.reason  # the panel's bead taken for the hinge edge


def test_an_edge_out_of_the_frame_says_which_way_to_look():
    width = 0.9
    points_W, est, X_WD, _ = _scene(width, "knob", "+y", 0.07, 0.0, (0.35, width + 0.3), 0.7, 2)  # the hinge unseen
    view = door_from_view(est, points_W)
    assert view.door is None and "only the latch edge" in view.reason
    assert view.look_along_W @ (-X_WD[:3, 0]) > 0.99  # toward the hinge
    assert view.latch_distance_m is not None and view.hinge_distance_m is None


def test_a_leaf_too_narrow_is_refused_with_its_width():
    points_W, est, _, _ = _scene(0.45, "knob", "+y", 0.07, 0.0, (-0.3, 0.75), 0.0, 1)
    view = door_from_view(est, points_W)
    assert view.door is None and "0.45 m wide" in view.reason


def test_the_swing_guess_follows_the_handle():
    for handle_type, push in (("push_bar", True), ("pull_bar", False), ("knob", True)):
        points_W, est, _, _ = _scene(0.95, handle_type, "-y", 0.08, {"push_bar": 0.5, "pull_bar": 0.3}.get(handle_type, 0.0),
                                     (-0.3, 1.25), 0.0, 4)
        view = door_from_view(est, points_W)
        assert view.door is not None, view.reason
        assert view.push_guessed is push
        assert view.door.swing == swing_for("-y", push)
    assert swing_for("+y", True) == "cw" and swing_for("+y", False) == "ccw" and swing_for("-y", True) == "ccw"


def test_a_closer_reading_of_the_handle_keeps_the_leaf():
    width = 0.9
    points_W, lever, X_WD, _ = _scene(width, "lever", "+y", 0.07, 0.13, (-0.3, width + 0.3), 0.4, 7)
    view = door_from_view(lever, points_W)
    _, bar, _, X_WH_bar = _scene(width, "pull_bar", "+y", 0.09, 0.35, (-0.3, width + 0.3), 0.4, 7)
    again = with_handle_seen(view, bar)
    assert again.door is not None and again.door.handles[0].type == "pull_bar"
    assert np.allclose(again.door.X_WD, view.door.X_WD) and again.door.width == view.door.width
    assert np.linalg.norm((again.door.X_WD @ again.door.handles[0].X_DH)[:3, 3] - X_WH_bar[:3, 3]) < 1e-6
    assert abs(again.latch_distance_m - 0.09) < 0.006 and abs(again.door.handles[0].standoff - 0.06) < 0.002
    assert again.push_guessed is False  # a pull bar pulls
    with pytest.raises(ValueError, match="view"):
        with_handle_seen(door_from_view(lever, points_W[:10]), bar)


def test_a_grasp_point_on_the_face_is_no_grip():
    points_W, est, _, _ = _scene(0.9, "knob", "+y", 0.07, 0.0, (-0.3, 1.2), 0.0, 6)
    on_face = est.X_WH.copy()
    on_face[:3, 3] -= 0.06 * est.n_W  # onto the leaf: a sign or a flush pull, not a handle to grasp
    view = door_from_view(HandleEstimate(**{**est.__dict__, "X_WH": on_face, "p_WH": on_face[:3, 3]}), points_W)
    assert view.door is None and "0 mm off the leaf's face" in view.reason


def test_bad_input_is_refused():
    points_W, est, _, _ = _scene(0.9, "knob", "+y", 0.07, 0.0, (-0.3, 1.2), 0.0, 0)
    with pytest.raises(ValueError, match="estimate"):
        door_from_view(HandleEstimate.not_found("nothing", "test"), points_W)
    with pytest.raises(ValueError, match="points_W"):
        door_from_view(est, points_W[:, :2])
    with pytest.raises(ValueError, match="width_range_m"):
        DoorFromViewConfig(width_range_m=(1.0, 0.5))
