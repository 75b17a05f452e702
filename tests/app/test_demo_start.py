"""``doorkit serve --demo``: the simulated robot stands in free space of the office map, in front of the
demo door on its camera's side, and the real planner plans the door from there."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import select

from app.db.migrate import upgrade_to_head
from app.db.models import DoorRow, RobotRow
from app.db.session import make_engine, make_session_factory
from app.services.blobs import BlobStore
from app.services.demo import demo_base_poses, footprint_is_free, seed_demo
from app.services.planning import planar_from_M
from pipeline.io.door_spec import parse_door_spec
from pipeline.io.ros_map import load_ros_map
from pipeline.planning import door_plan

MAP_DIR = "maps/office"
SEED = 0  # Settings.demo_seed's default


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    engine = make_engine(f"sqlite:///{tmp / 'doorkit.sqlite'}")
    upgrade_to_head(engine)
    session_factory = make_session_factory(engine)
    ids = seed_demo(session_factory, BlobStore(tmp / "blobs"), MAP_DIR, seed=SEED)
    with session_factory() as s:
        robot = s.get(RobotRow, ids["robot_id"])
        door = s.get(DoorRow, ids["door_id"])
        names = [d.name for d in s.scalars(select(DoorRow).order_by(DoorRow.id))]
        out = {"ids": ids, "M": robot.M, "target": robot.target_door_id, "spec": dict(door.spec), "names": names}
    engine.dispose()
    return out


def test_footprint_check_sees_walls_and_the_map_edge():
    occupancy = load_ros_map(f"{MAP_DIR}/office.yaml")
    X = np.eye(4)
    X[:2, 3] = (1.9, 4.55)  # corridor in front of office-n1
    assert footprint_is_free(occupancy, X)
    X[:2, 3] = (16.41, 4.9)  # where the demo robot stood before: 9 cm from the map's east edge
    assert not footprint_is_free(occupancy, X)
    X[:2, 3] = (1.52, 6.0)  # on the north wall
    assert not footprint_is_free(occupancy, X)


def test_demo_robot_streams_from_free_space_and_plans_from_there(demo):
    from app.robot_client import SimFrameSource
    from pipeline.robot.model import load_default_robot

    occupancy = load_ros_map(f"{MAP_DIR}/office.yaml")
    assert demo["ids"]["seeded"] and demo["target"] == demo["ids"]["door_id"]
    source = SimFrameSource(seed=SEED)
    poses = demo_base_poses(source, np.asarray(demo["spec"]["X_WD"], dtype=float))
    # every base pose the robot streams (and the one stored on the robot) is free in the map
    assert all(footprint_is_free(occupancy, X_WM) for X_WM in poses)
    np.testing.assert_allclose(demo["M"], poses[0])
    # ... on the camera's side of the door: the base is in front of the face the camera looks at
    X_WD = np.asarray(demo["spec"]["X_WD"], dtype=float)
    y_D = [(np.linalg.inv(X_WD) @ X)[1, 3] for X in poses]
    assert np.all(np.sign(y_D) == np.sign(y_D[0])) and min(abs(y) for y in y_D) > 0.3
    # the door as the demo adopts it (the scene's dims and handles, the mapped X_WD): it plans from the
    # farthest and the nearest view, as a live replan would
    spec = source.prior_spec
    spec["name"] = demo["spec"]["name"]
    door = parse_door_spec(spec)
    np.testing.assert_allclose(door.X_WD, X_WD, atol=1e-9)
    robot = load_default_robot()
    for X_WM in (poses[0], poses[-1]):
        plan = door_plan.plan_door_opening(door, None, robot, occupancy, np.asarray(planar_from_M(X_WM)))
        assert plan.ok, plan.reason
        assert len(plan.waypoints) > 2
