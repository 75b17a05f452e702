"""Recordings: GET /api/{captures,detections,plans}/{id}/recording.mcap, read back with the mcap reader, and
the round trip: a detection's recording imports back through the capture import and detects the same handle."""

from __future__ import annotations

import json
from datetime import datetime, timezone

import numpy as np
import pytest

from api_helpers import OFFICE, office_map_files  # this folder
from pipeline.io.door_spec import door_spec_to_dict
from pipeline.recording.reader import iter_decoded, recording_topics

COLOR, DEPTH, INFO = "/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info"


def _decoded(data: bytes, topic: str) -> list[tuple[int, object]]:
    return [(t, m) for _, _, t, m in iter_decoded(data, [topic])]


def _pose(p) -> np.ndarray:
    from pipeline.geometry.se3 import make_transform, quat_wxyz_to_rotation

    q = p.orientation
    return make_transform(quat_wxyz_to_rotation([q.w, q.x, q.y, q.z]), [p.position.x, p.position.y, p.position.z])


def _download(client, path: str) -> bytes:
    r = client.get(path)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    assert r.content[:8] == b"\x89MCAP0\r\n"
    assert int(r.headers["x-recording-messages"]) == sum(t["count"] for t in recording_topics(r.content))
    return r.content


def test_capture_recording(client, sim_npz, sim_sample):
    cap = client.post("/api/captures", files={"file": ("sim.npz", sim_npz)}).json()
    r = client.get(f"/api/captures/{cap['id']}/recording.mcap")
    assert f'filename="capture-{cap["id"]}.mcap"' in r.headers["content-disposition"]
    data = _download(client, f"/api/captures/{cap['id']}/recording.mcap")
    topics = {t["topic"]: t for t in recording_topics(data)}
    n = sim_sample.capture.n_frames
    assert topics[COLOR]["count"] == n and topics[DEPTH]["count"] == n and topics["/tf"]["count"] == n
    assert topics[INFO]["msgtype"] == "foxglove.CameraCalibration"
    stamps = [t for t, _ in _decoded(data, COLOR)]
    assert stamps == np.round(sim_sample.capture.timestamp * 1e9).astype(np.int64).tolist()
    assert client.get("/api/captures/9999/recording.mcap").status_code == 404


@pytest.mark.parametrize("detector", ["prior", "torch"])
def test_detection_recording_reimports_to_the_same_estimate(client, sim_npz, sim_sample, detector):
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    cap = client.post("/api/captures", files={"file": ("sim.npz", sim_npz)}).json()
    det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"], "detector": detector}).json()
    assert det["found"], det["reason"]
    data = _download(client, f"/api/detections/{det['id']}/recording.mcap")
    (_, pose), = _decoded(data, "/handle/estimate")
    np.testing.assert_allclose(_pose(pose.pose), det["estimate"]["X_WH"], atol=1e-12)
    (_, prior), = _decoded(data, "/handle/prior")
    np.testing.assert_allclose(_pose(prior.pose), det["prior_X_WH"], atol=1e-12)
    (_, spec), = _decoded(data, "/door/spec")
    assert spec == door["spec"]

    # back in through the capture import the console uses for ROS bags and MCAP files
    suggested = client.post("/api/captures/rosbag/topics", files={"file": ("rec.mcap", data)}).json()["suggested"]
    assert suggested == {"color_topic": COLOR, "depth_topic": DEPTH, "info_topic": INFO}
    again = client.post("/api/captures/rosbag", files={"file": ("rec.mcap", data)}, data=suggested)
    assert again.status_code == 201, again.text
    again = again.json()
    assert again["n_frames"] == cap["n_frames"] and again["has_pose"]
    np.testing.assert_allclose(again["X_WC"], cap["X_WC"], atol=1e-12)
    re_det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": again["id"], "detector": detector})
    re_det = re_det.json()
    assert re_det["found"] and re_det["estimate"]["detector"] == det["estimate"]["detector"]
    error_m = np.linalg.norm(np.asarray(re_det["estimate"]["p_WH"]) - det["estimate"]["p_WH"])
    assert error_m < 1e-4  # target: the same estimate within 0.1 mm
    np.testing.assert_allclose(re_det["estimate"]["X_WH"], det["estimate"]["X_WH"], atol=1e-4)
    assert re_det["estimate"]["box_xyxy"] == pytest.approx(det["estimate"]["box_xyxy"])
    assert client.get("/api/detections/9999/recording.mcap").status_code == 404


@pytest.fixture
def office_door(client):
    map_id = client.post("/api/maps", files=office_map_files(), data={"name": "office"}).json()["id"]
    spec = json.loads((OFFICE / "doors" / "office-n1.json").read_text())
    return client.post("/api/doors", json={"map_id": map_id, "spec": spec}).json()


def test_plan_recording_runs_from_the_plans_creation(client, office_door):
    r = client.post(f"/api/doors/{office_door['id']}/plans",
                    json={"face": "-y", "base_start_xytheta": [1.975, 4.5, 1.5708]})
    plan = r.json()
    assert plan["status"] == "ok", plan["reason"]
    data = _download(client, f"/api/plans/{plan['id']}/recording.mcap")
    joints = _decoded(data, "/joint_states")
    assert len(joints) == plan["n_waypoints"]
    created = datetime.fromisoformat(plan["created_at"])
    created = created if created.tzinfo else created.replace(tzinfo=timezone.utc)
    t0 = round(created.timestamp() * 1e9)
    waypoints = plan["result"]["waypoints"]
    offsets = np.round(np.array([w["t"] for w in waypoints]) * 1e9).astype(np.int64)
    assert [t for t, _ in joints] == (t0 + offsets).tolist()
    np.testing.assert_array_equal(joints[-1][1]["position"], waypoints[-1]["a"])
    logs = [m.message for _, m in _decoded(data, "/log")]
    assert logs[0].startswith(f"doorkit plan {plan['id']}") and any("phase swing" in m for m in logs)


def test_refused_plan_recording_says_why(client, office_door):
    r = client.post(f"/api/doors/{office_door['id']}/plans",
                    json={"face": "-y", "base_start_xytheta": [1.975, 4.5, 1.5708],
                          "config": {"max_joint_jump_rad": 0.01}})
    plan = r.json()
    assert plan["status"] == "refused"
    data = _download(client, f"/api/plans/{plan['id']}/recording.mcap")
    errors = [m.message for _, m in _decoded(data, "/log") if m.level == 4]
    assert errors == [f"plan refused: {plan['reason']}"]
    assert client.get("/api/plans/9999/recording.mcap").status_code == 404
