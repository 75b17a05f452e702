"""Maps (ROS map_server import/export, walls, image) and doors (contract spec, versions, validation)."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from PIL import Image

from api_helpers import OFFICE, office_map_files
from pipeline.io.ros_map import load_ros_map


def _import_office(client, **extra):
    files = office_map_files()
    walls = (OFFICE / "walls.json").read_bytes()
    files["walls"] = ("walls.json", walls, "application/json")
    r = client.post("/api/maps", files=files, data={"name": "office", **extra})
    assert r.status_code == 201, r.text
    return r.json()


def _door_body(map_id, **spec_changes):
    spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
    spec.update(spec_changes)
    return {"map_id": map_id, "spec": spec}


def test_map_import_round_trips_through_export(client, tmp_path):
    m = _import_office(client)
    source = load_ros_map(OFFICE / "office.yaml")
    assert m["resolution_m"] == pytest.approx(source.resolution_m)
    assert m["origin_xyyaw"] == pytest.approx(list(source.origin_xyyaw))
    assert (m["height_px"], m["width_px"]) == source.occupancy.shape
    assert m["walls"] and all(len(w["points"]) >= 2 for w in m["walls"])
    assert m["version"] == 1

    for fmt in ("pgm", "png"):
        r = client.get(f"/api/maps/{m['id']}/export", params={"format": fmt})
        assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
        out = tmp_path / fmt
        zipfile.ZipFile(io.BytesIO(r.content)).extractall(out)
        yaml_path = next(out.glob("*.yaml"))
        assert any(p.suffix == f".{fmt}" for p in out.iterdir())
        exported = load_ros_map(yaml_path)
        np.testing.assert_allclose(exported.occupancy, source.occupancy, atol=1 / 255)
        assert json.loads((out / "walls.json").read_text())["walls"][0]["name"] == m["walls"][0]["name"]

    png = client.get(f"/api/maps/{m['id']}/image.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    img = np.asarray(Image.open(io.BytesIO(png.content)))
    assert img.shape[:2] == source.occupancy.shape
    classified = np.asarray(Image.open(io.BytesIO(client.get(f"/api/maps/{m['id']}/image.png",
                                                             params={"style": "classified"}).content)))
    assert set(np.unique(classified)) <= {0, 205, 254}
    assert (classified == 0).sum() == source.occupied_mask().sum()


def test_map_import_rejects_bad_input_naming_the_field(client):
    files = office_map_files()
    files["image"] = ("office.pgm", b"not an image", "application/octet-stream")
    r = client.post("/api/maps", files=files)
    assert r.status_code == 422 and r.json()["field"] == "image"
    files = office_map_files()
    files["yaml"] = ("office.yaml", b"resolution: 0.05\norigin: [0, 0, 0]\n", "application/x-yaml")
    r = client.post("/api/maps", files=files)
    assert r.status_code == 422 and r.json()["field"].startswith("yaml")
    files = office_map_files()
    files["walls"] = ("walls.json", b'{"walls": [{"name": "w", "points": [[0, 0]]}]}', "application/json")
    r = client.post("/api/maps", files=files)
    assert r.status_code == 422 and "points" in r.json()["detail"]
    assert client.get("/api/maps").json() == []


def test_map_walls_update_is_versioned(client):
    m = _import_office(client)
    walls = [{"name": "new", "points": [[0, 0], [1, 0], [1, 1]]}]
    r = client.patch(f"/api/maps/{m['id']}", json={"walls": walls})
    assert r.status_code == 428
    r = client.patch(f"/api/maps/{m['id']}", json={"walls": walls}, headers={"If-Match": '"1"'})
    assert r.status_code == 200 and r.json()["version"] == 2 and r.headers["etag"] == '"2"'
    assert r.json()["walls"][0]["points"] == [[0, 0], [1, 0], [1, 1]]
    stale = client.patch(f"/api/maps/{m['id']}", json={"name": "x", "version": 1})
    assert stale.status_code == 409 and stale.json()["field"] == "version"


def test_door_crud_with_optimistic_locking(client):
    m = _import_office(client)
    r = client.post("/api/doors", json=_door_body(m["id"]))
    assert r.status_code == 201, r.text
    door = r.json()
    assert door["version"] == 1 and door["map_id"] == m["id"]
    X_WD = np.asarray(door["spec"]["X_WD"])
    for h in door["spec"]["handles"]:
        np.testing.assert_allclose(door["X_WH"][h["face"]], X_WD @ np.asarray(h["X_DH"]), atol=1e-12)

    spec = dict(door["spec"], height=2.2)
    assert client.patch(f"/api/doors/{door['id']}", json={"spec": spec}).status_code == 428
    ok = client.patch(f"/api/doors/{door['id']}", json={"spec": spec}, headers={"If-Match": '"1"'})
    assert ok.status_code == 200 and ok.json()["version"] == 2 and ok.json()["spec"]["height"] == 2.2
    stale = client.patch(f"/api/doors/{door['id']}", json={"spec": dict(spec, height=2.3)}, headers={"If-Match": '"1"'})
    assert stale.status_code == 409
    assert client.get(f"/api/doors/{door['id']}").json()["spec"]["height"] == 2.2  # the stale write changed nothing
    assert client.get(f"/api/doors/{door['id']}").headers["etag"] == '"2"'
    assert [d["id"] for d in client.get("/api/doors", params={"map_id": m["id"]}).json()] == [door["id"]]
    # a map with doors cannot go; the door can, then the map
    assert client.delete(f"/api/maps/{m['id']}").status_code == 409
    assert client.delete(f"/api/doors/{door['id']}", headers={"If-Match": '"1"'}).status_code == 409
    assert client.delete(f"/api/doors/{door['id']}", headers={"If-Match": '"2"'}).status_code == 204
    assert client.get(f"/api/doors/{door['id']}").status_code == 404
    assert client.delete(f"/api/maps/{m['id']}").status_code == 204


@pytest.mark.parametrize("change, field", [
    ({"width": 12.0}, "spec.width"),
    ({"swing": "sideways"}, "spec.swing"),
    ({"X_WD": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 2]]}, "spec.X_WD"),
    ({"X_WD": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "spec.X_WD"),
])
def test_door_validation_names_the_field(client, change, field):
    r = client.post("/api/doors", json=_door_body(None, **change))
    assert r.status_code == 422
    body = r.json()
    assert body["field"] == field, body
    assert client.get("/api/doors").json() == []


def test_door_handle_outside_leaf_is_refused(client):
    body = _door_body(None)
    body["spec"]["handles"][0]["X_DH"][0][3] = 5.0
    r = client.post("/api/doors", json=body)
    assert r.status_code == 422 and r.json()["field"] == "spec.handles[0].X_DH", r.json()
    assert client.post("/api/doors", json=_door_body(999)).json()["field"] == "map_id"
