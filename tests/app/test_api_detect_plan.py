"""Detections on a simulated capture against the door's prior, explicit apply, and plans."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.se3 import rotation_angle
from pipeline.io.door_spec import door_spec_to_dict


@pytest.fixture
def door_and_capture(client, sim_sample, sim_npz):
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)})
    assert door.status_code == 201, door.text
    cap = client.post("/api/captures", files={"file": ("sim.npz", sim_npz)})
    assert cap.status_code == 201, cap.text
    return door.json(), cap.json()


def test_detect_stores_estimate_and_offset_from_prior(recorded_events, client, door_and_capture, sim_sample):
    door, cap = door_and_capture
    r = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]})
    assert r.status_code == 201, r.text
    det = r.json()
    assert det["found"], det["reason"]
    est = det["estimate"]
    truth = sim_sample.truth
    assert det["face"] == truth.face
    assert np.linalg.norm(np.asarray(est["p_WH"]) - truth.p_WH) < 0.01  # within 1 cm of the simulated truth
    # the normal from the leaf around the handle, with its own 1-sigma angle
    assert est["normal_source"] == "leaf" and 0 < est["sigma_n_rad"] < 0.02
    prior = np.asarray(door["X_WH"][truth.face])
    np.testing.assert_allclose(det["prior_X_WH"], prior)
    assert det["distance_m"] == pytest.approx(np.linalg.norm(np.asarray(est["p_WH"]) - prior[:3, 3]))
    R = prior[:3, :3].T @ np.asarray(est["X_WH"])[:3, :3]
    assert det["angle_rad"] == pytest.approx(float(rotation_angle(R)), abs=1e-9)
    assert det["door_version"] == 1 and det["applied_at"] is None
    assert client.get(f"/api/detections/{det['id']}").json() == det
    assert [d["id"] for d in client.get("/api/detections", params={"door_id": door["id"]}).json()] == [det["id"]]
    kinds = [k for k, _ in recorded_events]
    assert "detection.created" in kinds and "capture.created" in kinds
    payload = next(p for k, p in recorded_events if k == "detection.created")
    assert payload["estimate"]["p_WH"] == est["p_WH"] and payload["detection_id"] == det["id"]
    # the detector's cluster, deprojected for the 3D view: on the handle, in front of the door plane
    cluster_W = payload["cluster_points_W"]
    assert cluster_W.shape[1] == 3 and len(cluster_W) > 20
    assert np.median(np.linalg.norm(cluster_W - truth.p_WH, axis=1)) < 0.12
    plane = np.asarray(est["plane_W"])
    assert np.median(cluster_W @ plane[:3] + plane[3]) > 0.01
    cloud = next(p for k, p in recorded_events if k == "capture.created")
    assert cloud["points_W"].shape[1] == 3 and cloud["colors"].dtype == np.uint8


def test_detection_stores_the_handle_cluster_pixels(client, door_and_capture, sim_sample):
    door, cap = door_and_capture
    for body in ({"capture_id": cap["id"]}, {"capture_id": cap["id"], "frame_index": 1}):
        det = client.post(f"/api/doors/{door['id']}/detect", json=body).json()
        assert det["found"], det["reason"]
        est = det["estimate"]
        uv = np.asarray(est["cluster_uv"])
        assert uv.ndim == 2 and uv.shape[1] == 2 and 0 < len(uv) <= 4000 and np.issubdtype(uv.dtype, np.integer)
        # pixels of the reference frame of the stored capture: they fall on the simulated handle there
        mask = sim_sample.truth.handle_mask[est["frame_index"]]
        assert mask[uv[:, 1], uv[:, 0]].mean() > 0.9
        stored = client.get(f"/api/detections/{det['id']}").json()["estimate"]
        assert stored["cluster_uv"] == est["cluster_uv"] and stored["frame_index"] == est["frame_index"]
        assert stored == est
    assert est["frame_index"] == 1


def test_detect_rejects_bad_requests(client, door_and_capture):
    door, cap = door_and_capture
    r = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"], "config": {"no_such": 1}})
    assert r.status_code == 422 and r.json()["field"] == "config.no_such"
    r = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"], "config": {"dbscan_eps_m": "x"}})
    assert r.status_code == 422 and r.json()["field"] == "config.dbscan_eps_m"
    r = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"], "frame_index": 5})
    assert r.status_code == 422 and r.json()["field"] == "frame_index"
    assert client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": 999}).status_code == 404
    assert client.get("/api/detections").json() == []


def test_apply_writes_estimate_into_door_only_when_asked(client, door_and_capture, sim_sample):
    door, cap = door_and_capture
    det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]}).json()
    assert client.get(f"/api/doors/{door['id']}").json()["version"] == 1  # detecting never edits the door
    url = f"/api/detections/{det['id']}/apply"
    assert client.post(url, json={}).status_code == 428
    assert client.post(url, json={}, headers={"If-Match": '"7"'}).status_code == 409
    r = client.post(url, json={"target": "handle"}, headers={"If-Match": '"1"'})
    assert r.status_code == 200, r.text
    applied = r.json()
    assert applied["version"] == 2
    np.testing.assert_allclose(applied["X_WH"][det["face"]], det["estimate"]["X_WH"], atol=1e-9)
    np.testing.assert_allclose(applied["spec"]["X_WD"], door["spec"]["X_WD"])  # target=handle leaves X_WD
    again = client.post(url, json={}, headers={"If-Match": '"2"'})
    assert again.status_code == 409 and again.json()["field"] == "detection_id"
    record = client.get(f"/api/detections/{det['id']}").json()
    assert record["applied_door_version"] == 2 and record["applied_at"] is not None


def test_apply_both_moves_door_upright_and_matches_estimate(client, door_and_capture):
    door, cap = door_and_capture
    det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]}).json()
    r = client.post(f"/api/detections/{det['id']}/apply", json={"target": "both", "version": 1})
    assert r.status_code == 200, r.text
    X_WD = np.asarray(r.json()["spec"]["X_WD"])
    np.testing.assert_allclose(X_WD[:3, 2], [0, 0, 1], atol=1e-9)  # still upright
    assert X_WD[2, 3] == pytest.approx(door["spec"]["X_WD"][2][3])  # still on the floor
    np.testing.assert_allclose(r.json()["X_WH"][det["face"]], det["estimate"]["X_WH"], atol=1e-9)


def _base_in_front(door: dict, face: str, distance_m: float = 1.0) -> list[float]:
    X_WH = np.asarray(door["X_WH"][face])
    n = X_WH[:3, 2]
    p = X_WH[:3, 3] + distance_m * n
    return [float(p[0]), float(p[1]), float(np.arctan2(-n[1], -n[0]))]


def test_plan_is_built_stored_and_listed(recorded_events, client, door_and_capture, sim_sample):
    door, _ = door_and_capture
    face = sim_sample.truth.face
    r = client.post(f"/api/doors/{door['id']}/plans", json={"face": face,
                                                            "base_start_xytheta": _base_in_front(door, face)})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["status"] in ("ok", "refused")
    assert plan["status"] == ("ok" if plan["result"]["ok"] else "refused")
    if plan["status"] == "ok":
        assert plan["n_waypoints"] == len(plan["result"]["waypoints"]) > 0
        assert plan["duration_s"] > 0
    assert plan["door_version"] == 1 and plan["trigger"] == "request"
    assert client.get(f"/api/plans/{plan['id']}").json() == plan
    listed = client.get("/api/plans", params={"door_id": door["id"]}).json()
    assert [p["id"] for p in listed] == [plan["id"]] and "result" not in listed[0]
    created = next(p for k, p in recorded_events if k == "plan.created")
    assert created["plan_id"] == plan["id"] and created["plan"] == plan["result"]
    if plan["status"] != "ok":
        cur = client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": 0.0})
        assert cur.status_code == 422 and "refused" in cur.json()["detail"]
        return
    # the scrubber: POST a time along T, every 3D view is told (plan.cursor), nothing is stored
    waypoints = plan["result"]["waypoints"]
    k = len(waypoints) // 2
    t_mid = 0.5 * (waypoints[k - 1]["t"] + waypoints[k]["t"])
    cur = client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": t_mid})
    assert cur.status_code == 202, cur.text
    assert cur.json() == {"plan_id": plan["id"], "t_s": pytest.approx(t_mid), "phase": waypoints[k]["phase"]}
    moved = [p for kind, p in recorded_events if kind == "plan.cursor"]
    assert moved == [{"plan_id": plan["id"], "t_s": pytest.approx(t_mid), "phase": waypoints[k]["phase"]}]
    assert client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": plan["duration_s"]}).status_code == 202
    past = client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": plan["duration_s"] + 1.0})
    assert past.status_code == 422 and past.json()["field"] == "t_s" and "past the end" in past.json()["detail"]
    assert client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": -0.1}).status_code == 422
    assert client.post(f"/api/plans/{plan['id']}/cursor", json={"t": 1.0}).status_code == 422
    assert client.post(f"/api/plans/{plan['id'] + 999}/cursor", json={"t_s": 0.0}).status_code == 404
    assert client.get(f"/api/plans/{plan['id']}").json() == plan


def test_plan_refused_is_stored_with_reason(client, door_and_capture, sim_sample):
    door, _ = door_and_capture
    face = sim_sample.truth.face
    far = _base_in_front(door, face, distance_m=1.0)
    far[0] += 40.0  # 40 m away, beyond any approach
    r = client.post(f"/api/doors/{door['id']}/plans", json={"face": face, "base_start_xytheta": far,
                                                            "config": {"approach_time_limit_s": 0.5}})
    assert r.status_code == 201, r.text
    if r.json()["status"] == "refused":
        assert r.json()["reason"]
    assert client.post(f"/api/doors/{door['id']}/plans", json={"face": face}).json()["field"] == "base_start_xytheta"
    bad = client.post(f"/api/doors/{door['id']}/plans", json={"base_start_xytheta": far, "config": {"nope": 1}})
    assert bad.status_code == 422 and bad.json()["field"] == "config.nope"
