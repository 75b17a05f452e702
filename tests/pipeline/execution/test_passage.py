"""The referee's pass verdict and the outcome categories (pipeline/execution/passage.py)."""

import numpy as np
import pytest

from pipeline.execution.passage import OUTCOMES, classify_outcome, footprint_beyond_doorway, start_side
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import parse_door_spec


def _door(yaw: float, t=(1.0, -2.0, 0.0)):
    return parse_door_spec({"name": "d", "width": 0.9, "height": 2.1, "thickness": 0.04, "swing": "ccw",
                            "X_WD": make_transform(rot_z(yaw), list(t)).tolist(), "handles": []})


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_beyond_the_doorway_needs_every_corner_past_the_far_face(yaw):
    door = _door(yaw)
    X_WD = door.X_WD

    def base_at(x_D, y_D, heading_D):
        p = X_WD @ np.array([x_D, y_D, 0.0, 1.0])
        return np.array([p[0], p[1], yaw + heading_D])

    start = base_at(0.45, 1.5, -np.pi / 2)
    assert start_side(door, start) == 1.0
    # facing through the door (-y_D), 0.6 long: the rear corners sit 0.3 behind the centre
    assert footprint_beyond_doorway(door, base_at(0.45, -0.36, -np.pi / 2), (0.6, 0.5), 1.0, 0.05)
    assert not footprint_beyond_doorway(door, base_at(0.45, -0.34, -np.pi / 2), (0.6, 0.5), 1.0, 0.05)
    # sideways (mecanum): the width (0.5) now spans the wall's depth
    assert footprint_beyond_doorway(door, base_at(0.45, -0.31, 0.0), (0.6, 0.5), 1.0, 0.05)
    # still on the start side: never through
    assert not footprint_beyond_doorway(door, start, (0.6, 0.5), 1.0, 0.05)
    # from the other side the same pose is the start side
    assert not footprint_beyond_doorway(door, base_at(0.45, -0.36, -np.pi / 2), (0.6, 0.5), -1.0, 0.05)


def test_bad_side_is_refused():
    with pytest.raises(ValueError, match="side_from"):
        footprint_beyond_doorway(_door(0.0), np.zeros(3), (0.6, 0.5), 0.0, 0.05)


def test_outcomes():
    assert classify_outcome(True, True, "", "") == "passed"
    assert classify_outcome(True, None, "", "") == "opened"
    assert classify_outcome(True, None, "hand force over the limit", "hand force over the limit") == "opened_stopped"
    assert classify_outcome(True, False, "collision with the door (base_link on the leaf)",
                            "collision with the door (base_link on the leaf)") == "opened_stopped"
    assert classify_outcome(True, False, "", "") == "opened_stopped"  # ran to the end short of the far side
    assert classify_outcome(False, False, "stalled: the leaf does not move", "") == "not_opened"
    assert classify_outcome(False, None, "locked: the handle turned twice and the leaf did not give", "") == "locked"
    assert set(OUTCOMES) == {"passed", "opened", "opened_stopped", "not_opened", "locked"}
