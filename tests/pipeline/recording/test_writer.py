"""MCAP recordings read back with the mcap library: channels, schema names, counts and decoded payloads."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest

from mcap_helpers import counts, matrix, on, pose_matrix, read_all, schemas, stamp_ns, summary_of  # this folder
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.capture import capture_from_arrays
from pipeline.recording.writer import (Recording, RecordingConfig, default_robot_description, parse_estimate,
                                       parse_plan, write_recording)

ROBOT = default_robot_description()


@pytest.fixture(scope="module")
def sample():
    from pipeline.sim import SimConfig, simulate

    return simulate(5, SimConfig(image_width=320, image_height=180), n_frames=3)


@pytest.fixture(scope="module")
def robot_capture(sample):
    """The simulated frames with a base pose and arm joints per frame (seeded), as a robot would send."""
    rng = np.random.default_rng(7)
    cap = sample.capture
    M = np.stack([make_transform(rot_z(float(rng.uniform(-3, 3))), [*rng.uniform(-2, 2, 2), 0.0])
                  for _ in range(cap.n_frames)])
    return dataclasses.replace(cap, M=M, a=rng.uniform(-1.5, 1.5, (cap.n_frames, len(ROBOT.joint_names))))


@pytest.fixture(scope="module")
def estimate(sample):
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle

    est = detect_handle(sample.capture, sample.prior, None, DetectConfig())
    assert est.found, est.reason
    return est


def test_capture_door_estimate_round_trip_through_the_mcap_reader(robot_capture, sample, estimate):
    cap = robot_capture
    buf = io.BytesIO()
    summary = write_recording(buf, capture=cap, door=sample.prior, estimate=estimate, robot=ROBOT,
                              prior_X_WH=np.asarray(sample.prior.X_WD) @ np.asarray(sample.prior.handles[0].X_DH))
    messages = read_all(buf.getvalue())
    n = cap.n_frames
    assert dict(counts(messages)) == summary.counts
    assert schemas(messages) == {
        "/camera/color/image_raw": "foxglove.RawImage", "/camera/aligned_depth_to_color/image_raw": "foxglove.RawImage",
        "/camera/color/camera_info": "foxglove.CameraCalibration", "/camera/depth/points": "foxglove.PointCloud",
        "/tf": "foxglove.FrameTransforms", "/tf_static": "foxglove.FrameTransforms",
        "/joint_states": "sensor_msgs/msg/JointState", "/robot_description": "std_msgs/msg/String",
        "/door/scene": "foxglove.SceneUpdate", "/door/spec": "doorkit.DoorSpec",
        "/handle/prior": "foxglove.PoseInFrame", "/handle/estimate": "foxglove.PoseInFrame",
        "/handle/estimate/scene": "foxglove.SceneUpdate", "/handle/estimate/json": "doorkit.HandleEstimate",
        "/handle/cluster": "foxglove.PointCloud", "/camera/color/annotations": "foxglove.ImageAnnotations"}
    c = counts(messages)
    for topic in ("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info",
                  "/camera/depth/points", "/joint_states"):
        assert c[topic] == n, topic
    assert c["/tf"] == n + 1  # a camera (and base) pose per frame, the estimated handle once
    summary_file = summary_of(buf.getvalue())
    depth_channel = next(ch for ch in summary_file.channels.values() if ch.topic.endswith("aligned_depth_to_color/image_raw"))
    assert float(depth_channel.metadata["depth_scale"]) == cap.depth_scale

    times = np.round(cap.timestamp * 1e9).astype(np.int64)  # the data's times, not the wall clock
    for i, (t, img) in enumerate(on(messages, "/camera/color/image_raw")):
        assert t == times[i] and stamp_ns(img.timestamp) == times[i] and img.encoding == "rgb8"
        assert np.array_equal(np.frombuffer(img.data, np.uint8).reshape(cap.color[i].shape), cap.color[i])
    for i, (t, img) in enumerate(on(messages, "/camera/aligned_depth_to_color/image_raw")):
        assert img.encoding == "16UC1" and img.step == 2 * cap.width
        assert np.array_equal(np.frombuffer(img.data, "<u2").reshape(cap.height, cap.width), cap.depth[i])
    _, info = on(messages, "/camera/color/camera_info")[0]
    np.testing.assert_array_equal(np.reshape(info.K, (3, 3)), cap.K)
    assert (info.width, info.height, info.frame_id) == (cap.width, cap.height, "camera_optical")
    frame_tfs = [(t, tfs) for t, tfs in on(messages, "/tf") if tfs.transforms[0].child_frame_id == "camera_optical"]
    assert [t for t, _ in frame_tfs] == times.tolist()
    for i, (t, tfs) in enumerate(frame_tfs):
        by_child = {tf.child_frame_id: tf for tf in tfs.transforms}
        assert by_child["camera_optical"].parent_frame_id == "map" and by_child["base_footprint"].parent_frame_id == "map"
        np.testing.assert_allclose(matrix(by_child["camera_optical"].translation, by_child["camera_optical"].rotation),
                                   cap.X_WC[i], atol=1e-12)
        np.testing.assert_allclose(matrix(by_child["base_footprint"].translation, by_child["base_footprint"].rotation),
                                   cap.M[i], atol=1e-12)
    for i, (t, js) in enumerate(on(messages, "/joint_states")):
        assert js["name"] == list(ROBOT.joint_names) and t == times[i]
        np.testing.assert_array_equal(js["position"], cap.a[i])
        assert js["header"]["stamp"]["sec"] * 10**9 + js["header"]["stamp"]["nanosec"] == times[i]
    assert "<robot" in on(messages, "/robot_description")[0][1]["data"]
    for _, cloud in on(messages, "/camera/depth/points"):
        pts = np.frombuffer(cloud.data, dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
        assert cloud.point_stride == 16 and 0 < len(pts) <= RecordingConfig().cloud_points
        assert np.all(pts["xyz"][:, 2] > 0)  # in front of the camera (optical frame: +z forward)

    est = estimate.to_json()
    t_est, pose = on(messages, "/handle/estimate")[0]
    assert t_est == times[est["frame_index"]] and pose.frame_id == "map"
    np.testing.assert_allclose(pose_matrix(pose.pose), est["X_WH"], atol=1e-12)
    assert on(messages, "/handle/estimate/json")[0][1] == est
    _, scene = on(messages, "/handle/estimate/scene")[0]
    sphere = scene.entities[0].spheres[0]
    assert sphere.size.x == pytest.approx(2 * est["sigma_p_m"])
    np.testing.assert_allclose([sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z],
                               est["p_WH"], atol=1e-12)
    arrow = pose_matrix(scene.entities[0].arrows[0].pose)  # an arrow points along its +x: the face normal
    np.testing.assert_allclose(arrow[:3, 0], est["n_W"], atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(arrow[:3, :3]), 1.0, atol=1e-12)
    _, notes = on(messages, "/camera/color/annotations")[0]
    box = notes.points[0].points
    assert [box[0].x, box[0].y, box[2].x, box[2].y] == pytest.approx(est["box_xyxy"])
    _, cluster = on(messages, "/handle/cluster")[0]
    assert len(cluster.data) // 16 == len(est["cluster_uv"])

    _, static = on(messages, "/tf_static")[0]
    by_child = {tf.child_frame_id: tf for tf in static.transforms}
    np.testing.assert_allclose(matrix(by_child["door"].translation, by_child["door"].rotation), sample.prior.X_WD,
                               atol=1e-12)
    handle = sample.prior.handles[0]
    from pipeline.recording.messages import handle_frame

    assert by_child[handle_frame(handle.face)].parent_frame_id == "door_leaf"
    _, door_scene = on(messages, "/door/scene")[0]
    leaf = next(e for e in door_scene.entities if e.id == "door/leaf")
    assert leaf.frame_id == "door_leaf" and leaf.cubes[0].size.x == pytest.approx(sample.prior.width)


def test_a_capture_without_timestamps_is_spaced_by_the_frame_period(sample):
    cap = dataclasses.replace(sample.capture, timestamp=None)
    buf = io.BytesIO()
    write_recording(buf, capture=cap, config=RecordingConfig(frame_period_s=0.5, cloud_points=0, color_format="png"))
    messages = read_all(buf.getvalue())
    assert [t for t, _ in on(messages, "/camera/color/image_raw/compressed")] == [0, 500_000_000, 1_000_000_000]
    assert "/camera/depth/points" not in counts(messages)
    import cv2

    _, png = on(messages, "/camera/color/image_raw/compressed")[1]
    assert png.format == "png"
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(png.data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(decoded, cap.color[1])  # png is lossless


@pytest.fixture(scope="module")
def planned():
    from pipeline.planning.door_plan import plan_door_opening
    from pipeline.planning.scenarios import make_case
    from pipeline.robot.model import load_default_robot

    case = make_case(3, ("cw", "+y", "lever"))
    plan = plan_door_opening(case.door, case.face, load_default_robot(), case.occupancy, case.base_start_xytheta)
    assert plan.ok, plan.reason
    return case.door, plan.to_json()


def test_plan_recording_animates_base_joints_leaf_and_hand(planned):
    door, plan = planned
    t0 = 1_700_000_000.25
    buf = io.BytesIO()
    write_recording(buf, door=door, plan=parse_plan(plan), robot=ROBOT, plan_start_s=t0)
    messages = read_all(buf.getvalue())
    waypoints = plan["waypoints"]
    times = round(t0 * 1e9) + np.round(np.array([w["t"] for w in waypoints]) * 1e9).astype(np.int64)
    c = counts(messages)
    for topic in ("/joint_states", "/plan/hand", "/door/state", "/tf"):
        assert c[topic] == len(waypoints), topic
    assert [t for t, _ in on(messages, "/joint_states")] == times.tolist()
    for (t, js), w in zip(on(messages, "/joint_states"), waypoints):
        np.testing.assert_array_equal(js["position"], w["a"])
    for (t, hand), w in zip(on(messages, "/plan/hand"), waypoints):
        np.testing.assert_allclose(pose_matrix(hand.pose), w["X_WE"], atol=1e-12)
    last_tf = {tf.child_frame_id: tf for tf in on(messages, "/tf")[-1][1].transforms}
    np.testing.assert_allclose(matrix(last_tf["base_footprint"].translation, last_tf["base_footprint"].rotation),
                               waypoints[-1]["M"], atol=1e-12)
    leaf = matrix(last_tf["door_leaf"].translation, last_tf["door_leaf"].rotation)
    assert waypoints[-1]["door_angle_rad"] > 0.5
    # a cw door opens by a negative turn about the hinge (+z of D)
    np.testing.assert_allclose(leaf, make_transform(rot_z(-waypoints[-1]["door_angle_rad"])), atol=1e-12)
    turned = max(waypoints, key=lambda w: w["handle_angle_rad"])
    k = waypoints.index(turned)
    tf_k = {tf.child_frame_id: tf for tf in on(messages, "/tf")[k][1].transforms}
    from pipeline.planning.door_plan import handle_pose_D

    np.testing.assert_allclose(matrix(tf_k["handle_plus_y"].translation, tf_k["handle_plus_y"].rotation),
                               handle_pose_D(door.handle_on("+y"), turned["handle_angle_rad"]), atol=1e-12)
    logs = [m for _, m in on(messages, "/log")]
    phases = list(dict.fromkeys(w["phase"] for w in waypoints))
    assert [m.message.split()[2] for m in logs] == phases and all(m.level == 2 for m in logs)  # INFO
    _, path = on(messages, "/plan/path")[0]
    hand_path = next(e for e in path.entities if e.id == "plan/hand_path").lines[0].points
    assert len(hand_path) == len(waypoints)
    assert on(messages, "/plan/summary")[0][1]["strategy"] == plan["strategy"]


def test_refused_plan_is_a_log_error_with_its_reason(planned):
    door, _ = planned
    refused = {"ok": False, "reason": "grasp: IK did not converge", "colliding_part": "link4 vs walls"}
    buf = io.BytesIO()
    write_recording(buf, door=door, plan=parse_plan(refused), plan_start_s=5.0)
    messages = read_all(buf.getvalue())
    (t, log), = on(messages, "/log")
    assert t == 5_000_000_000 and log.level == 4  # ERROR
    assert "IK did not converge" in log.message and "link4 vs walls" in log.message
    assert "/joint_states" not in counts(messages)


def test_robot_series_takes_arrays_for_a_run_with_wrench(planned):
    door, _ = planned
    rng = np.random.default_rng(2)
    n = 5
    t_ns = 10**9 + np.arange(n) * 100_000_000
    wrench = rng.normal(size=(n, 6))
    angles = np.linspace(0.0, 0.4, n)
    buf = io.BytesIO()
    with Recording(buf, RecordingConfig(), ROBOT) as rec:
        rec.add_door(door, int(t_ns[0]))
        rec.add_robot_series(t_ns, M=np.tile(np.eye(4), (n, 1, 1)), a=rng.uniform(-1, 1, (n, 7)),
                             leaf_angle_rad=angles, wrench=wrench)
        summary = rec.close()
    messages = read_all(buf.getvalue())
    assert summary.counts["/wrench"] == n and summary.start_ns == t_ns[0] and summary.end_ns == t_ns[-1]
    for (t, w), expected in zip(on(messages, "/wrench"), wrench):
        assert [w["wrench"]["force"][k] for k in "xyz"] + [w["wrench"]["torque"][k] for k in "xyz"] == \
            pytest.approx(expected.tolist())
    assert [s["leaf_angle_rad"] for _, s in on(messages, "/door/state")] == pytest.approx(angles.tolist())
    with Recording(io.BytesIO(), RecordingConfig(), ROBOT) as rec:
        with pytest.raises(ValueError, match="wrench: shape"):
            rec.add_robot_series(t_ns, wrench=wrench[:, :3])
        with pytest.raises(ValueError, match="door: leaf and handle angles need"):
            rec.add_robot_series(t_ns, leaf_angle_rad=angles)
        with pytest.raises(ValueError, match="a: 3 joint values"):
            rec.add_robot_series(t_ns[:1], a=np.zeros((1, 3)))


def test_bad_inputs_are_value_errors_naming_the_field(sample):
    with pytest.raises(ValueError, match="color_format"):
        RecordingConfig(color_format="bmp")
    with pytest.raises(ValueError, match="nothing to record"):
        write_recording(io.BytesIO())
    with pytest.raises(ValueError, match="estimate: expected"):
        parse_estimate({"p_WH": [0, 0, 0]})
    with pytest.raises(ValueError, match=r"estimate.X_WH: expected shape \(4, 4\)"):
        parse_estimate({"found": True, "X_WH": [[1, 0, 0]]})
    with pytest.raises(ValueError, match="plan.waypoints: an ok plan"):
        parse_plan({"ok": True})
    with pytest.raises(ValueError, match=r"plan.waypoints\[0\].M: missing"):
        parse_plan({"ok": True, "waypoints": [{"t": 0, "phase": "approach"}]})
    negative = capture_from_arrays({**sample.capture.to_arrays(), "timestamp": -np.ones(sample.capture.n_frames)})
    with pytest.raises(ValueError, match="timestamp: negative"):
        write_recording(io.BytesIO(), capture=negative)
