"""Captures: .npz / PNG + depth PNG + intrinsics / ROS bags (rosbag1, rosbag2 sqlite3, MCAP), derived views,
upload limits, and nothing half-written on a failure."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from api_helpers import npz_bytes, synthetic_capture_arrays
from pipeline.io.capture import load_capture


def _blob_files(client) -> list[Path]:
    root = client.app.state.settings.data_dir / "blobs"
    return sorted(p for p in root.rglob("*") if p.is_file())


def test_npz_upload_stores_blob_by_hash_and_serves_views(client):
    arrays = synthetic_capture_arrays(seed=1, n_frames=2)
    data = npz_bytes(**arrays)
    r = client.post("/api/captures", files={"file": ("c.npz", data)}, data={"name": "wall"})
    assert r.status_code == 201, r.text
    cap = r.json()
    assert (cap["n_frames"], cap["height"], cap["width"]) == (2, 48, 64) and cap["has_pose"]
    import hashlib

    assert cap["sha256"] == hashlib.sha256(data).hexdigest()
    back = client.get(f"/api/captures/{cap['id']}/download")
    assert back.content == data
    color = np.asarray(Image.open(io.BytesIO(client.get(f"/api/captures/{cap['id']}/frames/1/color.png").content)))
    np.testing.assert_array_equal(color, arrays["color"][1])
    raw = client.get(f"/api/captures/{cap['id']}/frames/0/depth.png", params={"raw": True}).content
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED), arrays["depth"][0])
    shown = cv2.imdecode(np.frombuffer(client.get(f"/api/captures/{cap['id']}/frames/0/depth.png").content,
                                       np.uint8), cv2.IMREAD_COLOR)
    assert shown.shape == (48, 64, 3) and (shown[:4, :4] == 0).all()  # no depth -> black
    assert client.get(f"/api/captures/{cap['id']}/frames/2/color.png").status_code == 404
    # display cloud: the wall 1.5 m ahead, moved by X_WC
    cloud = np.load(io.BytesIO(client.get(f"/api/captures/{cap['id']}/cloud").content))
    assert len(cloud["points_W"]) == cap["cloud_points"] == 48 * 64 - 16
    np.testing.assert_allclose(cloud["points_W"][:, 2], 1.2 + 1.5, atol=1e-5)
    small = client.get(f"/api/captures/{cap['id']}/cloud", params={"max_points": 100, "format": "bin"})
    assert small.headers["x-points"] == "100" and len(small.content) == 100 * 15
    # the same bytes again: a second row, one blob
    n_blobs = len(_blob_files(client))
    assert client.post("/api/captures", files={"file": ("c.npz", data)}).status_code == 201
    assert len(_blob_files(client)) == n_blobs


def test_png_upload_with_intrinsics(client):
    arrays = synthetic_capture_arrays(seed=2)
    color_png = cv2.imencode(".png", cv2.cvtColor(arrays["color"][0], cv2.COLOR_RGB2BGR))[1].tobytes()
    depth_png = cv2.imencode(".png", arrays["depth"][0])[1].tobytes()
    K = arrays["K"]
    intr = {"fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2], "ppy": K[1, 2], "depth_scale": 0.001, "width": 64}
    r = client.post("/api/captures/png", files={"color": ("c.png", color_png), "depth": ("d.png", depth_png)},
                    data={"intrinsics": json.dumps(intr)})
    assert r.status_code == 201, r.text
    stored = load_capture(client.get(f"/api/captures/{r.json()['id']}/download").content)
    np.testing.assert_array_equal(stored.color[0], arrays["color"][0])
    np.testing.assert_array_equal(stored.depth[0], arrays["depth"][0])
    np.testing.assert_allclose(stored.K, K)
    # 8-bit depth, wrong width, missing focal length: 422 naming the field, nothing stored
    n_blobs = len(_blob_files(client))
    bad = client.post("/api/captures/png", files={"color": ("c.png", color_png), "depth": ("d.png", color_png)},
                      data={"intrinsics": json.dumps(intr)})
    assert bad.status_code == 422 and bad.json()["field"] == "depth"
    bad = client.post("/api/captures/png", files={"color": ("c.png", color_png), "depth": ("d.png", depth_png)},
                      data={"intrinsics": json.dumps(dict(intr, width=65))})
    assert bad.status_code == 422 and bad.json()["field"] == "intrinsics.width"
    bad = client.post("/api/captures/png", files={"color": ("c.png", color_png), "depth": ("d.png", depth_png)},
                      data={"intrinsics": json.dumps({"fy": 1, "cx": 1, "cy": 1})})
    assert bad.status_code == 422 and bad.json()["field"] == "intrinsics.fx"
    assert len(_blob_files(client)) == n_blobs and len(client.get("/api/captures").json()) == 1


@pytest.mark.parametrize("arrays, field", [
    ({"depth": np.ones((4, 4), np.uint16), "K": np.eye(3)}, "color"),
    ({"color": np.zeros((4, 4, 3), np.uint8), "depth": np.ones((4, 4), np.float32), "K": np.eye(3)}, "depth"),
    ({"color": np.zeros((4, 4, 3), np.uint8), "depth": np.ones((4, 4), np.uint16), "K": np.zeros((3, 3))}, "K"),
])
def test_npz_validation_names_the_field(client, arrays, field):
    r = client.post("/api/captures", files={"file": ("c.npz", npz_bytes(**arrays))})
    assert r.status_code == 422 and r.json()["field"] == field, r.json()
    assert client.post("/api/captures", files={"file": ("c.npz", b"PK\x03\x04garbage")}).json()["field"] == "capture"
    assert _blob_files(client) == []


def test_upload_limit_refuses_before_and_while_reading(make_client):
    client = make_client(max_upload_mb=0.05)  # 52 kB
    big = npz_bytes(**synthetic_capture_arrays(seed=3, width=160, height=120))
    r = client.post("/api/captures", files={"file": ("c.npz", big)})
    assert r.status_code == 413 and r.json()["field"] == "body"

    boundary = "doorkitboundary"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"c.npz\"\r\n"
            f"Content-Type: application/octet-stream\r\n\r\n").encode() + big + f"\r\n--{boundary}--\r\n".encode()

    def chunks():  # no Content-Length (chunked): the streaming counter must stop it
        for i in range(0, len(body), 8192):
            yield body[i:i + 8192]

    r = client.post("/api/captures", content=chunks(),
                    headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 413, r.text
    assert client.get("/api/captures").json() == [] and _blob_files(client) == []
    small = npz_bytes(**synthetic_capture_arrays(seed=3, width=32, height=24))
    assert client.post("/api/captures", files={"file": ("c.npz", small)}).status_code == 201


# ---------------------------------------------------------------- ROS bags
def _frames(n=3, w=32, h=24):
    rng = np.random.default_rng(7)
    colors = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    depths = rng.integers(500, 3000, (n, h, w), dtype=np.uint16)
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    return colors, depths, K


def _write_bag(kind: str, root: Path) -> Path:
    """Record colour (rgb8), aligned depth (16UC1) and camera_info with rosbags' own writers."""
    from rosbags.typesys import Stores, get_typestore

    colors, depths, K = _frames()
    ros1 = kind == "rosbag1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t_ns):
        stamp = Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return Header(seq=0, stamp=stamp, frame_id="camera") if ros1 else Header(stamp=stamp, frame_id="camera")

    def image(t_ns, arr, enc):
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](header=header(t_ns), height=arr.shape[0], width=arr.shape[1], encoding=enc,
                                          is_bigendian=0, step=arr.shape[1] * (3 if enc == "rgb8" else 2), data=data)

    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info_fields = dict(header=header(10**9), height=24, width=32, distortion_model="plumb_bob", binning_x=0,
                       binning_y=0, roi=roi)
    arrays = {"d": np.zeros(5), "k": K.reshape(-1), "r": np.eye(3).reshape(-1), "p": np.zeros(12)}
    info_fields.update({k.upper(): v for k, v in arrays.items()} if ros1 else arrays)
    info = T["sensor_msgs/msg/CameraInfo"](**info_fields)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        path = root / "rec.bag"
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        path = root / "rec"
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
    with writer:
        c_color = writer.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_depth = writer.add_connection("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_info = writer.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        writer.write(c_info, 10**9, serialize(info, "sensor_msgs/msg/CameraInfo"))
        for i in range(len(colors)):
            t = 10**9 + i * 33_000_000
            writer.write(c_color, t, serialize(image(t, colors[i], "rgb8"), "sensor_msgs/msg/Image"))
            t_d = t + 2_000_000  # depth arrives 2 ms later, as on a real camera
            writer.write(c_depth, t_d, serialize(image(t_d, depths[i], "16UC1"), "sensor_msgs/msg/Image"))
    if kind == "mcap":
        return next(path.glob("*.mcap"))  # the bare MCAP file, no metadata.yaml
    if kind == "rosbag2":
        zpath = root / "rec.zip"
        with zipfile.ZipFile(zpath, "w") as zf:
            for p in path.rglob("*"):
                zf.write(p, p.relative_to(root))
        return zpath
    return path


@pytest.mark.parametrize("kind", ["rosbag1", "rosbag2", "mcap"])
def test_rosbag_import(client, tmp_path, kind):
    bag = _write_bag(kind, tmp_path)
    data = bag.read_bytes()
    topics = client.post("/api/captures/rosbag/topics", files={"file": (bag.name, data)})
    assert topics.status_code == 200, topics.text
    assert topics.json()["suggested"] == {"color_topic": "/camera/color/image_raw",
                                          "depth_topic": "/camera/aligned_depth_to_color/image_raw",
                                          "info_topic": "/camera/color/camera_info"}
    form = {**topics.json()["suggested"], "max_frames": "2"}
    r = client.post("/api/captures/rosbag", files={"file": (bag.name, data)}, data=form)
    assert r.status_code == 201, r.text
    colors, depths, K = _frames()
    stored = load_capture(client.get(f"/api/captures/{r.json()['id']}/download").content)
    assert stored.n_frames == 2
    np.testing.assert_array_equal(stored.color, colors[:2])
    np.testing.assert_array_equal(stored.depth, depths[:2])
    np.testing.assert_allclose(stored.K, K)
    np.testing.assert_allclose(np.diff(stored.timestamp), 0.033, atol=1e-9)
    wrong = client.post("/api/captures/rosbag", files={"file": (bag.name, data)},
                        data={**form, "depth_topic": "/camera/color/camera_info"})
    assert wrong.status_code == 422 and wrong.json()["field"] == "depth_topic"
    assert client.post("/api/captures/rosbag", files={"file": ("x.bag", b"nonsense")}, data=form).json()["field"] == "file"
