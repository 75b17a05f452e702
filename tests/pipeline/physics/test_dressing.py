"""What real doors have around them (pipeline.physics.dressing): the draw is seeded and varies,
its items render where they belong (the kick plate below the handle, depth through a vision panel
not on the glass), perception still finds the handle among them, and what collides stays out of
the leaf's swing and the robot's planned path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.eval.sweep import load_detector
from pipeline.execution.perceive import (PerceptionConfig, _look_at, camera_facing_handle, estimate_handle,
                                         render_capture_mujoco, world_camera)
from pipeline.execution.trial import TrialConfig, draw_scene, make_trial_case, trial_seed
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import parse_door_spec, door_spec_to_dict
from pipeline.physics.dressing import (ITEM_KINDS, DressingConfig, collidable_footprints_W, draw_dressing,
                                       dressed_occupancy)
from pipeline.physics.dynamics import nominal_door_dynamics
from pipeline.physics.world import build_world
from pipeline.planning.door_plan import PlanConfig, plan_door_opening
from pipeline.planning.scenarios import make_case
from pipeline.robot.model import load_default_robot
from pipeline.sim.config import Part, SimConfig
from pipeline.sim.scene import scene_for_door

EVERYTHING = DressingConfig(**{k: 1.0 for k in DressingConfig.__dataclass_fields__ if k.startswith("p_")},
                            leaf_dark_p=0.0, leaf_glossy_p=0.0)


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def _draw(case, seed: int, config: DressingConfig = DressingConfig()):
    dyn = nominal_door_dynamics(case.door, case.door.handles[0].type)
    return draw_dressing(case.door, case.occupancy, dyn.open_stop_rad, np.random.default_rng(seed), config,
                         start_xy=getattr(case, "base_start_xytheta", getattr(case, "start_xytheta", None))[:2])


def test_the_draw_is_reproducible_per_seed_and_varies_across_seeds(robot):
    cases = [make_trial_case(i, trial_seed(4, i)) for i in range(24)]
    config = TrialConfig()
    labels, kinds = [], set()
    for i, case in enumerate(cases):
        seed = trial_seed(4, i)
        dyn = nominal_door_dynamics(case.door, case.face and case.door.handle_on(case.face).type)
        a, b = draw_scene(case, dyn, robot, config, seed), draw_scene(case, dyn, robot, config, seed)
        assert a.items == b.items and a.geoms == b.geoms and np.array_equal(a.floor_boxes_D, b.floor_boxes_D)
        assert a.label == ",".join(a.items) or a.label == "none"
        labels.append(a.label)
        kinds |= set(a.items)
    assert len(set(labels)) >= 18  # scenes differ door to door
    assert draw_scene(cases[0], nominal_door_dynamics(cases[0].door, "lever"), robot,
                      replace(config, scene="plain"), 1) is None
    # over two dozen doors every kind comes up (the rarest, a dark or glossy leaf, at 15 % each)
    assert kinds >= set(ITEM_KINDS) - {"dark_leaf", "glossy_leaf"}
    assert kinds & {"dark_leaf", "glossy_leaf"}


def _rect_poly(corners: np.ndarray, pad: float = 0.0) -> np.ndarray:
    c = corners.mean(axis=0)
    d = corners - c
    return c + d * (1.0 + pad / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9))


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons (n, 2), (m, 2)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for n in np.column_stack([-edges[:, 1], edges[:, 0]]):
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def test_items_sit_where_real_ones_do():
    for seed in range(12):
        case = make_case(seed)
        door = case.door
        d = _draw(case, seed, EVERYTHING)
        geoms = {g.name: g for g in d.geoms}
        for g in d.geoms:
            if g.name.startswith("dress_kick_plate"):  # across the leaf's bottom, on its face
                assert g.pos_P[2] - g.size[2] < 0.03 and g.pos_P[2] + g.size[2] < 0.35
                assert abs(g.pos_P[0] - door.width / 2) < 1e-9 and g.size[0] < door.width / 2
                assert abs(abs(g.pos_P[1]) - door.thickness / 2) < 0.003
        if "second_door" in d.items:  # its trim at least 0.3 m clear of this door's frame
            x = [g.pos_P[0] + s * g.size[0] for g in d.geoms if g.name.startswith("dress_door2_trim") for s in (-1, 1)]
            frame = 0.023
            assert min(x) > door.width + frame + 0.3 - 1e-9 or max(x) < -frame - 0.3 + 1e-9
        if "door_stop" in d.items:  # beyond the leaf at its open stop: the swing never reaches it
            stop = geoms["dress_door_stop"]
            dyn = nominal_door_dynamics(door, door.handles[0].type)
            sign = 1.0 if door.swing == "ccw" else -1.0
            circle = stop.pos_P[0] + stop.size[0] * np.cos(np.linspace(0, 2 * np.pi, 24)), \
                stop.pos_P[1] + stop.size[0] * np.sin(np.linspace(0, 2 * np.pi, 24))
            circle = np.column_stack(circle)
            for phi in np.linspace(0.0, dyn.open_stop_rad + np.deg2rad(0.5), 60):
                c, s = np.cos(sign * phi), np.sin(sign * phi)
                half_t = door.thickness / 2
                leaf = np.array([[0, -half_t], [door.width, -half_t], [door.width, half_t], [0, half_t]])
                leaf = leaf @ np.array([[c, s], [-s, c]])
                assert not _overlap(leaf, circle)
        # what the map shows is in the robot's map
        if d.mapped:
            occ = dressed_occupancy(case.occupancy, door, d)
            centres = collidable_footprints_W(door, d)[:d.mapped].mean(axis=1)
            assert occ.is_occupied_W(centres).all() and not case.occupancy.is_occupied_W(centres).any()


def test_the_dressing_leaves_the_doors_dynamics_as_they_were(robot):
    case = make_case(3)
    dyn = nominal_door_dynamics(case.door, case.door.handles[0].type)
    plain = build_world(robot, case.door, dyn, case.occupancy, case.base_start_xytheta[:2])
    dressed = build_world(robot, case.door, dyn, case.occupancy, case.base_start_xytheta[:2],
                          dressing=_draw(case, 3, EVERYTHING))
    for name in ("leaf", f"handle_{'pos' if case.face == '+y' else 'neg'}_body"):
        b0, b1 = plain.model.body(name), dressed.model.body(name)
        np.testing.assert_allclose(b1.mass, b0.mass)
        np.testing.assert_allclose(b1.inertia, b0.inertia)
    assert dressed.model.ngeom > plain.model.ngeom + 20


def test_furniture_stops_the_robot_as_a_wall_does(robot):
    case = make_case(3)
    d = _draw(case, 3, DressingConfig(p_cabinet=1.0, p_rack=0.0))
    assert d.items.count("cabinet") == 1
    world = build_world(robot, case.door, nominal_door_dynamics(case.door, case.door.handles[0].type),
                        case.occupancy, case.base_start_xytheta[:2], dressing=d)
    centre = collidable_footprints_W(case.door, d)[0].mean(axis=0)
    yaw = float(np.arctan2(case.door.X_WD[1, 0], case.door.X_WD[0, 0]))  # its 0.5 m width across the wall:
    world.reset(np.array([centre[0], centre[1], yaw]), robot.tuck_q)  # in the 0.62 m deep cabinet, clear of the wall
    assert any(c.env == "walls" and c.robot_part == "base_link" for c in world.contacts())
    world.reset(case.base_start_xytheta, robot.tuck_q)
    assert not world.contacts()


@pytest.fixture(scope="module")
def dressed_view(robot):
    """A door with everything around it, seen from 2.8 m in front of its push face at 1.0 m height
    (the robot parked out of view on the other side), and the handle's pixel."""
    case = make_case(2, ("ccw", "-y", "lever"))  # the -y face is the push face of a ccw door
    door = case.door
    handle = door.handles[0]
    d = _draw(case, 11, replace(EVERYTHING, p_kick_plate_both_faces=0.0))
    assert {"kick_plate", "glass_panel"} <= set(d.items)
    world = build_world(robot, door, nominal_door_dynamics(door, handle.type), case.occupancy,
                        case.base_start_xytheta[:2], dressing=d)
    away = door.X_WD @ np.array([door.width / 2, 3.0, 0.0, 1.0])
    world.reset(np.array([away[0], away[1], 0.0]), robot.tuck_q)
    sim = SimConfig(sensor="d435i-realistic", image_width=640, image_height=360)
    scene = scene_for_door(door, handle.face, np.random.default_rng(3), sim, wall_thickness_m=0.10)
    p_W = (door.X_WD @ np.array([door.width / 2, -2.8, 1.0, 1.0]))[:3]
    X_WC = _look_at(p_W, (door.X_WD @ np.array([door.width / 2, 0.0, 0.9, 1.0]))[:3])
    view = world_camera(world, scene, sim).render(world.data, X_WC, sim.K)
    p_C = np.linalg.inv(X_WC) @ (door.X_WD @ handle.X_DH)[:, 3]
    uv = (sim.K @ (p_C[:3] / p_C[2]))[:2]
    return world, d, view, X_WC, sim, uv


def _pixels_of(world, view, prefix: str) -> np.ndarray:
    m = world.model
    ids = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith(prefix)]
    return np.isin(view.geom, ids)


def test_the_kick_plate_renders_below_the_handle_on_the_push_face(dressed_view):
    world, d, view, _, sim, (u, v) = dressed_view
    plate = _pixels_of(world, view, "dress_kick_plate")
    assert plate.sum() > 1000
    rows, cols = np.nonzero(plate)
    assert rows.min() > v + 50  # well below the handle in the image
    assert (view.part[plate] == Part.CLUTTER).all()
    # metal, not the leaf's colour: its pixels differ from the leaf's just above it
    leaf = view.part == Part.LEAF
    row = np.arange(view.part.shape[0])[:, None]
    above = leaf & (row < rows.min()) & (row > rows.min() - 30)
    assert np.abs(view.color[plate].mean(axis=0) - view.color[above].mean(axis=0)).max() > 10


def test_depth_through_a_vision_panel_is_what_lies_behind_it(dressed_view, robot):
    world, d, view, X_WC, sim, _ = dressed_view
    x0, z0, x1, z1 = d.glass_D
    # the panel's inner part, projected: the opening in the leaf
    door = world.door
    gx, gz = np.meshgrid(np.linspace(x0 + 0.03, x1 - 0.03, 5), np.linspace(z0 + 0.03, z1 - 0.03, 5))
    pts = np.column_stack([gx.ravel(), np.zeros(gx.size), gz.ravel(), np.ones(gx.size)])
    p_C = (np.linalg.inv(X_WC) @ door.X_WD @ pts.T)[:3]
    uv = np.rint((sim.K @ (p_C / p_C[2]))[:2]).astype(int)
    glass_z = p_C[2]
    z = view.depth_m[uv[1], uv[0]]
    assert not np.isin(view.geom[uv[1], uv[0]], [world.model.geom("dress_glass").id]).any()  # never the glass
    assert np.all((z == 0) | (z > glass_z + 0.3))  # the room beyond (or nothing), not the glass plane
    assert not np.any(view.part[uv[1], uv[0]] == Part.LEAF)
    # the colour pass draws the glass: its tint is on the pixels (a transparent geom, not a hole)
    assert world.model.geom("dress_glass").rgba is not None
    glass_mat = world.model.geom_matid[world.model.geom("dress_glass").id]
    assert 0.0 < world.model.mat_rgba[glass_mat, 3] < 0.5


def test_perception_finds_the_handle_among_the_dressing(robot):
    detector = load_detector("learned")
    config = PerceptionConfig()
    errors, seen = [], []
    for k, combo in enumerate((("ccw", "+y", "lever"), ("cw", "-y", "knob"), ("cw", "+y", "pull_bar"))):
        case = make_case(20 + k, combo)
        door, handle = case.door, case.door.handles[0]
        d = _draw(case, 100 + k, replace(EVERYTHING, p_poster_on_leaf=0.0))
        world = build_world(robot, door, nominal_door_dynamics(door, handle.type), case.occupancy,
                            case.base_start_xytheta[:2], dressing=d)
        world.reset(case.base_start_xytheta, robot.tuck_q)
        scene = scene_for_door(door, handle.face, np.random.default_rng(k), config.sim, wall_thickness_m=0.10)
        X_WH = door.X_WD @ handle.X_DH
        X_WC = camera_facing_handle(X_WH, 0.55, 0.1)
        capture = render_capture_mujoco(world, scene, X_WC, X_WC, config, np.random.default_rng(k))
        seen.append(_pixels_of(world, world_camera(world, scene, config.sim).render(world.data, X_WC, config.sim.K),
                               "dress_").mean())
        # the map's door 2 cm and 1.5° off the truth, as the trials' bounded prior error
        prior = parse_door_spec(door_spec_to_dict(door) | {
            "X_WD": (door.X_WD @ make_transform(rot_z(0.026), [0.015, 0.0, 0.013])).tolist()})
        est = estimate_handle(capture, prior, detector, config)
        assert est.found, est.reason
        errors.append(np.linalg.norm(np.asarray(est.p_WH) - X_WH[:3, 3]))
    assert max(seen) > 0.02  # the dressing is in the look (a switch, a sign, a second door's trim)
    assert max(errors) < 0.02, errors


def test_what_collides_stays_off_the_robots_planned_path(robot):
    config = DressingConfig(p_cabinet=1.0, p_rack=1.0, p_door_stop=1.0)
    plan_config = PlanConfig(collision_margin_m=0.03, pass_through=True, pass_wall_depth_m=0.10)
    L, W = robot.base.footprint_m
    checked = 0
    for i in (1, 6, 9):
        case = make_trial_case(i, trial_seed(7, i))
        d = _draw(case, i, config)
        boxes = collidable_footprints_W(case.door, d)
        assert len(boxes) >= 2
        plan = plan_door_opening(case.door, case.face, robot, dressed_occupancy(case.occupancy, case.door, d),
                                 case.start_xytheta, robot.tuck_q, plan_config)
        assert plan.ok, plan.reason
        for wp in plan.waypoints:
            x, y, th = wp.base_xytheta
            c, s = np.cos(th), np.sin(th)
            fp = np.array([[L / 2, W / 2], [-L / 2, W / 2], [-L / 2, -W / 2], [L / 2, -W / 2]])
            fp = fp @ np.array([[c, s], [-s, c]]) + [x, y]
            # the mapped furniture everywhere; the unmapped door stop (no LiDAR map shows it) only
            # until the leaf is half open: it stands behind the leaf's open position, where a pull
            # door's swing to 90° for a pass takes the base, which meets it as a real one would
            # (the trial reports the touch)
            for k, box in enumerate(boxes):
                if k < d.mapped or wp.door_angle_rad < np.deg2rad(45.0):
                    assert not _overlap(_rect_poly(fp, 0.01), box), (i, wp.phase)
        checked += 1
    assert checked == 3
