"""The console end to end in Chromium against the real app (SQLite, viser on its own port):
import the office map, place a door by clicking its hinge and latch on a wall, fill the form,
see live validation and a 409 shown plainly, build a plan and a refused one, open a detection
and apply it — asserting on the page and on the API state after. Screenshots: test-output/web/."""

from __future__ import annotations

import io
import json
import math
import zipfile
from functools import partial

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from pipeline.io.door_spec import make_X_DH, parse_door_spec
from pipeline.recording.reader import recording_topics
import scenario
from conftest import REPO, open_console, wait_for_scene

pytestmark = pytest.mark.browser

OFFICE = REPO / "maps" / "office"
# the office-n1 doorway: wall "corridor-north-0" ends at x = 1.45, "corridor-north-1" starts at 2.5 (y = 6)
HINGE_CLICK_W, HINGE_SNAPPED_W = (1.47, 5.98), (1.45, 6.0)
LATCH_CLICK_W, LATCH_SNAPPED_W = (2.48, 6.03), (2.5, 6.0)
CORRIDOR_START = (1.9, 4.9, 90.0)  # x [m], y [m], θ [deg]: in the corridor, facing the doorway
IN_WALL_START = (1.0, 6.0, 0.0)    # inside the wall: the planner must refuse


wait_scene = partial(wait_for_scene, timeout_s=10.0)


def click_world(page, p_W) -> None:
    x, y = page.evaluate("(p) => window.doorkitConsole.editorView().worldToScreen(p)", list(p_W))
    box = page.locator("#map-canvas").bounding_box()
    page.mouse.click(box["x"] + x, box["y"] + y)


def fill(page, name: str, value) -> None:
    page.locator(f"#door-form [name={name}]").fill(str(value))


@pytest.fixture(scope="module")
def console(app_server, browser, out_dir):
    page, errors = open_console(app_server, browser, "/")
    yield page, errors
    page.close()


def test_console_end_to_end(app_server, console, out_dir):
    page, errors = console
    base = app_server["base"]
    scene = app_server["app"].state.services.viser_scene
    assert scene is not None, "the lifespan did not start the viser scene"

    # ---------------------------------------------------------------- import the ROS map through the form
    page.locator("#map-io summary").click()
    page.set_input_files("#map-import [name=yaml]", str(OFFICE / "office.yaml"))
    page.set_input_files("#map-import [name=image]", str(OFFICE / "office.pgm"))
    page.set_input_files("#map-import [name=walls]", str(OFFICE / "walls.json"))
    page.click("#map-import button[type=submit]")
    expect(page.locator("#map-io-msg")).to_contain_text("Imported map", timeout=15_000)
    maps = httpx.get(f"{base}/api/maps").json()
    assert [(m["name"], m["width_px"], m["height_px"]) for m in maps] == [("office", 340, 220)]
    map_id = maps[0]["id"]
    with page.expect_download() as download:
        page.click("#export-pgm")
    with zipfile.ZipFile(download.value.path()) as exported:
        names = exported.namelist()
        assert any(n.endswith(".yaml") for n in names) and any(n.endswith(".pgm") for n in names), names
    assert wait_scene(scene, lambda: "/map/walls" in scene.node_names() and "/map/floor" in scene.node_names())

    # ---------------------------------------------------------------- place a door: hinge, then latch, on the wall
    page.click("#place-door")
    expect(page.locator("#place-hint")).to_contain_text("hinge")
    click_world(page, HINGE_CLICK_W)
    expect(page.locator("#place-hint")).to_contain_text("latch")
    click_world(page, LATCH_CLICK_W)
    expect(page.locator("#place-hint")).to_contain_text("Door placed")
    width_clicked = math.dist(HINGE_SNAPPED_W, LATCH_SNAPPED_W)
    assert float(page.input_value("#door-form [name=width]")) == pytest.approx(width_clicked, abs=1e-3)
    assert float(page.input_value("#door-form [name=hinge_x]")) == pytest.approx(HINGE_SNAPPED_W[0], abs=1e-3)
    assert float(page.input_value("#door-form [name=hinge_y]")) == pytest.approx(HINGE_SNAPPED_W[1], abs=1e-3)
    assert float(page.input_value("#door-form [name=yaw_deg]")) == pytest.approx(0.0, abs=1e-6)

    # ---------------------------------------------------------------- live validation mirrors the API's reasons
    fill(page, "height", 0.5)
    expect(page.locator("#door-errors")).to_contain_text("height: 0.5 m outside the plausible range [1.0, 4.0] m")
    expect(page.locator("#door-save")).to_be_disabled()

    # the form takes the simulated door's dims (the capture below shows that door)
    sample = scenario.sim_sample()
    form = scenario.form_from_prior(sample.prior)
    fill(page, "name", "lab-door")
    fill(page, "width", form.width)
    fill(page, "height", form.height)
    fill(page, "thickness", form.thickness)
    page.select_option("#door-form [name=swing]", form.swing)
    for face, key in (("+y", "py"), ("-y", "ny")):
        h = form.handles[face]
        page.locator(f"#door-form [name={key}_on]").set_checked(True)
        page.select_option(f"#door-form [name={key}_type]", h["type"])
        for field in ("height", "latch_offset", "length", "radius", "standoff"):
            fill(page, f"{key}_{field}", h[field])
    expect(page.locator("#door-errors li")).to_have_count(0)
    page.screenshot(path=str(out_dir / "01-editor-door-placed.png"))
    page.click("#door-save")
    expect(page.locator("#door-msg")).to_contain_text("Saved door", timeout=10_000)

    doors = httpx.get(f"{base}/api/doors", params={"map_id": map_id}).json()
    assert len(doors) == 1 and doors[0]["name"] == "lab-door" and doors[0]["version"] == 1
    door = doors[0]
    spec = parse_door_spec(door["spec"])
    np.testing.assert_allclose(spec.X_WD[:2, 3], HINGE_SNAPPED_W, atol=1e-9)
    np.testing.assert_allclose(spec.X_WD[:3, :3], np.eye(3), atol=1e-9)
    assert spec.width == pytest.approx(form.width)
    for face, h in form.handles.items():
        expected = make_X_DH(width=form.width, thickness=form.thickness, face=face, handle_type=h["type"],
                             height=h["height"], latch_offset=h["latch_offset"], standoff=h["standoff"],
                             length=h["length"])
        np.testing.assert_allclose(spec.handle_on(face).X_DH, expected, atol=1e-9)
    assert wait_scene(scene, lambda: f"/doors/{door['id']}/swing/leaf" in scene.node_names())
    assert f"/doors/{door['id']}/swing/handles/py" in scene.node_names()

    # ---------------------------------------------------------------- a stale save is refused and said so plainly
    other = httpx.patch(f"{base}/api/doors/{door['id']}", json={"spec": {**door["spec"], "name": "renamed-elsewhere"}},
                        headers={"If-Match": "1"})
    assert other.status_code == 200 and other.json()["version"] == 2
    fill(page, "height", round(form.height + 0.01, 3))
    page.click("#door-save")
    expect(page.locator("#door-msg")).to_contain_text("changed by someone else", timeout=10_000)
    expect(page.locator("#banner")).to_contain_text("409")
    page.screenshot(path=str(out_dir / "02-editor-conflict.png"))
    assert httpx.get(f"{base}/api/doors/{door['id']}").json()["spec"]["height"] == pytest.approx(form.height)
    page.click("text=Reload door from server")
    expect(page.locator("#door-form-title")).to_contain_text("version 2")
    assert page.input_value("#door-form [name=name]") == "renamed-elsewhere"

    # ---------------------------------------------------------------- plan: refused (start in a wall), then built
    page.click("#tabs button[data-tab=plan]")
    page.click(f"#plan-door-list li[data-door-id='{door['id']}']")
    for name, value in zip(("x", "y", "theta_deg"), IN_WALL_START):
        page.fill(f"#plan-form [name={name}]", str(value))
    page.click("#build-plan")
    expect(page.locator("#plan-result.refused")).to_be_visible(timeout=60_000)
    refused = httpx.get(f"{base}/api/plans", params={"door_id": door["id"]}).json()[-1]
    assert refused["status"] == "refused" and refused["colliding_part"]
    expect(page.locator("#plan-result .reason")).to_have_text(refused["reason"])
    expect(page.locator("#plan-result .colliding")).to_have_text(refused["colliding_part"])

    for name, value in zip(("x", "y", "theta_deg"), CORRIDOR_START):
        page.fill(f"#plan-form [name={name}]", str(value))
    page.click("#build-plan")
    expect(page.locator("#plan-result.ok")).to_be_visible(timeout=60_000)
    plans = httpx.get(f"{base}/api/plans", params={"door_id": door["id"]}).json()
    built = plans[-1]
    assert built["status"] == "ok" and built["n_waypoints"] >= 2
    expect(page.locator("#plan-result")).to_contain_text(f"{built['n_waypoints']} waypoints")
    expect(page.locator("#plan-list li")).to_have_count(2)
    # each plan downloads as an MCAP recording (the refused one too: its reason is a Log line)
    for p in plans:
        link = page.locator(f"#plan-list li[data-plan-id='{p['id']}'] a.mcap")
        assert link.get_attribute("href") == f"/api/plans/{p['id']}/recording.mcap"
    recorded = {t["topic"]: t["count"] for t in recording_topics(httpx.get(f"{base}/api/plans/{built['id']}/recording.mcap").content)}
    assert recorded["/joint_states"] == built["n_waypoints"]
    assert page.locator("#plan-t").is_enabled()
    assert float(page.locator("#plan-t").get_attribute("max")) == pytest.approx(built["duration_s"], rel=1e-6)
    # the 3D view follows: path nodes and the robot moved to the plan's start
    assert wait_scene(scene, lambda: "/plan/base_path" in scene.node_names() and scene._plan["id"] == str(built["id"]))
    full = httpx.get(f"{base}/api/plans/{built['id']}").json()
    start = np.asarray(full["result"]["waypoints"][0]["base_xytheta"])
    if scene._urdf is not None:
        np.testing.assert_allclose(scene.server.scene.get_handle_by_name("/robot").position[:2], start[:2], atol=1e-6)
    moves = scene.counters["cursor_moves"]
    t_half = round(built["duration_s"] / 2, 2)
    page.fill("#plan-t", str(t_half))
    page.dispatch_event("#plan-t", "input")
    expect(page.locator("#plan-t-label")).to_contain_text("s ·")
    # the scrubber drives the 3D view as well (through POST /api/plans/{id}/cursor)
    assert wait_scene(scene, lambda: scene.counters["cursor_moves"] > moves and abs(scene.plan_time - t_half) < 0.011)
    expect(page.locator("#plan-cursor-msg")).to_have_text("")
    assert page.get_attribute("#viser-frame", "src") == f"http://127.0.0.1:{app_server['viser_port']}/"
    expect(page.frame_locator("#viser-frame").locator("#viser-stub")).to_be_visible()
    page.screenshot(path=str(out_dir / "03-plan-preview.png"))

    # ---------------------------------------------------------------- detection: capture of that door, inspect, apply
    door_now = httpx.get(f"{base}/api/doors/{door['id']}").json()
    capture = httpx.post(f"{base}/api/captures", files=scenario.npz_file(
        scenario.moved_capture_npz(sample, np.asarray(door_now["spec"]["X_WD"])), "lab-door.npz")).json()
    assert wait_scene(scene, lambda: "/capture/cloud" in scene.node_names())
    page.click("#tabs button[data-tab=detect]")
    page.select_option("#detect-form [name=door_id]", str(door["id"]))
    expect(page.locator("#detect-form [name=capture_id] option")).to_have_count(1, timeout=10_000)
    page.select_option("#detect-form [name=capture_id]", str(capture["id"]))
    page.click("#detect-form button[type=submit]")
    expect(page.locator("#detect-msg")).to_contain_text("handle found", timeout=60_000)
    detection = httpx.get(f"{base}/api/detections", params={"door_id": door["id"]}).json()[-1]
    assert detection["found"] and detection["capture_id"] == capture["id"]
    expect(page.locator("#distance-mm")).to_have_text(f"{1000 * detection['distance_m']:.1f} mm")
    expect(page.locator("#angle-deg")).to_have_text(f"{math.degrees(detection['angle_rad']):.2f}°")
    expect(page.locator("#sigma-mm")).to_have_text(f"{1000 * detection['estimate']['sigma_p_m']:.1f} mm")
    expect(page.locator("#sigma-n-deg")).to_have_text(
        f"{math.degrees(detection['estimate']['sigma_n_rad']):.2f}° ({detection['estimate']['normal_source']})")
    expect(page.locator("#timing-table")).to_contain_text("cluster")
    expect(page.locator("#rgb-canvas")).to_have_attribute("data-has-box", "1", timeout=20_000)
    # the detector's own cluster pixels (stored in the estimate) are drawn, not the reconstruction
    cluster_uv = detection["estimate"]["cluster_uv"]
    assert cluster_uv and len(cluster_uv) > 50
    assert page.get_attribute("#rgb-canvas", "data-cluster-source") == "cluster"
    assert int(page.get_attribute("#rgb-canvas", "data-cluster-pixels")) == len(cluster_uv)
    expect(page.locator("#cluster-note")).to_contain_text("handle-cluster pixels")
    probe = cluster_uv[:: max(1, len(cluster_uv) // 25)]
    rgba = page.evaluate("(uv) => { const c = document.getElementById('rgb-canvas').getContext('2d');"
                         " return uv.map(([u, v]) => Array.from(c.getImageData(u, v, 1, 1).data)); }", probe)
    magenta = [r > 180 and g < 90 and b > 150 for r, g, b, _ in rgba]
    assert sum(magenta) >= 0.6 * len(probe), rgba  # the rest lie under the grasp-point crosses or the box
    rgb_size = page.evaluate("() => [document.getElementById('rgb-canvas').width, document.getElementById('rgb-canvas').height]")
    assert rgb_size == [capture["width"], capture["height"]]
    # the estimate in 3D: estimated and prior handle frames beside the tinted cloud
    assert wait_scene(scene, lambda: {"/estimate/handle", "/estimate/prior"} <= set(scene.node_names()))
    np.testing.assert_allclose(scene.server.scene.get_handle_by_name("/estimate/handle").position,
                               detection["estimate"]["p_WH"], atol=1e-6)
    # the console offers the recordings: the capture beside its select, the detection in its row (a real download)
    assert page.get_attribute("#capture-recording a.mcap", "href") == f"/api/captures/{capture['id']}/recording.mcap"
    with page.expect_download() as download:
        page.click(f"#detection-list li[data-detection-id='{detection['id']}'] a.mcap")
    assert download.value.suggested_filename == f"detection-{detection['id']}.mcap"
    recorded = {t["topic"]: t["msgtype"] for t in recording_topics(download.value.path())}
    assert recorded["/handle/estimate"] == "foxglove.PoseInFrame" and recorded["/camera/color/image_raw"] == "foxglove.RawImage"
    page.screenshot(path=str(out_dir / "04-detection.png"))

    version_before = httpx.get(f"{base}/api/doors/{door['id']}").json()["version"]
    page.select_option("#apply-target", "handle")
    page.click("#apply-detection")
    expect(page.locator("#apply-msg")).to_contain_text(f"now at version {version_before + 1}", timeout=10_000)
    after = httpx.get(f"{base}/api/doors/{door['id']}").json()
    assert after["version"] == version_before + 1
    applied = parse_door_spec(after["spec"])
    X_WH_est = np.asarray(detection["estimate"]["X_WH"])
    np.testing.assert_allclose(applied.X_WD @ applied.handle_on(detection["face"]).X_DH, X_WH_est, atol=1e-6)
    assert httpx.get(f"{base}/api/detections/{detection['id']}").json()["applied_door_version"] == after["version"]

    # ---------------------------------------------------------------- live page: the socket is up and saw the events
    page.click("#tabs button[data-tab=live]")
    expect(page.locator("#live-status")).to_contain_text("connected", timeout=10_000)
    expect(page.locator("#live-log")).to_contain_text("detection.created")
    # a robot streams two frames of the door: the live table shows it, its rate and its estimate
    robot = httpx.post(f"{base}/api/robots", json={"name": "test-bot", "map_id": map_id,
                                                   "target_door_id": door["id"]}).json()
    frame = np.load(io.BytesIO(scenario.moved_capture_npz(sample, np.asarray(after["spec"]["X_WD"]))))
    arrays = {k: frame[k] for k in frame.files}
    buf = io.BytesIO()
    np.savez(buf, **{k: (v[0] if k in ("color", "depth", "X_WC") else v) for k, v in arrays.items()})
    from websockets.sync.client import connect

    with connect(f"ws://{base.removeprefix('http://')}/api/robots/{robot['id']}/stream?door_id={door['id']}",
                 max_size=None) as ws:
        for _ in range(2):
            ws.send(buf.getvalue())
            reply = json.loads(ws.recv(timeout=60))
            assert reply["type"] == "result", reply
        row = page.locator(f"#live-robots tr[data-robot-id='{robot['id']}']")
        expect(row).to_contain_text("test-bot", timeout=10_000)
        expect(row).to_contain_text("streaming")
        expect(row).to_contain_text("p_WH")
        expect(row.locator(".fps")).not_to_have_text("— Hz")
    assert wait_scene(scene, lambda: "/live/cloud" in scene.node_names())
    page.screenshot(path=str(out_dir / "05-live.png"))
    assert not errors, f"page errors: {errors}"
    (out_dir / "api-state.json").write_text(json.dumps({"door": after, "plan": built, "detection": detection},
                                                       indent=1, default=str))
