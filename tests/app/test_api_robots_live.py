"""Robots, the live stream socket (detection per frame, replanning rule, state), viewers, auth and CORS."""

from __future__ import annotations

import base64
import json
import time

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from api_helpers import npz_bytes
from pipeline.geometry.se3 import needs_replan
from pipeline.io.door_spec import door_spec_to_dict


def _frame_bytes(sample, i: int) -> bytes:
    c = sample.capture
    return npz_bytes(color=c.color[i], depth=c.depth[i], K=c.K, depth_scale=np.float64(c.depth_scale),
                     X_WC=c.X_WC[i], timestamp=c.timestamp[i:i + 1])


def test_robot_crud_and_versions(client):
    r = client.post("/api/robots", json={"name": "r1", "a": [0.0] * 7})
    assert r.status_code == 201, r.text
    robot = r.json()
    assert robot["urdf"] == "default" and robot["camera_mount"]["X_PC"] == np.eye(4).tolist()
    M = np.eye(4)
    M[:2, 3] = [1.0, 2.0]
    ok = client.patch(f"/api/robots/{robot['id']}", json={"M": M.tolist()}, headers={"If-Match": '"1"'})
    assert ok.status_code == 200 and ok.json()["version"] == 2 and ok.json()["M"] == M.tolist()
    assert client.patch(f"/api/robots/{robot['id']}", json={"name": "x", "version": 1}).status_code == 409
    bad = client.patch(f"/api/robots/{robot['id']}", json={"M": (2 * M).tolist(), "version": 2})
    assert bad.status_code == 422 and bad.json()["field"] == "M"
    assert client.post("/api/robots", json={"name": "r2", "a": [0.0] * 6}).json()["field"] == "a"
    assert client.post("/api/robots", json={"name": "r2", "target_door_id": 5}).json()["field"] == "target_door_id"


def test_stream_detects_each_frame_and_applies_the_replanning_rule(client, sim_sample):
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    robot = client.post("/api/robots", json={"name": "live", "target_door_id": door["id"]}).json()
    xi = client.app.state.settings.replan_xi_m
    with client.websocket_connect("/api/live?kinds=robot.state,live.frame") as viewer:
        hello = json.loads(viewer.receive_text())
        assert hello["kind"] == "hello"
        with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
            results = []
            for i in range(2):
                ws.send_bytes(_frame_bytes(sample=sim_sample, i=i))
                results.append(ws.receive_json())
            # the same frame as JSON + base64
            ws.send_text(json.dumps({"type": "frame", "npz_b64": base64.b64encode(_frame_bytes(sim_sample, 0)).decode()}))
            results.append(ws.receive_json())
            ws.send_bytes(b"not an npz")
            error = ws.receive_json()
            ws.send_bytes(npz_bytes(color=np.zeros((4, 4, 3), np.uint8), depth=np.zeros((4, 4), np.uint16), K=np.eye(3)))
            empty = ws.receive_json()
        seen = {json.loads(viewer.receive_text())["kind"] for _ in range(4)}
    assert error["type"] == "error" and error["field"] == "capture"
    assert empty["type"] == "error" and empty["field"] == "depth"
    assert all(r["type"] == "result" and r["door_id"] == door["id"] for r in results)
    assert all(r["estimate"]["found"] for r in results), [r["estimate"]["reason"] for r in results]
    prior = np.asarray(door["X_WH"][sim_sample.truth.face])
    first = np.asarray(results[0]["estimate"]["X_WH"])
    # the rule, replayed: the first estimate is compared with the prior, later ones with the last replan
    assert results[0]["replan"] == needs_replan(prior, first, xi)
    reference = first if results[0]["replan"] else prior
    for r in results[1:]:
        X = np.asarray(r["estimate"]["X_WH"])
        assert r["replan"] == needs_replan(reference, X, xi)
        reference = X if r["replan"] else reference
    for _ in range(100):  # the server notices the closed socket a moment after the client
        state = client.get(f"/api/robots/{robot['id']}").json()
        if not state["state"]["connected"]:
            break
        time.sleep(0.05)
    assert state["state"]["frames"] == 3 and state["state"]["connected"] is False
    # no cluster pixels unless asked (?with_pixels), and never in the state (a row written every frame)
    last = state["state"]["last_estimate"]
    assert last["cluster_uv"] is None and last["X_WH"] == results[-1]["estimate"]["X_WH"]
    assert all(r["estimate"]["cluster_uv"] is None for r in results)
    with client.websocket_connect(f"/api/robots/{robot['id']}/stream?with_pixels=true") as ws:
        ws.send_bytes(_frame_bytes(sim_sample, 0))
        uv = np.asarray(ws.receive_json()["estimate"]["cluster_uv"])
    c = sim_sample.capture
    assert uv.ndim == 2 and len(uv) > 10 and (uv >= 0).all() and (uv[:, 0] < c.width).all() and (uv[:, 1] < c.height).all()
    assert state["state"]["replans"] == sum(r["replan"] for r in results)
    assert state["version"] == 1  # telemetry never bumps the editable version
    assert {"robot.state", "live.frame"} <= seen
    jpeg = client.get(f"/api/robots/{robot['id']}/frame.jpg")
    assert jpeg.status_code == 200 and jpeg.content[:2] == b"\xff\xd8"


def test_live_frames_run_on_their_pool_and_plans_run_niced(client, sim_sample, monkeypatch):
    """Frames are detected on the live pool's threads; a plan is built on a plan-pool thread niced
    plan_nice steps below the request that asked for it (operators never starve robots' frames)."""
    import os
    import threading

    from app.services import live as live_svc
    from app.services import planning as plan_svc

    seen: dict[str, tuple[str, int]] = {}

    def spy(name, fn):
        def wrapped(*args, **kwargs):
            seen[name] = (threading.current_thread().name, os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(live_svc, "run_detect", spy("detect", live_svc.run_detect))
    monkeypatch.setattr(plan_svc, "run_plan", spy("plan", plan_svc.run_plan))
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    robot = client.post("/api/robots", json={"name": "pools", "target_door_id": door["id"]}).json()
    with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
        ws.send_bytes(_frame_bytes(sim_sample, 0))
        assert ws.receive_json()["type"] == "result"
    plan = client.post(f"/api/doors/{door['id']}/plans", json={"face": sim_sample.truth.face,
                                                               "base_start_xytheta": [0.0, 0.0, 0.0]})
    assert plan.status_code == 201, plan.text
    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    nice = client.app.state.settings.plan_nice
    assert seen["detect"][0].startswith("doorkit-live") and seen["detect"][1] == base
    assert seen["plan"][0].startswith("doorkit-plan") and seen["plan"][1] == min(19, base + nice)


def test_stream_unknown_robot_is_refused(client):
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect("/api/robots/99/stream") as ws:
            ws.receive_text()
    assert exc.value.code == 1008


def test_token_guards_writes_and_streams_not_reads(make_client):
    client = make_client(api_token="s3cret")
    assert client.get("/api/health").json()["auth_required"] is True
    assert client.get("/api/doors").status_code == 200
    r = client.post("/api/robots", json={"name": "r"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert client.post("/api/robots", json={"name": "r"}, headers={"Authorization": "Bearer wrong"}).status_code == 403
    ok = client.post("/api/robots", json={"name": "r"}, headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 201
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect(f"/api/robots/{ok.json()['id']}/stream") as ws:
            ws.receive_text()
    assert exc.value.code == 1008
    with client.websocket_connect(f"/api/robots/{ok.json()['id']}/stream",
                                  headers={"Authorization": "Bearer s3cret"}) as ws:
        ws.send_text(json.dumps({"type": "hello", "door_id": None}))
        assert ws.receive_json()["type"] == "hello"
    # a token in the URL is refused, right or not (URLs end up in access logs), saying where it goes
    for query in ("?token=s3cret", "?token=wrong&door_id=1"):
        with pytest.raises(WebSocketDisconnect) as exc:
            with client.websocket_connect(f"/api/robots/{ok.json()['id']}/stream{query}",
                                          headers={"Authorization": "Bearer s3cret"}) as ws:
                ws.receive_text()
        assert exc.value.code == 1008 and "Authorization: Bearer" in exc.value.reason


def test_cors_only_for_configured_origins(make_client):
    client = make_client(cors_origins=["http://console.example"])
    pre = {"Access-Control-Request-Method": "POST"}
    good = client.options("/api/doors", headers={"Origin": "http://console.example", **pre})
    assert good.headers.get("access-control-allow-origin") == "http://console.example"
    evil = client.options("/api/doors", headers={"Origin": "http://evil.example", **pre})
    assert "access-control-allow-origin" not in evil.headers
    plain = client.get("/api/doors", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in plain.headers
