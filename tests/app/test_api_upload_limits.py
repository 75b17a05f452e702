"""Issue 25's upload rows as regression tests: every hostile upload refused with a 4xx naming the field or the
limit, from inputs that only declare huge sizes (the full-size versions run in ``make attack``)."""

from __future__ import annotations

import io
import json

import cv2
import numpy as np

from api_helpers import npz_bytes, office_map_files, synthetic_capture_arrays
from pipeline.io.hostile import (billion_laughs_yaml, declare_size, map_yaml, npy_header, npz_member_of_zeros,
                                 png_declaring, zip_declaring, zip_of_zeros)


def _png(arr: np.ndarray) -> bytes:
    return cv2.imencode(".png", arr)[1].tobytes()


def _refused(r, status: int, field: str, *words: str) -> dict:
    body = r.json()
    assert r.status_code == status, body
    assert body["field"] == field, body
    for word in words:
        assert word in body["detail"], body["detail"]
    assert len(r.content) < 1000  # the reason, never the input echoed back
    return body


def test_capture_npz_declaring_4_gb_is_refused_before_inflating(client):
    data = zip_declaring({"color.npy": npy_header((1, 10, 10, 3)) + bytes(300)}, {"color.npy": 4_000_000_000})
    r = client.post("/api/captures", files={"file": ("bomb.npz", data)})
    _refused(r, 422, "capture", "declares 3815 MB uncompressed", "limit of 256 MB")
    assert client.get("/api/captures").json() == []


def test_capture_decompressed_limit_is_the_setting(make_client):
    client = make_client(capture_max_decompressed_mb=1)
    data = npz_member_of_zeros("color", (2, 512, 1024, 3))  # 3 MB of zeros in a few kB, headers honest
    r = client.post("/api/captures", files={"file": ("zeros.npz", data)})
    _refused(r, 422, "capture", "declares 3 MB", "limit of 1 MB")


def test_capture_frame_and_pixel_counts_are_refused_from_the_header(make_client):
    client = make_client(capture_max_frames=4)
    frames = zip_declaring({"color.npy": npy_header((5, 48, 64, 3)) + bytes(64)}, {})
    _refused(client.post("/api/captures", files={"file": ("f.npz", frames)}), 422, "color",
             "5 frames, more than the limit of 4")
    pixels = zip_declaring({"depth.npy": npy_header((1, 12000, 12000), "<u2") + bytes(64)}, {})
    _refused(client.post("/api/captures", files={"file": ("p.npz", pixels)}), 422, "depth",
             "12000x12000 pixels per frame", "limit of 8294400")


def test_capture_member_lying_about_its_size_is_refused(client):
    data = declare_size(npz_member_of_zeros("depth", (1, 1024, 1024), "<u2"), "depth.npy", 1024)
    r = client.post("/api/captures", files={"file": ("lie.npz", data)})
    assert r.status_code == 422 and r.json()["field"] == "depth"


def test_impossible_depth_scale_is_refused_naming_the_field(client):
    arrays = {**synthetic_capture_arrays(), "depth_scale": np.float64(1e308)}
    _refused(client.post("/api/captures", files={"file": ("c.npz", npz_bytes(**arrays))}), 422, "depth_scale",
             "no depth sensor's")
    a = synthetic_capture_arrays()
    K = a["K"]
    intr = {"fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2], "ppy": K[1, 2], "depth_scale": 1e308}
    r = client.post("/api/captures/png", files={"color": ("c.png", _png(a["color"][0][..., ::-1])),
                                                "depth": ("d.png", _png(a["depth"][0]))},
                    data={"intrinsics": json.dumps(intr)})
    _refused(r, 422, "depth_scale", "no depth sensor's")
    assert client.get("/api/captures").json() == []


def test_png_capture_dimensions_are_checked_before_decoding(client):
    a = synthetic_capture_arrays()
    K = a["K"]
    intr = json.dumps({"fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2], "ppy": K[1, 2]})
    big_color = png_declaring(15000, 15000, color_type=2)
    r = client.post("/api/captures/png", files={"color": ("c.png", big_color), "depth": ("d.png", _png(a["depth"][0]))},
                    data={"intrinsics": intr})
    _refused(r, 422, "color", "15000x15000 pixels", "limit of 8294400")
    big_depth = png_declaring(15000, 15000, bit_depth=16)
    r = client.post("/api/captures/png", files={"color": ("c.png", _png(a["color"][0])), "depth": ("d.png", big_depth)},
                    data={"intrinsics": intr})
    _refused(r, 422, "depth", "15000x15000 pixels")


def test_depth_png_of_a_frame_without_depth_is_404_with_a_reason(client):
    arrays = synthetic_capture_arrays(n_frames=2)
    arrays["depth"][1] = 0  # the last frame has no depth
    r = client.post("/api/captures", files={"file": ("c.npz", npz_bytes(**arrays))})
    assert r.status_code == 201, r.text
    cap = r.json()
    assert cap["cloud_points"] > 0  # the display cloud comes from frame 0, the last one with depth
    r = client.get(f"/api/captures/{cap['id']}/frames/1/depth.png")
    _refused(r, 404, "frame_index", "frame 1", "no depth data")
    assert client.get(f"/api/captures/{cap['id']}/frames/1/depth.png", params={"raw": "true"}).status_code == 200
    assert client.get(f"/api/captures/{cap['id']}/frames/0/depth.png").status_code == 200
    cloud = np.load(io.BytesIO(client.get(f"/api/captures/{cap['id']}/cloud").content))
    assert int(cloud["frame_index"]) == 0 and len(cloud["points_W"]) == cap["cloud_points"]


def test_map_billion_laughs_is_refused_with_a_short_body(client):
    files = office_map_files()
    files["yaml"] = ("office.yaml", billion_laughs_yaml(levels=9).encode(), "application/x-yaml")
    _refused(client.post("/api/maps", files=files), 422, "yaml", "aliases", "not allowed")
    assert client.get("/api/maps").json() == []


def test_map_yaml_over_the_size_limit_is_refused(make_client):
    client = make_client(map_max_yaml_kb=1)
    files = office_map_files()
    files["yaml"] = ("office.yaml", files["yaml"][1] + b"#" + b"x" * 2000 + b"\n", "application/x-yaml")
    _refused(client.post("/api/maps", files=files), 422, "yaml", "limit of 1024 bytes")


def test_map_yaml_image_path_is_restricted_to_the_upload_without_an_oracle(client, tmp_path):
    """An absolute server path or a ../ walk is refused before any file is looked at: the same answer
    whether the named file exists or not."""
    real = tmp_path / "server.pgm"
    real.write_bytes((office_map_files()["image"][1]))
    image = office_map_files()["image"]
    details = []
    for present in (True, False):
        if not present:
            real.unlink()
        files = {"yaml": ("m.yaml", map_yaml(str(real)).encode(), "application/x-yaml"), "image": image}
        details.append(_refused(client.post("/api/maps", files=files), 422, "yaml.image",
                                "plain file name of the uploaded image")["detail"])
    assert details[0] == details[1]
    files = {"yaml": ("m.yaml", map_yaml("../../../etc/passwd").encode(), "application/x-yaml"), "image": image}
    _refused(client.post("/api/maps", files=files), 422, "yaml.image", "plain file name")
    assert client.get("/api/maps").json() == []


def test_map_image_dimensions_are_checked_before_decoding(client, make_client):
    for side in (12000, 15000):  # 12000: under PIL's bomb guard (it would decode); 15000: over it (was a 500)
        files = {"yaml": ("m.yaml", map_yaml("m.png").encode(), "application/x-yaml"),
                 "image": ("m.png", png_declaring(side, side), "image/png")}
        _refused(client.post("/api/maps", files=files), 422, "image", f"{side}x{side} pixels",
                 "limit of 16777216 pixels")
    small = make_client(map_max_image_pixels=10_000)
    _refused(small.post("/api/maps", files=office_map_files()), 422, "image", "limit of 10000 pixels")


def test_rosbag_zip_member_declaring_2_gib_is_refused_before_extracting(client):
    data = zip_declaring({"bag/metadata.yaml": b"rosbag2_bagfile_information: {}\n", "bag/bag_0.db3": b"x" * 64},
                         {"bag/bag_0.db3": 2 * 2**30})
    r = client.post("/api/captures/rosbag/topics", files={"file": ("bag.zip", data)})
    _refused(r, 422, "file", "declares 2048 MB uncompressed", "limit of 100 MB")


def test_rosbag_disk_budget_is_the_setting(make_client):
    client = make_client(recording_max_disk_mb=1)
    data = zip_of_zeros("bag/bag_0.db3", 3 * 2**20)  # honest headers, 3 MB of zeros in a few kB
    r = client.post("/api/captures/rosbag/topics", files={"file": ("bag.zip", data)})
    _refused(r, 422, "file", "declares 3 MB", "limit of 1 MB")
    lying = declare_size(data, "bag/bag_0.db3", 1000)  # inflates past its claim: cut there, refused
    r = client.post("/api/captures/rosbag/topics", files={"file": ("bag.zip", lying)})
    assert r.status_code == 422 and r.json()["field"] == "file"


def test_live_frame_declaring_4_gb_is_refused_on_the_stream(client):
    """Robot frames go through the same bounded .npz reader: an error message, the socket stays open."""
    robot = client.post("/api/robots", json={"name": "bomber"}).json()
    bomb = zip_declaring({"color.npy": npy_header((1, 10, 10, 3)) + bytes(300)}, {"color.npy": 4_000_000_000})
    with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
        ws.send_bytes(bomb)
        error = ws.receive_json()
        ws.send_bytes(npz_bytes(color=np.zeros((4, 4, 3), np.uint8), depth=np.zeros((4, 4), np.uint16), K=np.eye(3)))
        after = ws.receive_json()
    assert error["type"] == "error" and error["field"] == "capture" and "declares 3815 MB" in error["detail"]
    assert after["type"] == "error" and after["field"] == "depth"  # still answering
