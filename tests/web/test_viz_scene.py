"""The viser 3D view, checked from the server side (scene nodes exist and update as the app's events
arrive) and in Chromium (the viser page renders a WebGL canvas with something on it)."""

from __future__ import annotations

import io
import json
import time
from functools import partial

import httpx
import numpy as np
import pytest
from PIL import Image

from app.services import events
from app.viz import shapes
from app.viz.camera import door_points_W
from conftest import REPO, wait_for_scene
from viser_wire import ViserWireClient
from pipeline.geometry.se3 import invert, quat_wxyz_to_rotation, rot_z, rotation_to_quat_wxyz

pytestmark = pytest.mark.browser

OFFICE = REPO / "maps" / "office"


settle = partial(wait_for_scene, timeout_s=15.0)


@pytest.fixture(scope="module")
def scene_and_door(app_server):
    """The app's own scene, with the office map and one door put in through the REST API."""
    base = app_server["base"]
    scene = app_server["app"].state.services.viser_scene
    maps = httpx.get(f"{base}/api/maps").json()
    if maps:
        map_id = maps[0]["id"]
    else:
        files = {"yaml": open(OFFICE / "office.yaml", "rb"), "image": open(OFFICE / "office.pgm", "rb"),
                 "walls": open(OFFICE / "walls.json", "rb")}
        map_id = httpx.post(f"{base}/api/maps", files=files).json()["id"]
    spec = json.loads((OFFICE / "doors" / "office-s1.json").read_text())
    door = httpx.post(f"{base}/api/doors", json={"map_id": map_id, "spec": spec}).json()
    assert settle(scene, lambda: f"/doors/{door['id']}/swing/leaf" in scene.node_names())
    return scene, door, base


def _door_cloud(n: int, seed: int, X_WD: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A door-plane cloud (n, 3) in W, 0.9 x 2.1 m, with a few mm of noise, and colours."""
    rng = np.random.default_rng(seed)
    p_D = np.column_stack([rng.uniform(0, 0.9, n), rng.normal(0, 0.002, n), rng.uniform(0, 2.1, n)])
    return p_D @ X_WD[:3, :3].T + X_WD[:3, 3], rng.integers(0, 255, (n, 3), dtype=np.uint8)


def test_viser_page_renders_a_canvas(app_server, browser, scene_and_door, out_dir):
    scene, door, base = scene_and_door
    # the console picked the door: every 3D view frames it, from outside the walls, before anyone connects
    robot_xy = (np.asarray(door["spec"]["X_WD"]) @ [0.45, 1.2, 0.0, 1.0])[:2]
    r = httpx.post(f"{base}/api/doors/{door['id']}/focus", json={"from_xy": robot_xy.tolist()})
    assert r.status_code == 202, r.text
    assert httpx.post(f"{base}/api/doors/999999/focus").status_code == 404
    assert httpx.post(f"{base}/api/doors/{door['id']}/focus", json={"from_xy": [1.0]}).status_code == 422
    assert settle(scene, lambda: scene.camera_pose is not None
                  and np.allclose(scene.camera_pose.look_at, door_points_W(door["spec"]).mean(axis=0), atol=0.6))
    pose = scene.camera_pose
    assert pose.clear and not scene._walls.inside(pose.eye[None])[0]
    assert scene._walls.sight_is_clear(pose.eye, pose.look_at)
    assert float((pose.eye - np.asarray(door["spec"]["X_WD"])[:3, 3]) @ np.asarray(door["spec"]["X_WD"])[:3, 1]) > 0
    # clouds other tests left are hidden meanwhile: software WebGL draws 300 k points slowly
    hidden = [h for h in (scene.server.scene.get_handle_by_name(n) for n in ("/capture", "/live")) if h is not None]
    for h in hidden:
        h.visible = False
    page = browser.new_page(viewport={"width": 900, "height": 600})
    page.goto(f"http://127.0.0.1:{app_server['viser_port']}/")
    canvas = page.locator("canvas").first
    canvas.wait_for(state="visible", timeout=30_000)
    size = canvas.bounding_box()
    assert size["width"] > 300 and size["height"] > 200
    assert page.evaluate("() => !!document.querySelector('canvas').getContext('webgl2')")
    # the browser's own camera (what it reports back) is where the view was framed, not viser's default
    def browser_camera():
        clients = list(scene.server.get_clients().values())
        try:
            return (np.asarray(clients[-1].camera.position), np.asarray(clients[-1].camera.look_at)) if clients else None
        except AssertionError:  # no camera report yet
            return None

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (
            (cam := browser_camera()) is not None and np.allclose(cam[0], pose.eye, atol=0.05)):
        time.sleep(0.2)
    cam = browser_camera()
    assert cam is not None and np.allclose(cam[0], pose.eye, atol=0.05) and np.allclose(cam[1], pose.look_at, atol=0.05)
    page.wait_for_timeout(1000)
    png = page.screenshot(path=str(out_dir / "viser-scene.png"))
    page.close()
    for h in hidden:
        h.visible = True
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    assert pixels.std() > 10  # floor, walls, doors drawn: not a blank page


def test_scene_nodes_follow_the_events(scene_and_door):
    scene, door, _ = scene_and_door
    X_WD = np.asarray(door["spec"]["X_WD"])
    names = set(scene.node_names())
    assert {"/map/floor", "/map/walls", f"/doors/{door['id']}/hinge", f"/doors/{door['id']}/arc",
            f"/doors/{door['id']}/swing/handles/py", f"/doors/{door['id']}/swing/handles/ny"} <= names

    # a capture: sent once, downsampled to <= 200 k points, float16 since the cloud is compact
    sends = scene.counters["cloud_sends"]
    points_W, colors = _door_cloud(300_000, 0, X_WD)
    events.publish("capture.created", {"capture_id": 991, "points_W": points_W, "colors": colors})
    assert settle(scene, lambda: scene.counters["cloud_sends"] == sends + 1)
    cloud = scene.server.scene.get_handle_by_name("/capture/cloud")
    assert cloud.points.shape == (200_000, 3) and cloud.points.dtype == np.float16 and cloud.precision == "float16"
    kept_W = cloud.points.astype(np.float64) + cloud.position
    # every displayed point is within float16's rounding of an input point (the plane: |y_D| small)
    y_D = (kept_W - X_WD[:3, 3]) @ X_WD[:3, 1]
    assert np.max(np.abs(y_D)) < 0.002 * 5 + 0.002
    first = cloud.points.copy()

    # the estimate: handle frames, and the cloud re-tinted with the plane, the cluster highlighted
    X_WH_prior = X_WD @ np.asarray(door["spec"]["handles"][0]["X_DH"])
    X_WH_est = X_WH_prior.copy()
    X_WH_est[:3, 3] += [0.004, -0.003, 0.002]
    handle_pts = X_WH_est[:3, 3] + np.random.default_rng(1).normal(0, 0.01, (500, 3))
    n_W = X_WD[:3, 1]
    plane_W = [*n_W, -float(n_W @ X_WD[:3, 3])]
    both = np.vstack([points_W[:1000], handle_pts + n_W * 0.05])
    both_colors = np.vstack([colors[:1000], np.full((500, 3), 128, np.uint8)])
    events.publish("capture.created", {"capture_id": 992, "points_W": both, "colors": both_colors})
    estimate = {"found": True, "X_WH": X_WH_est.tolist(), "p_WH": X_WH_est[:3, 3].tolist(), "plane_W": plane_W,
                "sigma_p_m": 0.003}
    events.publish("detection.created", {"detection_id": 7, "door_id": door["id"], "capture_id": 992,
                                         "estimate": estimate, "prior_X_WH": X_WH_prior.tolist()})
    assert settle(scene, lambda: {"/estimate/handle", "/estimate/prior", "/capture/cluster"} <= set(scene.node_names()))
    np.testing.assert_allclose(scene.server.scene.get_handle_by_name("/estimate/handle").position, X_WH_est[:3, 3])
    np.testing.assert_allclose(scene.server.scene.get_handle_by_name("/estimate/prior").position, X_WH_prior[:3, 3])
    cloud = scene.server.scene.get_handle_by_name("/capture/cloud")
    assert cloud.points.shape[0] == 1500 and not np.array_equal(cloud.points[:10], first[:10])
    on_plane = np.abs((cloud.points.astype(np.float64) + cloud.position) @ n_W + plane_W[3]) < 0.012
    tinted = np.asarray(cloud.colors[on_plane], dtype=float)
    raw = np.asarray(both_colors[:1000][on_plane[:1000]], dtype=float)
    assert np.allclose(tinted[: len(raw)], 0.45 * raw + 0.55 * np.array([70, 130, 255]), atol=1.0)
    assert scene.server.scene.get_handle_by_name("/capture/cluster").points.shape[0] > 100

    # with the detector's own cluster points in the event, exactly those are highlighted
    exact = (handle_pts[:37] + n_W * 0.05).astype(np.float32)
    sends = scene.counters["cloud_sends"]
    events.publish("detection.created", {"detection_id": 8, "door_id": door["id"], "capture_id": 992,
                                         "estimate": estimate, "prior_X_WH": X_WH_prior.tolist(),
                                         "cluster_points_W": exact})
    assert settle(scene, lambda: scene.counters["cloud_sends"] == sends + 1)
    node = scene.server.scene.get_handle_by_name("/capture/cluster")
    np.testing.assert_allclose(node.points.astype(np.float64) + node.position, exact, atol=2e-3)

    # live frames replace the live cloud in place (the >= 10 Hz path), 100 k points
    updates = scene.counters["live_updates"]
    for seed in (2, 3):
        pts, cols = _door_cloud(100_000, seed, X_WD)
        events.publish("live.frame", {"robot_id": 1, "seq": seed, "points_W": pts, "colors": cols})
        assert settle(scene, lambda: scene.counters["live_updates"] > updates)
        updates = scene.counters["live_updates"]
        live = scene.server.scene.get_handle_by_name("/live/cloud")
        np.testing.assert_allclose(live.points.astype(np.float64).mean(axis=0) + live.position, pts.mean(axis=0),
                                   atol=1e-3)


def test_door_less_detection_draws_the_estimate_without_a_prior(scene_and_door):
    """A detection made without a door (no map) has no prior: the estimate is drawn, the last detection's
    prior frame and offset line go (they belonged to another detection), nothing fails."""
    scene, door, _ = scene_and_door
    X_WD = np.asarray(door["spec"]["X_WD"])
    X_WH_prior = X_WD @ np.asarray(door["spec"]["handles"][0]["X_DH"])
    first = {"found": True, "X_WH": X_WH_prior.tolist(), "p_WH": X_WH_prior[:3, 3].tolist(), "sigma_p_m": 0.003}
    events.publish("detection.created", {"detection_id": 21, "door_id": door["id"], "capture_id": None,
                                         "estimate": first, "prior_X_WH": X_WH_prior.tolist()})
    assert settle(scene, lambda: {"/estimate/prior", "/estimate/offset"} <= set(scene.node_names()))
    X_WH = X_WH_prior.copy()
    X_WH[:3, 3] += [0.3, 0.0, 0.1]
    estimate = {"found": True, "X_WH": X_WH.tolist(), "p_WH": X_WH[:3, 3].tolist(), "sigma_p_m": 0.004,
                "handle_type": "flush"}
    events.publish("detection.created", {"detection_id": 22, "door_id": None, "capture_id": None, "estimate": estimate,
                                         "prior_X_WH": None, "cluster_points_W": None, "distance_m": None,
                                         "angle_rad": None})

    def drawn():
        handle = scene.server.scene.get_handle_by_name("/estimate/handle")
        return handle is not None and np.allclose(handle.position, X_WH[:3, 3]) and not any(
            n.startswith(("/estimate/prior", "/estimate/offset")) for n in scene.node_names())

    assert settle(scene, drawn), scene.node_names()
    assert "/estimate/handle/sigma" in scene.node_names()


def test_plan_timeline_animates_the_robot(scene_and_door):
    scene, door, base = scene_and_door
    office = httpx.get(f"{base}/api/doors/{door['id']}").json()
    X_WD = np.asarray(office["spec"]["X_WD"])
    start = X_WD[:3, 3] + X_WD[:3, :3] @ np.array([0.45, 1.2, 0.0])  # 1.2 m in front of the +y face
    response = httpx.post(f"{base}/api/doors/{door['id']}/plans", timeout=120,
                          json={"base_start_xytheta": [float(start[0]), float(start[1]), -np.pi / 2]})
    assert response.status_code == 201, response.text
    plan = response.json()
    assert settle(scene, lambda: scene._plan is not None and scene._plan["id"] == str(plan["id"]))
    assert plan["status"] == "ok", f"the planner refused the office door from 1.2 m in front: {plan['reason']}"
    waypoints = plan["result"]["waypoints"]
    assert "/plan/base_path" in scene.node_names() and "/plan/ee_path" in scene.node_names()
    path = scene.server.scene.get_handle_by_name("/plan/base_path").points
    assert path.shape == (len(waypoints) - 1, 2, 3)
    assert scene._time_slider.max == pytest.approx(waypoints[-1]["t"])
    assert scene._urdf is not None, f"the robot URDF did not load: {scene._robot_note}"
    robot = scene.server.scene.get_handle_by_name("/robot")
    np.testing.assert_allclose(robot.position[:2], waypoints[0]["base_xytheta"][:2], atol=1e-6)
    # scrub: the robot sits where the plan has it at t
    t_mid = waypoints[-1]["t"] / 2
    scene.set_time(t_mid)
    base_mid, _, _ = shapes.interpolate_plan(waypoints, t_mid)
    np.testing.assert_allclose(robot.position[:2], base_mid[:2], atol=1e-6)
    assert scene._time_slider.value == pytest.approx(round(t_mid, 2))
    # the drawn robot is the planned one: URDF forward kinematics at (M, a) puts the hand at X_WE
    from pipeline.robot.model import load_default_robot

    ee_frame = load_default_robot().ee_frame
    for k in (0, len(waypoints) // 2, len(waypoints) - 1):
        scene.set_time(waypoints[k]["t"])
        X_WM = np.eye(4)
        X_WM[:3, :3] = quat_wxyz_to_rotation(np.asarray(robot.wxyz))
        X_WM[:3, 3] = robot.position
        X_ME = scene._urdf._urdf.get_transform(ee_frame, scene._urdf._urdf.base_link)
        np.testing.assert_allclose((X_WM @ X_ME)[:3, 3], np.asarray(waypoints[k]["X_WE"])[:3, 3], atol=2e-3)
    # the leaf turns about the hinge by the plan's door angle (cw: negative about D's +z)
    t_end = waypoints[-1]["t"]
    scene.set_time(t_end)
    opening = waypoints[-1]["door_angle_rad"]
    assert opening > 0.3
    sign = 1.0 if office["spec"]["swing"] == "ccw" else -1.0
    np.testing.assert_allclose(scene.server.scene.get_handle_by_name(f"/doors/{door['id']}/swing").wxyz,
                               rotation_to_quat_wxyz(rot_z(sign * opening)), atol=1e-9)
    # the console's scrubber (POST .../cursor -> plan.cursor) moves the 3D robot too, even when
    # another plan is on display (the scene then fetches this one from the API)
    scene.show_plan("other", {"waypoints": waypoints[:2], "ok": True})
    t_q = waypoints[-1]["t"] / 4
    moves = scene.counters["cursor_moves"]
    cursor = httpx.post(f"{base}/api/plans/{plan['id']}/cursor", json={"t_s": t_q})
    assert cursor.status_code == 202, cursor.text
    assert settle(scene, lambda: scene.counters["cursor_moves"] == moves + 1)
    # (the slider's 0.01 s step may round the time the robot is shown at)
    assert scene._plan["id"] == str(plan["id"]) and scene.plan_time == pytest.approx(t_q, abs=0.006)
    np.testing.assert_allclose(robot.position[:2], shapes.interpolate_plan(waypoints, scene.plan_time)[0][:2],
                               atol=1e-6)
    assert scene._time_slider.value == pytest.approx(round(t_q, 2))
    # play runs the clock forward; pause stops it: once pause() returns, later ticks of the play loop
    # leave the clock where it is
    scene.set_time(0.0)
    scene.play()
    assert settle(scene, lambda: scene.plan_time > 0.1), "play did not move the clock"
    scene.pause()
    t_paused, ticks = scene.plan_time, scene.counters["play_ticks"]
    assert not scene.playing and t_paused < waypoints[-1]["t"]
    assert settle(scene, lambda: scene.counters["play_ticks"] >= ticks + 5)
    assert scene.plan_time == t_paused


def _door_at(base: str, door_id: int, version: int, timeout_s: float = 15.0) -> dict:
    """The door once it reaches ``version`` (the viewer's write runs on viser's threads)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        door = httpx.get(f"{base}/api/doors/{door_id}").json()
        if door["version"] >= version:
            return door
        time.sleep(0.05)
    return door


def test_dragging_a_door_writes_through_the_api(app_server, scene_and_door):
    """A viewer of the viser port (its websocket, as the browser speaks it) ticks "Drag doors / handles",
    drags its own door gizmo and lets go: the door is written through the API (open writes here)."""
    scene, door, base = scene_and_door
    current = httpx.get(f"{base}/api/doors/{door['id']}").json()
    viewer = ViserWireClient(app_server["viser_port"])
    try:
        viewer.set_gui("Drag doors / handles", value=True)
        gizmo_name = f"/gizmos/door_{door['id']}"
        gizmo = viewer.transform_controls(gizmo_name)
        assert gizmo is not None and gizmo["owner"] != ""  # this viewer's own, not the shared scene's
        X_WD = np.asarray(current["spec"]["X_WD"])
        moved = X_WD.copy()
        moved[:3, :3] = rot_z(0.05) @ X_WD[:3, :3]
        moved[:2, 3] += [0.03, -0.02]
        moved[2, 3] = 0.07  # a drag off the floor is put back on it
        viewer.drag(gizmo_name, rotation_to_quat_wxyz(moved[:3, :3]), moved[:3, 3], gizmo["owner"])
        after = _door_at(base, door["id"], current["version"] + 1)
        assert after["version"] == current["version"] + 1
        expected = moved.copy()
        expected[2, 3] = 0.0
        np.testing.assert_allclose(np.asarray(after["spec"]["X_WD"]), expected, atol=1e-6)
        assert "saved" in scene.editors()[int(gizmo["owner"])]["status"]

        # a stale version is refused (409)
        stale = scene.write_door_spec(str(door["id"]), after["spec"], current["version"], None)
        assert stale["ok"] is False and stale["status"] == 409
        # dragging a handle writes X_DH = X_WD^-1 X_WH
        X_WH_new = np.asarray(after["spec"]["X_WD"]) @ np.asarray(after["spec"]["handles"][0]["X_DH"])
        X_WH_new[2, 3] += 0.02
        face = after["spec"]["handles"][0]["face"]
        handle_name = f"/gizmos/handle_{door['id']}_{'py' if face == '+y' else 'ny'}"
        assert viewer.transform_controls(handle_name) is not None
        assert settle(scene, lambda: scene._doors[str(door["id"])]["version"] == after["version"])
        viewer.drag(handle_name, rotation_to_quat_wxyz(X_WH_new[:3, :3]), X_WH_new[:3, 3], gizmo["owner"])
        final = _door_at(base, door["id"], after["version"] + 1)
        h = next(x for x in final["spec"]["handles"] if x["face"] == face)
        np.testing.assert_allclose(np.asarray(h["X_DH"]), invert(np.asarray(final["spec"]["X_WD"])) @ X_WH_new,
                                   atol=1e-6)
        assert settle(scene, lambda: f"saved (version {final['version']})"
                      in scene.editors()[int(gizmo["owner"])]["status"])
    finally:
        viewer.close()


def test_events_from_another_worker_draw_with_the_cloud_fetched_from_the_api(scene_and_door):
    """What the PostgreSQL bus delivers from another service worker: the arrays only as {shape, dtype}.
    The capture's cloud is fetched from the API (the capture is in the shared database); a live frame
    without its cloud moves nothing it cannot draw and breaks nothing."""
    scene, door, base = scene_and_door
    rng = np.random.default_rng(5)
    h, w = 48, 64
    K = np.array([[60.0, 0, (w - 1) / 2], [0, 60.0, (h - 1) / 2], [0, 0, 1]])
    X_WC = np.eye(4)
    X_WC[:3, 3] = [1.0, 2.0, 1.2]
    buf = io.BytesIO()
    np.savez(buf, color=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth=np.full((h, w), 1500, np.uint16),
             K=K, depth_scale=np.float64(0.001), X_WC=X_WC)
    capture = httpx.post(f"{base}/api/captures", files={"file": ("c.npz", buf.getvalue())}).json()
    stored = httpx.get(f"{base}/api/captures/{capture['id']}/cloud?format=json").json()
    assert len(stored["points_W"]) > 1000

    sends = scene.counters["cloud_sends"]
    events.deliver("capture.created", events.jsonable({"capture_id": capture["id"],
                                                       "points_W": np.zeros((len(stored["points_W"]), 3), np.float32),
                                                       "colors": np.zeros((len(stored["points_W"]), 3), np.uint8)}))
    assert settle(scene, lambda: scene.counters["cloud_sends"] == sends + 1)
    cloud = scene.server.scene.get_handle_by_name("/capture/cloud")
    assert cloud.points.shape[0] == len(stored["points_W"])
    np.testing.assert_allclose((cloud.points.astype(np.float64) + cloud.position).mean(axis=0),
                               np.mean(stored["points_W"], axis=0), atol=5e-3)

    live_before = scene.server.scene.get_handle_by_name("/live/cloud")
    before = None if live_before is None else live_before.points.copy()
    events.deliver("live.frame", events.jsonable({"robot_id": 1, "seq": 99, "points_W": np.zeros((500, 3), np.float32),
                                                  "colors": np.zeros((500, 3), np.uint8), "X_WC": X_WC}))
    scene.wait_idle(2.0)
    after = scene.server.scene.get_handle_by_name("/live/cloud")
    assert (before is None and after is None) or np.array_equal(after.points, before)  # no cloud: the old one stays
