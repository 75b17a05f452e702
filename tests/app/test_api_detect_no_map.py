"""Detections without a door (no map): POST /api/captures/{id}/detect on a simulated capture, the stored row
with no prior, the list filters, the 4xx answers, apply refused unless the request names a door, and the
detection's recording."""

from __future__ import annotations

import numpy as np
import pytest

from app.db.models import DetectionRow
from pipeline.io.door_spec import door_spec_to_dict
from pipeline.recording.reader import iter_decoded, recording_topics

NO_PRIOR = ("door_id", "door_version", "face", "prior_X_WH", "distance_m", "angle_rad", "se3_distance_m")


@pytest.fixture
def capture(client, sim_npz):
    cap = client.post("/api/captures", files={"file": ("sim.npz", sim_npz)})
    assert cap.status_code == 201, cap.text
    return cap.json()


def test_detect_without_door_finds_the_handle_and_stores_no_prior(recorded_events, client, capture, sim_sample):
    r = client.post(f"/api/captures/{capture['id']}/detect", json={})
    assert r.status_code == 201, r.text
    det = r.json()
    assert det["found"], det["reason"]
    truth = sim_sample.truth
    est = det["estimate"]
    assert np.linalg.norm(np.asarray(est["p_WH"]) - truth.p_WH) < 0.02  # the grasp point within 2 cm of the truth
    assert float(np.dot(est["n_W"], truth.n_W)) > 0.95  # the seen face's normal, toward the camera
    assert est["handle_type"] == truth.handle_type and est["detector"] != "prior"
    assert 0 < est["sigma_p_m"] < 0.02
    assert est["normal_source"] in ("leaf", "local") and 0 < est["sigma_n_rad"] < 0.05
    assert {k: det[k] for k in NO_PRIOR} == dict.fromkeys(NO_PRIOR)
    assert det["capture_id"] == capture["id"] and det["applied_at"] is None and det["applied_door_id"] is None
    assert det["config"]["detector"] == "torch" and det["config"]["frame_index"] is None
    assert client.get(f"/api/detections/{det['id']}").json() == det
    # the row as stored
    with client.app.state.services.session_factory() as s:
        row = s.get(DetectionRow, det["id"])
        assert row.door_id is None and row.door_version is None and row.prior_X_WH is None
        assert row.found and row.estimate["p_WH"] == est["p_WH"]
    payload = next(p for k, p in recorded_events if k == "detection.created")
    assert payload["detection_id"] == det["id"] and payload["door_id"] is None
    assert payload["capture_id"] == capture["id"] and payload["prior_X_WH"] is None
    assert payload["distance_m"] is None and payload["angle_rad"] is None
    assert payload["estimate"]["p_WH"] == est["p_WH"]
    cluster_W = payload["cluster_points_W"]
    assert cluster_W.shape[1] == 3 and len(cluster_W) > 20
    assert np.median(np.linalg.norm(cluster_W - truth.p_WH, axis=1)) < 0.12


def test_detect_without_door_on_one_frame(client, capture, sim_sample):
    det = client.post(f"/api/captures/{capture['id']}/detect", json={"frame_index": 1, "method": "paper"}).json()
    assert det["found"], det["reason"]
    est = det["estimate"]
    assert est["frame_index"] == 1 and est["method"] == "paper" and det["config"]["frame_index"] == 1
    uv = np.asarray(est["cluster_uv"])
    assert uv.ndim == 2 and len(uv) > 0
    assert sim_sample.truth.handle_mask[1][uv[:, 1], uv[:, 0]].mean() > 0.9  # the cluster lies on the handle
    assert np.linalg.norm(np.asarray(est["p_WH"]) - sim_sample.truth.p_WH) < 0.03


def test_list_filters_door_less_detections(client, capture, sim_sample):
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    with_door = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": capture["id"]}).json()
    without = client.post(f"/api/captures/{capture['id']}/detect", json={}).json()
    other = client.post("/api/captures", files={"file": ("again.npz", client.get(
        f"/api/captures/{capture['id']}/download").content)}).json()
    elsewhere = client.post(f"/api/captures/{other['id']}/detect", json={}).json()

    def ids(**params):
        r = client.get("/api/detections", params=params)
        assert r.status_code == 200, r.text
        return [d["id"] for d in r.json()]

    assert ids(capture_id=capture["id"]) == [with_door["id"], without["id"]]
    assert ids(capture_id=capture["id"], has_door="false") == [without["id"]]
    assert ids(capture_id=capture["id"], has_door="true") == [with_door["id"]]
    assert ids(has_door="false") == [without["id"], elsewhere["id"]]
    assert ids(capture_id=other["id"]) == [elsewhere["id"]]
    assert ids(door_id=door["id"]) == [with_door["id"]]
    assert with_door["door_id"] == door["id"] and with_door["prior_X_WH"] is not None  # the door route as before
    assert client.get("/api/detections", params={"has_door": "maybe"}).status_code == 422


def test_detect_without_door_rejects_bad_requests(client, capture):
    url = f"/api/captures/{capture['id']}/detect"
    r = client.post(url, json={"config": {"no_such": 1}})
    assert r.status_code == 422 and r.json()["field"] == "config.no_such"
    r = client.post(url, json={"config": {"dbscan_eps_m": "x"}})
    assert r.status_code == 422 and r.json()["field"] == "config.dbscan_eps_m"
    r = client.post(url, json={"frame_index": 2})
    assert r.status_code == 422 and r.json()["field"] == "frame_index" and "2 frame(s)" in r.json()["detail"]
    r = client.post(url, json={"detector": "prior"})  # the prior box is the mapped handle: needs a door
    assert r.status_code == 422 and r.json()["field"] == "detector" and "without a door" in r.json()["detail"]
    r = client.post(url, json={"capture_id": capture["id"]})  # the capture is in the path
    assert r.status_code == 422
    r = client.post(url, json={"method": "guess"})
    assert r.status_code == 422
    r = client.post("/api/captures/999/detect", json={})
    assert r.status_code == 404 and r.json()["field"] == "capture_id"
    assert client.get("/api/detections").json() == []  # nothing stored for a refused request


def test_apply_refuses_a_door_less_detection_unless_the_door_is_named(recorded_events, client, capture, sim_sample):
    det = client.post(f"/api/captures/{capture['id']}/detect", json={}).json()
    assert det["found"], det["reason"]
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    url = f"/api/detections/{det['id']}/apply"
    r = client.post(url, json={"target": "handle"}, headers={"If-Match": '"1"'})
    assert r.status_code == 422 and r.json()["field"] == "door_id"
    assert "without a door" in r.json()["detail"]
    assert client.get(f"/api/doors/{door['id']}").json()["version"] == 1  # nothing written
    assert client.post(url, json={"door_id": 999, "version": 1}).status_code == 404
    assert client.post(url, json={"door_id": door["id"]}).status_code == 428  # the named door's version is needed
    assert client.post(url, json={"door_id": door["id"], "version": 7}).status_code == 409

    r = client.post(url, json={"target": "handle", "door_id": door["id"]}, headers={"If-Match": '"1"'})
    assert r.status_code == 200, r.text
    applied = r.json()
    assert applied["version"] == 2 and r.headers["etag"] == '"2"'
    face = sim_sample.truth.face  # the face whose normal points toward the estimate's n_W: the one seen
    np.testing.assert_allclose(applied["X_WH"][face], det["estimate"]["X_WH"], atol=1e-9)
    np.testing.assert_allclose(applied["spec"]["X_WD"], door["spec"]["X_WD"])  # target=handle leaves X_WD
    other_face = next(f for f in door["X_WH"] if f != face)
    np.testing.assert_allclose(applied["X_WH"][other_face], door["X_WH"][other_face])
    record = client.get(f"/api/detections/{det['id']}").json()
    assert record["door_id"] is None and record["face"] is None  # still a detection made without a door
    assert record["applied_door_id"] == door["id"] and record["applied_door_version"] == 2
    assert record["applied_at"] is not None
    assert any(k == "door.changed" and p["door_id"] == door["id"] for k, p in recorded_events)
    again = client.post(url, json={"door_id": door["id"]}, headers={"If-Match": '"2"'})
    assert again.status_code == 409 and again.json()["field"] == "detection_id"


def test_apply_of_a_door_detection_names_only_its_door(client, capture, sim_sample):
    spec = door_spec_to_dict(sim_sample.prior)
    door = client.post("/api/doors", json={"spec": spec}).json()
    other = client.post("/api/doors", json={"spec": {**spec, "name": "other"}}).json()
    det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": capture["id"]}).json()
    url = f"/api/detections/{det['id']}/apply"
    r = client.post(url, json={"door_id": other["id"]}, headers={"If-Match": '"1"'})
    assert r.status_code == 422 and r.json()["field"] == "door_id" and f"door {door['id']}" in r.json()["detail"]
    r = client.post(url, json={"door_id": door["id"]}, headers={"If-Match": '"1"'})
    assert r.status_code == 200, r.text
    record = client.get(f"/api/detections/{det['id']}").json()
    assert record["applied_door_id"] == door["id"] and record["applied_door_version"] == 2


def test_door_less_not_found_detection_is_stored_and_not_applied(client, sim_sample):
    # an empty scene for the detector: a flat wall in front of the camera, no handle
    from api_helpers import npz_bytes, synthetic_capture_arrays

    cap = client.post("/api/captures", files={"file": ("wall.npz", npz_bytes(**synthetic_capture_arrays(
        seed=4, width=160, height=120)))}).json()
    r = client.post(f"/api/captures/{cap['id']}/detect", json={})
    assert r.status_code == 201, r.text
    det = r.json()
    assert not det["found"] and det["reason"] and det["estimate"]["p_WH"] is None
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    r = client.post(f"/api/detections/{det['id']}/apply", json={"door_id": door["id"], "version": 1})
    assert r.status_code == 422 and r.json()["field"] == "detection_id" and "found no handle" in r.json()["detail"]


def test_door_less_detection_recording_has_no_door_or_prior(client, capture):
    det = client.post(f"/api/captures/{capture['id']}/detect", json={}).json()
    r = client.get(f"/api/detections/{det['id']}/recording.mcap")
    assert r.status_code == 200, r.text
    topics = {t["topic"] for t in recording_topics(r.content)}
    assert "/handle/estimate" in topics and "/camera/color/image_raw" in topics
    assert "/handle/prior" not in topics and "/door/spec" not in topics
    logs = [m.message for _, _, _, m in iter_decoded(r.content, ["/log"])]
    assert any(f"detection {det['id']} without a door" in text for text in logs), logs


@pytest.mark.parametrize("damage", ["truncated", "deleted"])
def test_detect_on_a_stored_capture_damaged_on_disk_says_so(client, capture, damage):
    """The stored bundle changed after upload (a disk fault, a hand in the data dir): a 500 naming the
    capture's blob and the job that finds the others, not a bare traceback; nothing is stored."""
    services = client.app.state.services
    path = services.blobs.path_for(capture["sha256"], "npz")
    if damage == "deleted":
        path.unlink()
    else:
        path.write_bytes(path.read_bytes()[:1000])
    services.captures._items.clear()  # as after a restart: nothing decoded in memory
    before = client.get("/api/detections").json()
    r = client.post(f"/api/captures/{capture['id']}/detect", json={})
    assert r.status_code == 500
    assert capture["sha256"][:12] in r.json()["detail"] and "verify-blobs" in r.json()["detail"]
    assert client.get("/api/detections").json() == before
