"""Trials: POST /api/plans/{id}/trials runs the plan in physics as a job, streams robot state messages while it
runs, stores the outcome and the record (record.npz/json, recording.mcap); bad input is a 4xx with a reason;
a robot's own state messages over its stream socket reach the viewers as robot.state."""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone

import numpy as np
import pytest

from api_helpers import OFFICE, office_map_files, wait_until_done  # this folder
from app.services import events
from pipeline.recording.reader import iter_decoded, recording_topics

# office-n1 from the corridor, its -y face (a push lever): the planner's own test start; the seed draws a
# door and robot errors the executor opens it with (seed 0 of this plan stalls: a stiff latch draw)
START = [1.975, 4.5, 1.5708]
SEED = 1


@pytest.fixture
def office_plan(client):
    m = client.post("/api/maps", files={**office_map_files(), "walls": ("walls.json",
                                                                       (OFFICE / "walls.json").read_bytes())})
    assert m.status_code == 201, m.text
    spec = json.loads((OFFICE / "doors" / "office-n1.json").read_text())
    door = client.post("/api/doors", json={"map_id": m.json()["id"], "spec": spec}).json()
    plan = client.post(f"/api/doors/{door['id']}/plans", json={"face": "-y", "base_start_xytheta": START}).json()
    assert plan["status"] == "ok", plan["reason"]
    return door, plan


@pytest.fixture
def telemetry():
    seen: list[dict] = []
    unsubscribe = events.subscribe(lambda kind, p: seen.append(p) if kind == "robot.state" else None)
    yield seen
    unsubscribe()


def _wait(client, trial_id: int, timeout_s: float = 240.0) -> dict:
    return wait_until_done(client, f"/api/trials/{trial_id}", timeout_s)


def test_a_trial_runs_to_an_outcome_streams_and_stores_its_record(client, office_plan, telemetry):
    door, plan = office_plan
    r = client.post(f"/api/plans/{plan['id']}/trials", json={"mode": "prior", "seed": SEED})
    assert r.status_code == 202, r.text
    queued = r.json()
    assert r.headers["location"] == f"/api/trials/{queued['id']}"
    assert queued["status"] in ("queued", "running") and queued["plan_id"] == plan["id"]
    assert queued["face"] == "-y" and queued["door_version"] == door["version"]
    # while it runs, it answers with progress, and the record is not there yet
    assert client.get(f"/api/trials/{queued['id']}/record.npz").status_code in (200, 409)
    trial = _wait(client, queued["id"])
    assert trial["status"] == "finished", trial["message"]
    assert trial["success"] is True, trial["cause"]
    assert trial["progress"] == 1.0 and trial["has_record"]
    result = trial["result"]
    assert result["mode"] == "prior" and result["seed"] == SEED and result["handle_type"] == "lever"
    assert 0 < trial["time_to_open_s"] == result["time_to_open_s"]
    assert 0 < trial["peak_force_n"] == result["peak_force_n"] < 80.0  # under the executor's hand-force limit
    job = client.get(f"/api/jobs/{trial['job_id']}").json()
    assert job["kind"] == "trial" and job["status"] == "succeeded" and "opened in" in job["message"]
    assert [t["id"] for t in client.get("/api/trials", params={"plan_id": plan["id"]}).json()] == [trial["id"]]

    # the stored record is what run_trial recorded: load_record reads the two files back
    from pipeline.execution.record import load_record

    folder = client.app.state.settings.data_dir / "downloaded"
    folder.mkdir()
    (folder / "trial.npz").write_bytes(client.get(f"/api/trials/{trial['id']}/record.npz").content)
    (folder / "trial.json").write_bytes(client.get(f"/api/trials/{trial['id']}/record.json").content)
    record = load_record(folder)
    assert record.meta["result"]["time_to_open_s"] == trial["time_to_open_s"]
    assert record.meta["face"] == "-y" and len(record.meta["door"]["handles"]) == 2  # both faces kept (86e64a9)
    assert np.rad2deg(record.arrays["leaf_angle_rad"].max()) >= result["success_angle_deg"]
    np.testing.assert_allclose(record.arrays["base_xytheta"][0], START, atol=0.01)  # it starts at the plan's start

    # telemetry: robot state messages of this trial, at <= ~15 per wall second, ending where the record ends
    samples = [p for p in telemetry if p.get("trial_id") == trial["id"]]
    assert len(samples) >= 20 and all(p["simulated"] and p["door"]["door_id"] == door["id"] for p in samples)
    wall_s = (datetime.fromisoformat(trial["finished_at"]) - datetime.fromisoformat(trial["started_at"])).total_seconds()
    phases = len({p["phase"] for p in samples})
    assert len(samples) <= 16 * wall_s + 2 * phases + 5
    assert samples[-1]["timestamp"] == pytest.approx(record.arrays["t_s"][-1])
    assert samples[-1]["door"]["leaf_angle_rad"] == pytest.approx(record.arrays["leaf_angle_rad"][-1])
    M_last = np.asarray(samples[-1]["M"])
    np.testing.assert_allclose(M_last[:2, 3], record.arrays["base_xytheta"][-1][:2], atol=1e-9)
    assert [s for s in samples if s["phase"] == "swing"], "the swing was streamed"
    # a simulation never moves a real robot's stored pose (the plan has no robot here; nothing was written)
    assert client.get("/api/robots").json() == []

    # the MCAP recording: one sample per record step on /joint_states and /door/state, stamped from creation
    mcap = client.get(f"/api/trials/{trial['id']}/recording.mcap")
    assert mcap.status_code == 200 and mcap.content[:8] == b"\x89MCAP0\r\n"
    topics = {t["topic"]: t["count"] for t in recording_topics(mcap.content)}
    assert topics["/joint_states"] == len(record) and topics["/door/state"] == len(record)
    assert topics["/wrench"] == len(record)
    created = datetime.fromisoformat(trial["created_at"])
    created = created if created.tzinfo else created.replace(tzinfo=timezone.utc)
    states = [(t, m) for _, _, t, m in iter_decoded(mcap.content, ["/door/state"])]
    assert states[-1][0] == round(created.timestamp() * 1e9) + round(record.arrays["t_s"][-1] * 1e9)
    assert states[-1][1]["leaf_angle_rad"] == pytest.approx(record.arrays["leaf_angle_rad"][-1])
    logs = [m.message for _, _, _, m in iter_decoded(mcap.content, ["/log"])]
    assert any(m.startswith("opened in") for m in logs) and any("trial phase swing" in m for m in logs)

    # replay: every 3D view is told to play it back
    replays = []
    unsubscribe = events.subscribe(lambda kind, p: replays.append(p) if kind == "trial.replay" else None)
    try:
        assert client.post(f"/api/trials/{trial['id']}/replay").status_code == 202
    finally:
        unsubscribe()
    assert replays == [{"trial_id": trial["id"]}]
    # a finished trial cannot be cancelled; the record survives a restart's orphan sweep
    assert client.post(f"/api/trials/{trial['id']}/cancel").status_code == 409
    from app.services.storage import sweep_orphans

    assert sweep_orphans(client.app.state.blobs, client.app.state.session_factory)["removed_orphans"] == 0
    assert client.get(f"/api/trials/{trial['id']}/record.npz").status_code == 200
    # a prior-mode trial does not look: no frames, and asking for one is a 404 saying so
    assert client.get(f"/api/trials/{trial['id']}/frames").json() == []
    r = client.get(f"/api/trials/{trial['id']}/frames/0/image.jpg")
    assert r.status_code == 404 and "prior-mode trial does not look" in r.json()["detail"]


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the blob path is backend-independent
def test_a_perception_trial_keeps_the_frames_the_robot_saw(client, office_plan):
    import cv2

    _, plan = office_plan
    r = client.post(f"/api/plans/{plan['id']}/trials", json={"mode": "perception", "seed": SEED, "detector": "prior"})
    assert r.status_code == 202, r.text
    trial_id = r.json()["id"]
    assert client.get(f"/api/trials/{trial_id}/frames").status_code in (200, 409)  # 409 until it is recorded
    trial = _wait(client, trial_id)
    assert trial["status"] == "finished" and trial["has_record"], trial["message"]
    frames = client.get(f"/api/trials/{trial_id}/frames").json()
    assert frames and frames[0]["stage"] == "look" and {f["stage"] for f in frames} <= {"look", "refine"}
    assert [f["index"] for f in frames] == list(range(len(frames)))
    assert frames[0]["error_mm"] == pytest.approx(trial["result"]["estimate_error_mm"])
    for f in frames:
        image = client.get(f["image_url"])
        assert image.status_code == 200 and image.headers["content-type"] == "image/jpeg"
        assert len(image.content) == f["jpeg_bytes"] < 20_000
        rgb = cv2.imdecode(np.frombuffer(image.content, np.uint8), cv2.IMREAD_COLOR)
        assert rgb.shape == (f["height"], f["width"], 3) == (180, 320, 3)
        assert f["found"] and f["box_source"] == "prior"
        x0, y0, x1, y1 = f["box_xyxy"]
        assert 0 <= x0 < x1 <= f["width"] and 0 <= y0 < y1 <= f["height"]
        u, v = f["uv_true"]  # the true handle is in the box the robot looked in
        assert x0 <= u <= x1 and y0 <= v <= y1
        assert np.asarray(f["K"]).shape == (3, 3) and np.asarray(f["X_WC"]).shape == (4, 4)
        # the image is the door seen from the camera: not one flat colour
        assert rgb.reshape(-1, 3).std(axis=0).max() > 10
    # the record downloaded holds them too (load_record reads them back)
    from pipeline.execution.record import load_record

    folder = client.app.state.settings.data_dir / "frames-record"
    folder.mkdir()
    (folder / "trial.npz").write_bytes(client.get(f"/api/trials/{trial_id}/record.npz").content)
    (folder / "trial.json").write_bytes(client.get(f"/api/trials/{trial_id}/record.json").content)
    assert [len(f.jpeg) for f in load_record(folder).frames] == [f["jpeg_bytes"] for f in frames]
    # and its MCAP: each look's image as kept, with that image's calibration, at the capture's time
    mcap = client.get(f"/api/trials/{trial_id}/recording.mcap").content
    images = [m for _, _, _, m in iter_decoded(mcap, ["/camera/color/image_raw/compressed"])]
    assert [bytes(m.data) for m in images] == [client.get(f["image_url"]).content for f in frames]
    infos = [m for _, _, _, m in iter_decoded(mcap, ["/camera/color/camera_info"])]
    assert [(m.width, m.height) for m in infos] == [(320, 180)] * len(frames)
    np.testing.assert_allclose(np.asarray(infos[0].K).reshape(3, 3), frames[0]["K"])
    # no such frame, no such trial: a 404 naming which
    r = client.get(f"/api/trials/{trial_id}/frames/{len(frames)}/image.jpg")
    assert r.status_code == 404 and r.json()["field"] == "index" and f"0..{len(frames) - 1}" in r.json()["detail"]
    for path in ("/api/trials/99999/frames", "/api/trials/99999/frames/0/image.jpg"):
        r = client.get(path)
        assert r.status_code == 404 and r.json()["field"] == "trial_id"
    assert client.get(f"/api/trials/{trial_id}/frames/-1/image.jpg").status_code == 422


def test_bad_trial_requests_are_4xx_with_a_reason(client, office_plan):
    door, plan = office_plan
    cases = [
        (f"/api/plans/{plan['id']}/trials", {"mode": "blind"}, 422, "mode"),
        (f"/api/plans/{plan['id']}/trials", {"seed": -1}, 422, "seed"),
        (f"/api/plans/{plan['id']}/trials", {"detector": "yolo"}, 422, "detector"),
        (f"/api/plans/{plan['id']}/trials", {"speed": 2}, 422, "speed"),
        ("/api/plans/99999/trials", {}, 404, "plan_id"),
    ]
    for path, body, status, field in cases:
        r = client.post(path, json=body)
        assert r.status_code == status, (body, r.text)
        assert field in r.json()["detail"] or r.json()["field"] == field, r.json()
    refused = client.post(f"/api/doors/{door['id']}/plans", json={"face": "-y", "base_start_xytheta": [1.0, 6.0, 0.0]})
    assert refused.json()["status"] == "refused"
    r = client.post(f"/api/plans/{refused.json()['id']}/trials", json={})
    assert r.status_code == 422 and "refused" in r.json()["detail"] and r.json()["field"] == "plan_id"
    # the door changed since the plan was built: the plan no longer describes it
    current = client.get(f"/api/doors/{door['id']}").json()
    spec = dict(current["spec"], height=2.05)
    assert client.patch(f"/api/doors/{door['id']}", json={"spec": spec}, headers={"If-Match": str(current["version"])}).status_code == 200
    r = client.post(f"/api/plans/{plan['id']}/trials", json={})
    assert r.status_code == 409 and "build a new plan" in r.json()["detail"]
    # a door without a map: the simulation has no walls or localisation map to take
    lone = client.post("/api/doors", json={"spec": current["spec"]}).json()
    lone_plan = client.post(f"/api/doors/{lone['id']}/plans", json={"face": "-y", "base_start_xytheta": START}).json()
    if lone_plan["status"] == "ok":
        r = client.post(f"/api/plans/{lone_plan['id']}/trials", json={})
        assert r.status_code == 422 and "no usable map" in r.json()["detail"]
    for path in ("/api/trials/99999", "/api/trials/99999/record.npz", "/api/trials/99999/recording.mcap"):
        assert client.get(path).status_code == 404
    assert client.post("/api/trials/99999/replay").status_code == 404
    assert client.get("/api/trials").json() == []


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the job runner is backend-independent; one run is enough
def test_a_cancelled_trial_stops_and_says_so(client, office_plan):
    _, plan = office_plan
    trial = client.post(f"/api/plans/{plan['id']}/trials", json={"mode": "oracle", "realtime": True}).json()
    deadline = time.monotonic() + 60
    while client.get(f"/api/trials/{trial['id']}").json()["status"] == "queued" and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.post(f"/api/trials/{trial['id']}/cancel").status_code == 200
    done = _wait(client, trial["id"], timeout_s=60)
    assert done["status"] == "cancelled" and done["has_record"] is False and done["success"] is None
    r = client.post(f"/api/trials/{trial['id']}/replay")
    assert r.status_code == 409 and "no record" in r.json()["detail"]
    assert client.get(f"/api/jobs/{done['job_id']}").json()["status"] == "cancelled"


def test_a_robots_state_messages_reach_the_viewers(client, telemetry):
    from app.robot_client import state_message

    robot = client.post("/api/robots", json={"name": "r"}).json()
    X_WM = np.eye(4)
    X_WM[:2, 3] = [2.0, 4.5]
    message = state_message(timestamp_s=1.5, X_WM=X_WM, a=np.full(7, 0.1), phase="swing",
                            wrench=np.arange(6.0), gripper_width_m=0.03,
                            door={"door_id": 7, "face": "-y", "leaf_angle_rad": 0.4, "handle_position": 0.2})
    with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
        ws.send_text(json.dumps(message))
        ws.send_text(json.dumps(dict(message, a=[0.1] * 6)))
        error = json.loads(ws.receive_text())
        assert error["type"] == "error" and error["field"] == "a" and "(7,)" in error["detail"]
        ws.send_text(json.dumps(dict(message, door={"door_id": 7, "angle": 1.0})))
        assert json.loads(ws.receive_text())["field"] == "door.angle"
        ws.send_text(json.dumps(dict(message, speed=1)))
        assert json.loads(ws.receive_text())["field"] == "speed"
    states = [p for p in telemetry if p.get("robot_id") == robot["id"] and p.get("phase") == "swing"]
    assert states and states[0]["door"] == message["door"] and states[0]["wrench"] == list(np.arange(6.0))
    assert "trial_id" not in states[0]
    stored = client.get(f"/api/robots/{robot['id']}").json()
    np.testing.assert_allclose(stored["M"], X_WM)  # a real robot's state is its state
    assert stored["state"]["state_messages"] == 1
