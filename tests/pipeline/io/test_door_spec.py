"""Door spec: canonical X_DH per the contract, JSON round trip, field-naming validation."""

import copy

import numpy as np
import pytest

from pipeline.io.door_spec import (
    door_spec_to_dict, load_door_spec, make_X_DH, parse_door_spec, save_door_spec,
)


def _spec():
    X_DH = make_X_DH(width=0.9, thickness=0.04, face="+y", handle_type="lever", height=1.0, latch_offset=0.07,
                     standoff=0.06, length=0.13)
    X_DH2 = make_X_DH(width=0.9, thickness=0.04, face="-y", handle_type="knob", height=1.0, latch_offset=0.07,
                      standoff=0.06)
    return {"name": "office-1", "width": 0.9, "height": 2.1, "thickness": 0.04, "swing": "ccw",
            "X_WD": np.eye(4).tolist(),
            "handles": [{"face": "+y", "type": "lever", "X_DH": X_DH.tolist(), "length": 0.13, "radius": 0.01,
                         "standoff": 0.06},
                        {"face": "-y", "type": "knob", "X_DH": X_DH2.tolist(), "radius": 0.03, "standoff": 0.06}]}


def test_round_trip(tmp_path):
    door = parse_door_spec(_spec())
    save_door_spec(tmp_path / "d.json", door)
    again = load_door_spec(tmp_path / "d.json")
    assert door_spec_to_dict(again) == door_spec_to_dict(door)
    assert again.handle_on("-y").type == "knob" and again.handle_on("+y").length == 0.13


@pytest.mark.parametrize("handle_type", ["lever", "knob", "pull_bar", "push_bar"])
@pytest.mark.parametrize("face", ["+y", "-y"])
def test_make_X_DH_follows_the_contract(handle_type, face):
    X = make_X_DH(width=0.9, thickness=0.04, face=face, handle_type=handle_type, height=1.0, latch_offset=0.07,
                  standoff=0.06, length=0.2)
    R = X[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    sign = 1.0 if face == "+y" else -1.0
    np.testing.assert_allclose(R[:, 2], [0, sign, 0])  # +z the outward normal of the face
    assert X[1, 3] == pytest.approx(sign * (0.02 + 0.06))  # standoff from the door surface
    x = R[:, 0]
    expected_x = {"lever": [-1, 0, 0], "knob": [1, 0, 0], "pull_bar": [0, 0, 1], "push_bar": [1, 0, 0]}[handle_type]
    np.testing.assert_allclose(x, expected_x)
    if handle_type == "lever":  # grasp at the grip's midpoint: spindle at width - latch_offset
        assert X[0, 3] == pytest.approx(0.9 - 0.07 - 0.1)


def _without(d, path):
    d = copy.deepcopy(d)
    target = d
    for key in path[:-1]:
        target = target[key]
    del target[path[-1]]
    return d


def _with(d, path, value):
    d = copy.deepcopy(d)
    target = d
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return d


BAD = [
    ("not an object", lambda d: [], "door spec"),
    ("empty name", lambda d: _with(d, ["name"], " "), "name"),
    ("width missing", lambda d: _without(d, ["width"]), "width"),
    ("width string", lambda d: _with(d, ["width"], "wide"), "width"),
    ("width bool", lambda d: _with(d, ["width"], True), "width"),
    ("width too big", lambda d: _with(d, ["width"], 30.0), "width"),
    ("height nan", lambda d: _with(d, ["height"], float("nan")), "height"),
    ("thickness tiny", lambda d: _with(d, ["thickness"], 0.001), "thickness"),
    ("swing", lambda d: _with(d, ["swing"], "left"), "swing"),
    ("X_WD missing", lambda d: _without(d, ["X_WD"]), "X_WD"),
    ("X_WD shape", lambda d: _with(d, ["X_WD"], np.eye(3).tolist()), "X_WD"),
    ("X_WD scaled", lambda d: _with(d, ["X_WD"], (2 * np.eye(4)).tolist()), "X_WD"),
    ("handles not list", lambda d: _with(d, ["handles"], {}), "handles"),
    ("handle not object", lambda d: _with(d, ["handles", 0], 3), "handles[0]"),
    ("face", lambda d: _with(d, ["handles", 0, "face"], "front"), "handles[0].face"),
    ("duplicate face", lambda d: _with(d, ["handles", 1, "face"], "+y"), "handles[1].face"),
    ("type", lambda d: _with(d, ["handles", 0, "type"], "rope"), "handles[0].type"),
    ("X_DH missing", lambda d: _without(d, ["handles", 0, "X_DH"]), "handles[0].X_DH"),
    ("length missing", lambda d: _without(d, ["handles", 0, "length"]), "handles[0].length"),
    ("radius too big", lambda d: _with(d, ["handles", 1, "radius"], 0.5), "handles[1].radius"),
    ("standoff negative", lambda d: _with(d, ["handles", 0, "standoff"], -0.01), "handles[0].standoff"),
    ("grasp outside leaf", lambda d: _with(d, ["handles", 0, "X_DH"], np.eye(4).tolist()), "handles[0].X_DH"),
]


@pytest.mark.parametrize("label,mutate,field", BAD, ids=[b[0] for b in BAD])
def test_bad_spec_names_the_field(label, mutate, field):
    with pytest.raises(ValueError) as info:
        parse_door_spec(mutate(_spec()))
    assert str(info.value).startswith(field), (label, str(info.value))


def test_grasp_on_wrong_face_and_wrong_normal():
    d = _spec()
    X = np.array(d["handles"][0]["X_DH"])
    X[1, 3] = -X[1, 3]  # behind the leaf for a +y handle
    with pytest.raises(ValueError, match=r"handles\[0\]\.X_DH.*not in front"):
        parse_door_spec(_with(d, ["handles", 0, "X_DH"], X.tolist()))
    X = np.array(d["handles"][0]["X_DH"])
    X[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ X[:3, :3]  # +z flipped into the door
    with pytest.raises(ValueError, match=r"handles\[0\]\.X_DH.*outward normal"):
        parse_door_spec(_with(d, ["handles", 0, "X_DH"], X.tolist()))


def test_bad_json_file(tmp_path):
    path = tmp_path / "d.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        load_door_spec(path)
