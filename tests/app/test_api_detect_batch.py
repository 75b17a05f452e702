"""The detect-batch job: detections on stored captures equal to the single endpoints', its params checked at
submission (4xx naming the field), a job queued again after its worker died resuming without redoing or
duplicating a capture, and the same stored numbers on a local Ray as on the service's threads."""

from __future__ import annotations

import pytest

from api_helpers import office_map_files, wait_until_done
from app.db.models import DetectionRow, DoorRow, JobRow
from app.schemas import CaptureDetectionCreate
from app.services.detect_batch import BatchCounts, check_batch_params
from app.services.detection import resolve_request

# what may differ between two detections of the same capture with the same options
VOLATILE = ("id", "created_at")


@pytest.fixture(scope="module")
def door_sample():
    """One simulated door seen in three frames (320x180): three single-frame captures of the same door."""
    from pipeline.sim import SimConfig, simulate

    return simulate(5, SimConfig(image_width=320, image_height=180), n_frames=3)


def _capture_npz(sample, i: int) -> bytes:
    from pipeline.io.capture import capture_to_bytes

    return capture_to_bytes(sample.capture.frame(i), compressed=False)


@pytest.fixture
def door_and_captures(client, door_sample):
    from pipeline.io.door_spec import door_spec_to_dict

    door = client.post("/api/doors", json={"spec": door_spec_to_dict(door_sample.prior)})
    assert door.status_code == 201, door.text
    caps = []
    for i in range(3):
        r = client.post("/api/captures", files={"file": (f"f{i}.npz", _capture_npz(door_sample, i))})
        assert r.status_code == 201, r.text
        caps.append(r.json())
    return door.json(), caps


def comparable(det: dict) -> dict:
    """A detection without what differs between two runs: its id, time, the estimate's timings and the
    job that made it."""
    out = {k: v for k, v in det.items() if k not in VOLATILE}
    out["estimate"] = {k: v for k, v in det["estimate"].items() if k != "timing_ms"}
    out["config"] = {k: v for k, v in det["config"].items() if k != "job_id"}
    return out


def run_job(client, params: dict, timeout_s: float = 120.0) -> dict:
    r = client.post("/api/jobs", json={"kind": "detect-batch", "params": params})
    assert r.status_code == 202, r.text
    return wait_until_done(client, f"/api/jobs/{r.json()['id']}", timeout_s)


def job_detections(client, job_id: int) -> list[dict]:
    return client.get("/api/detections", params={"job_id": job_id}).json()



def _running_job(services, capture_ids, door):
    """A detect-batch job over ``capture_ids`` with ``door``, claimed by this worker as running: (params, id)."""
    with services.session_factory() as s:
        params = check_batch_params(s, services.settings, {"capture_ids": capture_ids, "door_id": door["id"]})
        row = JobRow(kind="detect-batch", params=params, status="running", worker_id=services.registry.id,
                     attempts=1, progress=0.0, message="")
        s.add(row)
        s.commit()
        return params, row.id

def test_a_batch_stores_what_the_single_endpoint_stores_for_each_capture(client, door_and_captures, recorded_events):
    door, caps = door_and_captures
    ids = [c["id"] for c in caps]
    single = {}
    for cid in ids:
        r = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cid})
        assert r.status_code == 201, r.text
        single[cid] = r.json()
    assert all(d["found"] for d in single.values()), [d["reason"] for d in single.values()]
    recorded_events.clear()

    job = run_job(client, {"capture_ids": ids, "door_id": door["id"]})
    assert job["status"] == "succeeded", job["message"]
    assert job["progress"] == 1.0 and job["params"]["capture_ids"] == ids
    assert job["result"]["stored"] == 3 and job["result"]["found"] == 3 and job["result"]["resumed"] == 0
    assert job["result"]["backend"] == "local" and job["result"]["n_errors"] == 0
    batch = {d["capture_id"]: d for d in job_detections(client, job["id"])}
    assert sorted(batch) == ids
    for cid in ids:
        assert batch[cid]["config"]["job_id"] == job["id"]
        assert batch[cid]["id"] != single[cid]["id"]
        assert comparable(batch[cid]) == comparable(single[cid])
    # the three frames differ, and so do their estimates: the comparison above is per capture
    assert len({tuple(single[c]["estimate"]["p_WH"]) for c in ids}) == 3
    created = [p for k, p in recorded_events if k == "detection.created"]
    assert sorted(p["detection_id"] for p in created) == sorted(d["id"] for d in batch.values())
    assert all(p["cluster_points_W"] is not None and len(p["cluster_points_W"]) > 0 for p in created)
    # the single endpoints' detections are not the job's
    assert len(client.get("/api/detections").json()) == 6

    # without a door (no map): the learned detector by default, with the options the endpoint takes
    options = {"method": "paper", "frame_index": 0}
    nomap = run_job(client, {"capture_ids": ids[:2], **options})
    assert nomap["status"] == "succeeded", nomap["message"]
    by_capture = {d["capture_id"]: d for d in job_detections(client, nomap["id"])}
    assert sorted(by_capture) == ids[:2]
    for cid in ids[:2]:
        r = client.post(f"/api/captures/{cid}/detect", json=options)
        assert r.status_code == 201, r.text
        assert by_capture[cid]["door_id"] is None and by_capture[cid]["config"]["detector"] == "torch"
        assert comparable(by_capture[cid]) == comparable(r.json())


def test_captures_selected_by_map_are_resolved_when_the_job_is_queued(client, door_sample):
    map_id = client.post("/api/maps", files=office_map_files()).json()["id"]
    on_map = [client.post("/api/captures", data={"map_id": map_id},
                          files={"file": (f"m{i}.npz", _capture_npz(door_sample, i))}).json()["id"] for i in (0, 1)]
    client.post("/api/captures", files={"file": ("off.npz", _capture_npz(door_sample, 2))})
    job = run_job(client, {"map_id": map_id, "detector": "torch"})
    assert job["params"] == {"map_id": map_id, "detector": "torch", "capture_ids": on_map}
    assert job["status"] == "succeeded", job["message"]
    assert sorted(d["capture_id"] for d in job_detections(client, job["id"])) == on_map


@pytest.mark.parametrize("params, status, field", [
    ({"capture_ids": [999]}, 404, "params.capture_ids"),
    ({"capture_ids": ["CAP", "CAP"]}, 422, "params.capture_ids"),
    ({"capture_ids": []}, 422, "params.capture_ids"),
    ({"capture_ids": [0]}, 422, "params.capture_ids.0"),
    ({}, 422, "params.capture_ids"),
    ({"capture_ids": ["CAP"], "door_id": 999}, 404, "params.door_id"),
    ({"capture_ids": ["CAP"], "bogus": 1}, 422, "params.bogus"),
    ({"capture_ids": ["CAP"], "detector": "yolo"}, 422, "params.detector"),
    ({"capture_ids": ["CAP"], "door_id": "DOOR"}, 202, None),  # the control: these are accepted
    ({"capture_ids": ["CAP"], "detector": "prior"}, 422, "params.detector"),  # no door: no prior box
    ({"capture_ids": ["CAP"], "door_id": "DOOR", "config": {"no_such": 1}}, 422, "params.config.no_such"),
    ({"capture_ids": ["CAP"], "door_id": "DOOR", "config": {"dbscan_eps_m": "x"}}, 422, "params.config.dbscan_eps_m"),
    ({"capture_ids": ["CAP"], "door_id": "DOOR", "frame_index": 1}, 422, "params.frame_index"),
    ({"map_id": 999}, 404, "params.map_id"),
    ({"robot_id": "ROBOT"}, 422, "params"),  # a robot with no captures: nothing to detect on
    ({"capture_ids": ["CAP"], "robot_id": "ROBOT"}, 422, "params.capture_ids"),  # not that robot's capture
])
def test_bad_params_are_refused_before_a_job_is_queued(client, door_and_captures, params, status, field):
    door, caps = door_and_captures
    robot = client.post("/api/robots", json={"name": "r1"})
    assert robot.status_code == 201, robot.text
    names = {"CAP": caps[0]["id"], "DOOR": door["id"], "ROBOT": robot.json()["id"]}

    def fill(value):
        if isinstance(value, list):
            return [fill(v) for v in value]
        return names.get(value, value) if isinstance(value, str) else value

    r = client.post("/api/jobs", json={"kind": "detect-batch", "params": {k: fill(v) for k, v in params.items()}})
    if status == 202:  # accepted: queued, then cancelled (its detection is not what this test is about)
        assert r.status_code == 202, r.text
        client.post(f"/api/jobs/{r.json()['id']}/cancel")
        return
    assert r.status_code == status, r.text
    assert r.json()["field"] == field and r.json()["detail"].startswith(field), r.json()
    assert client.get("/api/jobs").json() == []


def test_a_command_job_refuses_a_list_param(client):
    r = client.post("/api/jobs", json={"kind": "bench-plan", "params": {"n": [1, 2]}})
    assert r.status_code == 422 and r.json()["field"] == "params.n"


def _requeue_as_if_its_worker_died(client, job_id: int) -> None:
    """What a worker killed mid-job leaves: the job running under a worker id nobody holds. The runner's
    recovery (every POLL_S) queues it again and a slot claims it."""
    with client.app.state.services.session_factory() as s:
        row = s.get(JobRow, job_id)
        row.status, row.worker_id = "running", 2**31 - 1
        s.commit()
    client.app.state.services.jobs.wake()


def test_a_job_run_again_after_its_worker_died_resumes_and_counts_each_capture_once(client, door_and_captures,
                                                                                      recorded_events, monkeypatch):
    import pipeline.perception.capture_detect as capture_detect
    detected: list[int] = []  # the captures detected on, in every run (the runner's threads among them)
    run_capture_task = capture_detect.run_capture_task
    monkeypatch.setattr(capture_detect, "run_capture_task",
                        lambda task, detector: detected.append(task.capture_id) or run_capture_task(task, detector))
    door, caps = door_and_captures
    ids = [c["id"] for c in caps]
    services = client.app.state.services
    # The first run: claimed by this worker, it gets through one capture and stops (its worker "dies").
    params, job_id = _running_job(services, ids, door)
    stored_so_far = lambda: len(job_detections(client, job_id))  # noqa: E731
    status, _, result = services.detect_batch(job_id, params, lambda f: None, cancelled=lambda: stored_so_far() >= 1)
    assert status == "cancelled" and result["stored"] == 1 and result["detected_now"] == 1
    first = job_detections(client, job_id)
    assert len(first) == 1 and client.get(f"/api/jobs/{job_id}").json()["progress"] == pytest.approx(1 / 3)

    _requeue_as_if_its_worker_died(client, job_id)
    job = wait_until_done(client, f"/api/jobs/{job_id}", 60)
    assert job["status"] == "succeeded", job["message"]
    assert job["result"]["resumed"] == 1 and job["result"]["detected_now"] == 2 and job["result"]["stored"] == 3
    after = job_detections(client, job_id)
    assert sorted(d["capture_id"] for d in after) == ids  # each capture once
    assert after[0] == first[0]  # the first run's detection kept, not redone
    assert detected == ids  # capture 1 by the first run, the other two by the second
    with services.session_factory() as s:
        assert s.get(JobRow, job_id).attempts == 2

    # Run again after it finished, deleting nothing: nothing detected, nothing added, same counts.
    recorded_events.clear()
    _requeue_as_if_its_worker_died(client, job_id)
    again = wait_until_done(client, f"/api/jobs/{job_id}", 60)
    assert again["status"] == "succeeded", again["message"]
    assert again["result"]["resumed"] == 3 and again["result"]["detected_now"] == 0 and again["result"]["stored"] == 3
    assert job_detections(client, job_id) == after
    assert detected == ids  # nothing detected again
    assert not [k for k, _ in recorded_events if k == "detection.created"]

    # Two runs of the job at once (a worker taken for dead that was not): a capture another run stored while
    # this one was detecting it is not stored again.
    with services.session_factory() as s:
        request = resolve_request(services.settings, CaptureDetectionCreate(), s.get(DoorRow, door["id"]))
    data = services.blobs.read(caps[0]["sha256"], "npz")
    task = capture_detect.CaptureTask(ids[0], data, request.door, request.detector_name, request.config)
    result = run_capture_task(task, None)
    assert result.detection is not None, result.error
    counts = BatchCounts(3)
    services.detect_batch._store(job_id, request, result, counts)
    assert counts.detected == 0 and counts.resumed == 1
    with services.session_factory() as s:
        assert s.query(DetectionRow).filter(DetectionRow.capture_id == ids[0]).count() == 1


def test_ray_local_stores_the_same_numbers_as_the_service_threads(tmp_path, door_sample):
    """DOORKIT_RAY_ADDRESS=local: the service starts a Ray (2 CPUs) at its first batch and each capture is a
    Ray task; the stored detections equal those of two threads in the service (one SQLite service each)."""
    import ray
    from fastapi.testclient import TestClient

    from app.core.config import Settings
    from app.main import create_app
    from pipeline.io.door_spec import door_spec_to_dict

    assert not ray.is_initialized()
    stored = {}
    for address in (None, "local"):
        settings = Settings(data_dir=tmp_path / f"data-{address}", database_url=f"sqlite:///{tmp_path}/{address}.db",
                            viser_enabled=False, web_dir=tmp_path / "no-web", ray_address=address,
                            detect_batch_workers=2)
        with TestClient(create_app(settings)) as client:
            door = client.post("/api/doors", json={"spec": door_spec_to_dict(door_sample.prior)}).json()
            files = [{"file": (f"f{i}.npz", _capture_npz(door_sample, i))} for i in range(3)]
            ids = [client.post("/api/captures", files=f).json()["id"] for f in files]
            job = run_job(client, {"capture_ids": ids, "door_id": door["id"]}, timeout_s=240)
            assert job["status"] == "succeeded", job["message"]
            assert job["result"]["backend"] == ("ray" if address else "local")
            assert ray.is_initialized() == bool(address)  # the service joined (here: started) a Ray
            stored[address] = sorted((comparable(d) for d in job_detections(client, job["id"])),
                                     key=lambda d: d["capture_id"])
        assert not ray.is_initialized()  # the service's own Ray stops with it
    assert len(stored[None]) == 3 and all(d["found"] for d in stored[None])
    assert stored["local"] == stored[None]


def test_a_damaged_or_deleted_capture_is_reported_and_the_others_are_stored(client, door_and_captures):
    door, caps = door_and_captures
    ids = [c["id"] for c in caps]
    services = client.app.state.services
    # claimed now; what happens to its captures before it runs is below
    params, job_id = _running_job(services, ids, door)
    path = services.blobs.path_for(caps[1]["sha256"], "npz")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte on disk
    path.write_bytes(bytes(data))
    assert client.delete(f"/api/captures/{ids[2]}").status_code == 204
    status, message, result = services.detect_batch(job_id, params, lambda f: None, cancelled=lambda: False)
    assert status == "succeeded", message
    assert result["stored"] == 1 and result["missing"] == [ids[2]] and result["n_errors"] == 1
    assert result["errors"][str(ids[1])].startswith("capture: not a readable .npz file")
    assert [d["capture_id"] for d in job_detections(client, job_id)] == [ids[0]]
    assert client.get(f"/api/jobs/{job_id}").json()["progress"] == 1.0  # all three were dealt with
