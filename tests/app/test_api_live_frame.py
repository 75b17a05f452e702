"""A streaming robot's latest frame: as the console's live view reads it (GET /api/robots/{id}/latest and
depth.png) and kept as a capture (POST /api/robots/{id}/captures)."""

from __future__ import annotations

import io

import cv2
import numpy as np

from api_helpers import npz_bytes
from pipeline.io.capture import load_capture
from pipeline.io.door_spec import door_spec_to_dict


def test_latest_frame_is_served_and_kept_as_a_capture(client, sim_sample):
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    robot = client.post("/api/robots", json={"name": "live", "target_door_id": door["id"]}).json()
    rid = robot["id"]
    assert client.get(f"/api/robots/{rid}/latest").status_code == 404
    assert client.post(f"/api/robots/{rid}/captures", json={}).json()["field"] == "robot_id"
    c = sim_sample.capture
    with client.websocket_connect(f"/api/robots/{rid}/stream") as ws:
        ws.send_bytes(npz_bytes(color=c.color[0], depth=c.depth[0], K=c.K, depth_scale=np.float64(c.depth_scale),
                                X_WC=c.X_WC[0], timestamp=c.timestamp[:1]))
        result = ws.receive_json()
    latest = client.get(f"/api/robots/{rid}/latest").json()
    assert latest["seq"] == result["seq"] and latest["door_id"] == door["id"]
    assert latest["image_size"] == [c.width, c.height]
    np.testing.assert_allclose(latest["X_WC"], c.X_WC[0])
    est = latest["estimate"]
    assert est["found"] and len(est["cluster_uv"]) > 0 and est["p_WH"] == result["estimate"]["p_WH"]
    assert latest["prior_X_WH"] is not None and latest["distance_m"] == result["distance_m"]
    png = client.get(f"/api/robots/{rid}/depth.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    depth_rgb = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
    assert depth_rgb.shape == (c.height, c.width, 3) and len(np.unique(depth_rgb.reshape(-1, 3), axis=0)) > 16
    kept = client.post(f"/api/robots/{rid}/captures", json={"name": "at the door"})
    assert kept.status_code == 201, kept.text
    cap = kept.json()
    assert cap["source"] == "live" and cap["robot_id"] == rid and cap["name"] == "at the door" and cap["n_frames"] == 1
    stored = load_capture(io.BytesIO(client.get(f"/api/captures/{cap['id']}/download").content).getvalue())
    np.testing.assert_array_equal(stored.color[0], c.color[0])
    np.testing.assert_array_equal(stored.depth[0], c.depth[0])
    np.testing.assert_allclose(stored.X_WC[0], c.X_WC[0])
    assert client.post(f"/api/robots/{rid}/captures", json={"name": 5}).status_code == 422
    assert client.post("/api/robots/999999/captures", json={}).status_code == 404
