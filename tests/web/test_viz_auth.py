"""The 3D view's edits behind the service token (issue 25): with DOORKIT_API_TOKEN set, a viewer of the
viser port that has not presented the operator's token moves nothing, whatever its socket sends (a
disabled checkbox ticked, gizmos dragged blind or under another viewer's id); a viewer that typed the
token edits, and its write carries that token, never one of the server's."""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest

from conftest import REPO, running_app, wait_for_scene
from pipeline.geometry.se3 import rot_z, rotation_to_quat_wxyz
from viser_wire import ViserWireClient

pytestmark = pytest.mark.browser

OFFICE = REPO / "maps" / "office"
TOKEN = "operator-s3cret-25"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
DRAG = "Drag doors / handles"


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    """The real app with a token, the office map and one door (written with the token)."""
    with running_app(tmp_path_factory.mktemp("doorkit-guarded"), api_token=TOKEN) as info:
        base = info["base"]
        files = {"yaml": open(OFFICE / "office.yaml", "rb"), "image": open(OFFICE / "office.pgm", "rb"),
                 "walls": open(OFFICE / "walls.json", "rb")}
        map_id = httpx.post(f"{base}/api/maps", files=files, headers=AUTH).json()["id"]
        spec = json.loads((OFFICE / "doors" / "office-s1.json").read_text())
        door = httpx.post(f"{base}/api/doors", json={"map_id": map_id, "spec": spec}, headers=AUTH).json()
        scene = info["app"].state.services.viser_scene
        assert wait_for_scene(scene, lambda: f"/doors/{door['id']}/swing/leaf" in scene.node_names(), 15.0)
        yield info, scene, door


def _connect(info, scene) -> tuple[ViserWireClient, int]:
    """A new viewer and its viser client id (the new entry among the scene's editors)."""
    before = set(scene.editors())
    viewer = ViserWireClient(info["viser_port"])
    assert wait_for_scene(scene, lambda: set(scene.editors()) - before, 15.0), "the viewer never connected"
    return viewer, (set(scene.editors()) - before).pop()


def _version(base: str, door_id: int) -> int:
    return httpx.get(f"{base}/api/doors/{door_id}").json()["version"]


def _stays(base: str, door_id: int, version: int, seconds: float = 1.5) -> bool:
    """The door still at ``version`` throughout ``seconds`` [s] (what a refused drag leaves)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if _version(base, door_id) != version:
            return False
        time.sleep(0.1)
    return True


def test_viewer_without_the_token_moves_nothing_and_one_with_it_does(guarded):
    info, scene, door = guarded
    base, gizmo = info["base"], f"/gizmos/door_{door['id']}"
    v0 = _version(base, door["id"])
    X_WD = np.asarray(door["spec"]["X_WD"], dtype=float)
    moved = X_WD.copy()
    moved[:3, :3] = rot_z(0.1) @ X_WD[:3, :3]
    moved[:2, 3] += [0.2, -0.1]
    wxyz, position = rotation_to_quat_wxyz(moved[:3, :3]), moved[:3, 3]

    anonymous, anon_id = _connect(info, scene)
    operator = None
    try:
        box = anonymous.gui(DRAG)
        assert box["props"]["disabled"] is True
        assert anonymous.gui("Operator token")["value"] == ""
        # the socket ticks the box the browser shows disabled: refused by the server, and no gizmo comes
        refused = scene.counters["edits_refused"]
        anonymous.set_gui(DRAG, value=True)
        assert wait_for_scene(scene, lambda: scene.counters["edits_refused"] > refused, 10.0)
        assert not scene.editors()[anon_id]["authorised"]
        assert anonymous.transform_controls(gizmo, timeout_s=1.0) is None
        # blind drags of the door's gizmo, in the shared scene and in its own: nothing to move
        anonymous.drag(gizmo, wxyz, position, owner="")
        anonymous.drag(gizmo, wxyz, position, owner=str(anon_id))
        # a wrong token unlocks nothing (and is cleared from the field)
        anonymous.set_gui("Operator token", value="guess")
        anonymous.click("Unlock editing")
        assert wait_for_scene(scene, lambda: "not the operator's token" in scene.editors()[anon_id]["status"], 10.0)
        assert not scene.editors()[anon_id]["authorised"]
        assert _stays(base, door["id"], v0)

        # the operator types the token: its own controls, and its drag is written
        operator, op_id = _connect(info, scene)
        operator.set_gui("Operator token", value=TOKEN)
        operator.click("Unlock editing")
        assert wait_for_scene(scene, lambda: scene.editors()[op_id]["authorised"], 10.0)
        box_uuid = operator.gui(DRAG)["uuid"]
        assert operator.wait_for(lambda m: m["type"] == "GuiUpdateMessage" and m["uuid"] == box_uuid
                                 and m["updates"].get("disabled") is False) is not None
        operator.set_gui(DRAG, value=True)
        op_gizmo = operator.transform_controls(gizmo)
        assert op_gizmo is not None and op_gizmo["owner"] == str(op_id)
        # the anonymous viewer neither sees it nor reaches it under the operator's id
        assert anonymous.transform_controls(gizmo, timeout_s=0.5) is None
        anonymous.drag(gizmo, wxyz, position, owner=str(op_id))
        assert _stays(base, door["id"], v0)

        operator.drag(gizmo, wxyz, position, owner=str(op_id))
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and _version(base, door["id"]) == v0:
            time.sleep(0.05)
        after = httpx.get(f"{base}/api/doors/{door['id']}").json()
        assert after["version"] == v0 + 1
        np.testing.assert_allclose(np.asarray(after["spec"]["X_WD"])[:2, 3], moved[:2, 3], atol=1e-6)
        assert wait_for_scene(scene, lambda: "saved" in scene.editors()[op_id]["status"], 10.0)
    finally:
        anonymous.close()
        if operator is not None:
            operator.close()


def test_the_view_writes_with_no_credential_of_its_own(guarded):
    """Without a viewer's token the view's write has no Authorization at all: the API refuses it (401)."""
    info, scene, door = guarded
    current = httpx.get(f"{info['base']}/api/doors/{door['id']}").json()
    result = scene.write_door_spec(str(door["id"]), current["spec"], current["version"], None)
    assert result["ok"] is False and result["status"] == 401
    assert _version(info["base"], door["id"]) == current["version"]


def test_viser_binds_where_settings_say_loopback_by_default(guarded):
    info, scene, _ = guarded
    from app.core.config import Settings

    defaults = Settings.model_fields
    assert defaults["viser_host"].default == "127.0.0.1" and defaults["foxglove_host"].default == "127.0.0.1"
    assert scene.server.get_host() == "127.0.0.1"
    assert httpx.get(f"{info['base']}/api/health").json()["viser"]["url"].startswith("http://127.0.0.1:")
