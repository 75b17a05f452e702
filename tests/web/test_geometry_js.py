"""The console's pure modules against the Python they port: make_X_DH, map <-> grid transforms,
door pose from two clicks, the door-spec checks, and the form's spec building."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from pipeline.geometry.se3 import rot_z
from pipeline.io.door_spec import make_X_DH, parse_door_spec

pytestmark = pytest.mark.browser


def js(page, body: str, arg=None):
    """Run ``body`` (an async function body with ``g`` = geometry.js, ``f`` = door_form.js, ``arg``)."""
    return page.evaluate(
        "async ([body, arg]) => { const g = await import('/js/geometry.js'); const f = await import('/js/door_form.js');"
        " return await (new Function('g', 'f', 'arg', `return (async () => { ${body} })();`))(g, f, arg); }",
        [body, arg])


def test_make_X_DH_port_equals_python(module_page):
    rng = np.random.default_rng(0)
    cases = []
    for face, handle_type in itertools.product(("+y", "-y"), ("lever", "knob", "pull_bar", "push_bar")):
        for _ in range(6):
            cases.append(dict(width=float(rng.uniform(0.6, 1.4)), thickness=float(rng.uniform(0.02, 0.08)), face=face,
                              handle_type=handle_type, height=float(rng.uniform(0.8, 1.2)),
                              latch_offset=float(rng.uniform(0.04, 0.15)), standoff=float(rng.uniform(0.03, 0.09)),
                              length=float(rng.uniform(0.05, 0.7))))
    got = js(module_page, "return arg.map((c) => g.makeX_DH(c));", cases)
    for case, X_js in zip(cases, got):
        np.testing.assert_allclose(np.array(X_js), make_X_DH(**case), atol=1e-12, err_msg=json.dumps(case))


def test_make_X_DH_rejects_what_python_rejects(module_page):
    for bad, field in ((dict(face="+x"), "face"), (dict(handle_type="bar"), "type")):
        case = dict(width=0.9, thickness=0.04, face="+y", handle_type="lever", height=1.0, latch_offset=0.07,
                    standoff=0.06, length=0.13) | bad
        with pytest.raises(ValueError, match=field) as python_error:
            make_X_DH(**case)
        message = js(module_page, "try { g.makeX_DH(arg); return null; } catch (e) { return e.message; }", case)
        assert message == str(python_error.value)


def test_map_transforms_equal_ros_map(module_page):
    from pipeline.io.ros_map import OccupancyMap

    rng = np.random.default_rng(1)
    for yaw in (0.0, 0.3, -2.0):
        occ = np.zeros((37, 53))
        m = OccupancyMap(occupancy=occ, resolution_m=0.05, origin_xyyaw=np.array([-1.2, 0.7, yaw]))
        meta = {"resolution_m": 0.05, "origin_xyyaw": [-1.2, 0.7, yaw], "width_px": 53, "height_px": 37}
        p_W = m.grid_to_world(np.column_stack([rng.integers(0, 37, 40), rng.integers(0, 53, 40)])) \
            + rng.uniform(-0.024, 0.024, (40, 2))
        rc = m.world_to_grid(p_W)
        got = js(module_page, "return arg.pts.map((p) => g.worldToGrid(arg.meta, p));", {"pts": p_W.tolist(), "meta": meta})
        np.testing.assert_array_equal(np.array(got), rc)
        centres = js(module_page, "return arg.rc.map((c) => g.gridToWorld(arg.meta, c));", {"rc": rc.tolist(), "meta": meta})
        np.testing.assert_allclose(np.array(centres), m.grid_to_world(rc), atol=1e-12)
        # continuous image coordinates round-trip and agree with the cell grid
        back = js(module_page, "return arg.pts.map((p) => g.imageToWorld(arg.meta, g.worldToImage(arg.meta, p)));",
                  {"pts": p_W.tolist(), "meta": meta})
        np.testing.assert_allclose(np.array(back), p_W, atol=1e-9)
        uv = np.array(js(module_page, "return arg.pts.map((p) => g.worldToImage(arg.meta, p));",
                         {"pts": p_W.tolist(), "meta": meta}))
        np.testing.assert_array_equal(np.floor(uv[:, ::-1]).astype(int), rc)


def test_door_pose_from_clicks(module_page):
    hinge, latch = [2.0, 3.0], [2.0 + 0.9 * np.cos(0.4), 3.0 + 0.9 * np.sin(0.4)]
    out = js(module_page, "return g.doorPoseFromClicks(arg[0], arg[1]);", [hinge, latch])
    X_WD = np.array(out["X_WD"])
    assert out["width"] == pytest.approx(0.9)
    expected = np.eye(4)
    expected[:3, :3] = rot_z(0.4)
    expected[:2, 3] = hinge
    np.testing.assert_allclose(X_WD, expected, atol=1e-12)
    # the latch lies on D's +x axis at x = width
    p_D = np.linalg.inv(X_WD) @ np.array([*latch, 0.0, 1.0])
    np.testing.assert_allclose(p_D[:3], [0.9, 0.0, 0.0], atol=1e-12)


def _spec(**over):
    X_WD = np.eye(4)
    X_WD[:2, 3] = [1.0, 2.0]
    h = dict(face="+y", type="lever", length=0.13, radius=0.01, standoff=0.06,
             X_DH=make_X_DH(width=0.9, thickness=0.04, face="+y", handle_type="lever", height=1.0, latch_offset=0.07,
                            standoff=0.06, length=0.13).tolist())
    spec = dict(name="d", width=0.9, height=2.1, thickness=0.04, swing="ccw", X_WD=X_WD.tolist(), handles=[h])
    spec.update(over)
    return spec


@pytest.mark.parametrize("mutate", [
    lambda s: s,
    lambda s: s.update(width=5.0),
    lambda s: s.update(height=0.5),
    lambda s: s.update(thickness="thick"),
    lambda s: s.update(swing="left"),
    lambda s: s.update(name=" "),
    lambda s: s["handles"][0].update(radius=0.5),
    lambda s: s["handles"][0].update(face="-y"),
    lambda s: s["handles"].append(dict(s["handles"][0])),
    lambda s: s["handles"][0]["X_DH"][2].__setitem__(3, 3.0),
    lambda s: s["X_WD"][0].__setitem__(0, 2.0),
    lambda s: s["handles"][0].pop("standoff"),
    lambda s: s["handles"][0]["X_DH"][0].__setitem__(3, 1.2),
    lambda s: s["handles"][0]["X_DH"][1].__setitem__(3, 0.01),
])
def test_validation_mirrors_parse_door_spec(module_page, mutate):
    spec = _spec()
    spec = json.loads(json.dumps(spec))
    mutate(spec)
    try:
        parse_door_spec(spec)
        python_error = None
    except ValueError as exc:
        python_error = str(exc)
    errors = js(module_page, "return g.validateDoorSpec(arg);", spec)
    if python_error is None:
        assert errors == []
    else:
        assert errors, f"JS accepted what Python rejects: {python_error}"
        assert errors[0] == python_error  # the same words the API's 422 carries


def test_form_builds_the_canonical_spec(module_page):
    values = {"name": "lab", "swing": "cw", "hinge_x": 1.5, "hinge_y": -0.25, "yaw_deg": 90, "width": 0.95,
              "height": 2.05, "thickness": 0.045,
              "handles": {"+y": {"on": True, "type": "knob", "height": 0.95, "latch_offset": 0.065, "length": 0.0,
                                 "radius": 0.03, "standoff": 0.055, "touched": True},
                          "-y": {"on": True, "type": "push_bar", "height": 1.0, "latch_offset": 0.1, "length": 0.6,
                                 "radius": 0.02, "standoff": 0.07, "touched": True}}}
    spec = js(module_page, "return f.buildSpec(arg);", values)
    door = parse_door_spec(spec)
    assert door.width == 0.95 and door.swing == "cw"
    np.testing.assert_allclose(door.X_WD[:3, :3], rot_z(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(door.handle_on("+y").X_DH, make_X_DH(width=0.95, thickness=0.045, face="+y",
                               handle_type="knob", height=0.95, latch_offset=0.065, standoff=0.055), atol=1e-12)
    np.testing.assert_allclose(door.handle_on("-y").X_DH, make_X_DH(width=0.95, thickness=0.045, face="-y",
                               handle_type="push_bar", height=1.0, latch_offset=0.1, standoff=0.07, length=0.6),
                               atol=1e-12)
    assert "length" not in spec["handles"][0]  # a knob has no length
    # and back: the form values recovered from the spec rebuild the same spec
    again = js(module_page, "return f.buildSpec(f.valuesFromSpec(arg));", spec)
    np.testing.assert_allclose(np.array(again["handles"][1]["X_DH"]), np.array(spec["handles"][1]["X_DH"]), atol=1e-9)
    np.testing.assert_allclose(np.array(again["X_WD"]), np.array(spec["X_WD"]), atol=1e-9)


def test_compare_estimate(module_page):
    prior = np.eye(4)
    prior[:3, 3] = [1.0, 2.0, 1.0]
    est = np.eye(4)
    est[:3, :3] = rot_z(np.deg2rad(3.0))
    est[:3, 3] = [1.003, 2.004, 1.0]
    out = js(module_page, "return g.compareEstimate(arg.e, arg.p);",
             {"e": {"found": True, "X_WH": est.tolist(), "sigma_p_m": 0.002}, "p": prior.tolist()})
    assert out["distance_mm"] == pytest.approx(5.0)
    assert out["angle_deg"] == pytest.approx(3.0)
    assert out["sigma_mm"] == pytest.approx(2.0)
