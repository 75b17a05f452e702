"""The live Foxglove server: a WebSocket client (the foxglove.sdk.v1 protocol, as Foxglove speaks it)
subscribes to recording topics and receives the live robot frame, the estimate and the plan scrubber's robot."""

from __future__ import annotations

import base64
import json
import struct
import time

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

from api_helpers import npz_bytes
from pipeline.geometry.se3 import make_transform, quat_wxyz_to_rotation
from pipeline.io.door_spec import door_spec_to_dict


class FoxgloveClient:
    """Enough of the Foxglove WebSocket protocol to subscribe and decode: JSON ops as text frames, message
    data as binary frames (opcode 1, subscription id u32, log time u64, payload)."""

    def __init__(self, url: str):
        self.ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10, max_size=None)
        self.channels: dict[str, dict] = {}
        self.server_info = None
        self._subs: dict[int, dict] = {}
        self._decoders: dict[str, type] = {}
        self._backlog: list[tuple[str, int, bytes]] = []  # received, not asked for yet

    def _read(self, timeout: float):
        frame = self.ws.recv(timeout=timeout)
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                self.channels.update({ch["topic"]: ch for ch in op["channels"]})
            return None
        if frame[0] != 1:
            return None
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        return self._subs[sub_id]["topic"], log_time, bytes(frame[13:])

    def wait_for_topics(self, topics, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(topics) <= set(self.channels):
            self._read(max(0.01, deadline - time.monotonic()))

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self._subs) + 1
            self._subs[sub_id] = self.channels[topic]
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, topic: str, payload: bytes):
        ch = self.channels[topic]
        if ch["encoding"] == "json":
            return json.loads(payload)
        if topic not in self._decoders:
            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for f in files.file:
                pool.Add(f)
            self._decoders[topic] = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return self._decoders[topic].FromString(payload)

    def next_on(self, topic: str, timeout_s: float = 20.0, where=lambda m: True):
        """The first (log time, message) on topic that satisfies ``where``; other topics' messages wait."""
        for k, (t, log_time, payload) in enumerate(self._backlog):
            if t == topic and where(message := self.decode(topic, payload)):
                # this topic's earlier messages were passed over for good; other topics' wait on
                self._backlog = [m for j, m in enumerate(self._backlog) if j > k or m[0] != topic]
                return log_time, message
        self._backlog = [m for m in self._backlog if m[0] != topic]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                got = self._read(max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if got is None:
                continue
            if got[0] != topic:
                self._backlog.append(got)
                continue
            message = self.decode(topic, got[2])
            if where(message):
                return got[1], message
        raise AssertionError(f"no message on {topic} in {timeout_s} s")

    def close(self) -> None:
        self.ws.close()


def _matrix(translation, rotation) -> np.ndarray:
    return make_transform(quat_wxyz_to_rotation([rotation.w, rotation.x, rotation.y, rotation.z]),
                          [translation.x, translation.y, translation.z])


@pytest.fixture
def live(make_client):
    client = make_client(foxglove_port=0)
    health = client.get("/api/health").json()["foxglove"]
    assert health["enabled"] and health["url"] == f"ws://127.0.0.1:{health['port']}"
    fox = FoxgloveClient(health["url"])
    yield client, fox
    fox.close()


def test_a_client_gets_the_topics_and_a_detections_pose(live, sim_npz, sim_sample):
    client, fox = live
    fox.wait_for_topics(["/handle/estimate", "/door/scene", "/tf_static"])
    assert fox.server_info["name"] == "doorkit"
    assert fox.channels["/handle/estimate"]["schemaName"] == "foxglove.PoseInFrame"
    assert fox.channels["/joint_states"]["schemaName"] == "sensor_msgs/msg/JointState"
    fox.subscribe("/handle/estimate", "/door/scene", "/log")
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    cap = client.post("/api/captures", files={"file": ("sim.npz", sim_npz)}).json()
    det = client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]}).json()
    assert det["found"]
    _, pose = fox.next_on("/handle/estimate")
    assert pose.frame_id == "map"
    np.testing.assert_allclose(_matrix(pose.pose.position, pose.pose.orientation), det["estimate"]["X_WH"],
                               atol=1e-12)
    _, scene = fox.next_on("/door/scene")
    assert {e.id for e in scene.entities} >= {"door/leaf", "door/hinge"}
    assert client.delete(f"/api/doors/{door['id']}").status_code == 204  # the door in view goes away
    _, gone = fox.next_on("/door/scene")
    assert not gone.entities and gone.deletions[0].type == 1  # SceneEntityDeletionType.All


def test_live_robot_frames_and_the_plan_scrubber_reach_the_client(live, sim_sample):
    client, fox = live
    fox.wait_for_topics(["/tf", "/camera/color/image_raw/compressed", "/joint_states"])
    fox.subscribe("/tf", "/camera/color/image_raw/compressed", "/camera/depth/points", "/joint_states")
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    robot = client.post("/api/robots", json={"name": "live", "target_door_id": door["id"]}).json()
    c = sim_sample.capture
    a = np.linspace(-0.5, 0.5, 7)
    M = make_transform(p=[0.3, -0.2, 0.0])
    with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
        ws.send_bytes(npz_bytes(color=c.color[0], depth=c.depth[0], K=c.K, depth_scale=np.float64(c.depth_scale),
                                X_WC=c.X_WC[0], M=M, a=a, timestamp=c.timestamp[:1]))
        assert ws.receive_json()["type"] == "result"
    _, tfs = fox.next_on("/tf", where=lambda m: any(t.child_frame_id == "camera_optical" for t in m.transforms))
    by_child = {t.child_frame_id: t for t in tfs.transforms}
    np.testing.assert_allclose(_matrix(by_child["camera_optical"].translation, by_child["camera_optical"].rotation),
                               c.X_WC[0], atol=1e-12)
    np.testing.assert_allclose(_matrix(by_child["base_footprint"].translation, by_child["base_footprint"].rotation),
                               M, atol=1e-12)
    _, image = fox.next_on("/camera/color/image_raw/compressed")
    assert image.format == "jpeg" and image.data[:2] == b"\xff\xd8"
    _, joints = fox.next_on("/joint_states")
    np.testing.assert_allclose(joints["position"], a)
    _, cloud = fox.next_on("/camera/depth/points")
    assert cloud.frame_id == "map" and len(cloud.data) // cloud.point_stride > 100

    # the console's plan scrubber moves the robot in Foxglove as in the viser view
    face = sim_sample.truth.face
    X_WH = np.asarray(door["X_WH"][face])
    start = X_WH[:3, 3] + 1.0 * X_WH[:3, 2]
    plan = client.post(f"/api/doors/{door['id']}/plans", json={
        "face": face, "base_start_xytheta": [start[0], start[1], float(np.arctan2(-X_WH[1, 2], -X_WH[0, 2]))]}).json()
    assert plan["status"] == "ok", f"the planner refused the door from 1 m in front of it: {plan['reason']}"
    waypoint = plan["result"]["waypoints"][len(plan["result"]["waypoints"]) // 2]
    assert client.post(f"/api/plans/{plan['id']}/cursor", json={"t_s": waypoint["t"]}).status_code == 202
    _, joints = fox.next_on("/joint_states", where=lambda m: np.allclose(m["position"], waypoint["a"], atol=1e-9))
    assert joints["name"] == [f"joint{k}" for k in range(1, 8)]
