"""The console at first use and at work (issue 28), in Chromium against `doorkit serve --demo` itself (a
subprocess: the office map, six doors, the simulated robot streaming at 2 Hz, the demo's simulated
captures; the server's body limit set low, 8 MB, to see a file refused before it is sent):

- first click: the form shows no errors until touched or saved; the Plan tab's Robot list has the demo
  robot and a plan is built from where it stands; the map pane is whole at 1500x950; Detect and Detect
  without a map work on the preselected demo capture;
- uploads: an .npz (progress, then selected), a refused file (the API's reason beside its name, the page
  still works), a colour + 16-bit depth PNG pair with its intrinsics, an MCAP recording, a file over
  the limit refused before any request; a live frame kept as a capture;
- the live view: the robot's frame with the detection drawn, its depth, the time plots;
- outcomes: one helper, one colour per kind, on every tab.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from conftest import REPO, free_port

MAX_UPLOAD_MB = 8.0  # above a demo frame (1280x720: 4.6 MB over the robot socket, whose limit it is too)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`doorkit serve --demo` as a user starts it (no 3D view: its software WebGL costs ~15 s here)."""
    data = tmp_path_factory.mktemp("demo-data")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(REPO), DOORKIT_MAX_UPLOAD_MB=str(MAX_UPLOAD_MB))
    env.pop("DOORKIT_API_TOKEN", None)
    log = open(data / "serve.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--demo", "--demo-rate", "2", "--no-viser",
                             "--port", str(port), "--data-dir", str(data), "--log-level", "warning"],
                            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert proc.poll() is None, (data / "serve.log").read_text()
            try:
                if len(httpx.get(f"{base}/api/captures", timeout=2).json()) >= 5:
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.3)
        else:
            pytest.fail("the demo did not list its captures in 120 s")
        yield {"base": base, "data": data}
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def open_page(browser, demo, path="/"):
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" and "Failed to load resource" not in m.text
            else None)
    page.goto(demo["base"] + path)
    page.wait_for_selector("body[data-ready='1']", timeout=20_000)
    return page, errors


def wait_until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def test_demo_works_on_the_first_click(demo, browser, out_dir):
    base = demo["base"]
    page, errors = open_page(browser, demo)
    # ---- the new-door form: invalid (no hinge, no width) but quiet until touched or saved
    assert page.evaluate("() => window.doorkitConsole.currentSpec().errors.length") >= 1
    expect(page.locator("#door-errors li")).to_have_count(0)
    expect(page.locator("#door-save")).to_be_enabled()
    posted = []
    page.on("request", lambda r: posted.append(r.url) if r.method == "POST" and "/api/doors" in r.url else None)
    page.click("#door-save")  # pressed: now it says why, and sends nothing
    expect(page.locator("#door-errors li").first).to_be_visible()
    assert posted == []
    page.click("#door-new")
    expect(page.locator("#door-errors li")).to_have_count(0)
    page.fill("#door-form [name=width]", "0.1")  # touched: the errors show as the user types
    expect(page.locator("#door-errors")).to_contain_text("width: 0.1 m outside the plausible range")

    # ---- Plan: the demo robot is preselected; the plan starts where it stands
    robot = httpx.get(f"{base}/api/robots").json()[0]
    doors = {d["name"]: d for d in httpx.get(f"{base}/api/doors").json()}
    page.click("#tabs button[data-tab=plan]")
    expect(page.locator("#plan-form [name=robot_id]")).to_have_value(str(robot["id"]))
    side = page.locator("#tab-plan aside").bounding_box()
    pane = page.locator("#plan-canvas").bounding_box()
    assert pane["x"] >= side["x"] + side["width"] - 1 and pane["x"] + pane["width"] <= 1500 and pane["width"] > 300
    whole_map_inside = """() => { const v = window.doorkitConsole.planView(); const W = v.canvas.width, H = v.canvas.height;
      return [[0, 0], [v.image.width, v.image.height]].every(([u, q]) => { const [x, y] = v.imageToScreen([u, q]);
        return x >= -1 && y >= -1 && x <= W + 1 && y <= H + 1; }); }"""
    page.wait_for_function("() => window.doorkitConsole.planView().image && window.doorkitConsole.planView().canvas.width > 300")
    assert page.evaluate(whole_map_inside), "the map pane cuts the map"
    page.click(f"#plan-door-list li[data-door-id='{doors['office-n1']['id']}']")
    page.click("#build-plan")
    expect(page.locator("#plan-result[data-outcome]")).to_be_visible(timeout=90_000)
    plan = httpx.get(f"{base}/api/plans", params={"door_id": doors["office-n1"]["id"]}).json()[-1]
    assert plan["robot_id"] == robot["id"]  # no "base_start_xytheta: required" 422: the robot's pose was used
    kind = "passed" if plan["status"] == "ok" else "refused"
    expect(page.locator(f"#plan-result.outcome-{kind}")).to_be_visible()
    if plan["status"] == "ok":
        assert page.evaluate(whole_map_inside), "a plan across the map cut the map"
    page.screenshot(path=str(out_dir / "first-use-plan.png"))

    # ---- Detections: a demo capture of a mapped door is selected, and its door: Detect, then without a map
    page.click("#tabs button[data-tab=detect]")
    captures = httpx.get(f"{base}/api/captures").json()
    assert len(captures) >= 5 and sum(c["map_id"] is None for c in captures) == 1
    assert {c["name"].split()[2] for c in captures if c["map_id"] is not None} >= {"lever", "knob", "pull_bar", "push_bar"}
    newest = captures[-1]
    expect(page.locator("#detect-form [name=capture_id]")).to_have_value(str(newest["id"]))
    door_name = newest["name"].split()[1]
    expect(page.locator("#detect-form [name=door_id]")).to_have_value(str(doors[door_name]["id"]))
    page.click("#detect-form button[type=submit]")
    expect(page.locator("#detect-msg[data-outcome=passed]")).to_contain_text("handle found", timeout=60_000)
    expect(page.locator("#rgb-canvas[data-has-box='1']")).to_be_attached(timeout=20_000)
    page.click("#detect-no-map")
    expect(page.locator("#detect-msg[data-outcome=passed]")).to_contain_text("without a map: handle found", timeout=60_000)
    unmapped = next(c for c in captures if c["map_id"] is None)
    page.select_option("#detect-form [name=capture_id]", str(unmapped["id"]))
    page.click("#detect-no-map")
    # the message above already says "without a map" (the mapped capture's): wait for this capture's detection
    deadline = time.monotonic() + 60
    while not (stored := httpx.get(f"{base}/api/detections",
                                   params={"capture_id": unmapped["id"], "has_door": "false"}).json()):
        assert time.monotonic() < deadline, "no detection of the capture on no map within 60 s"
        time.sleep(0.3)
    assert stored[-1]["found"], stored[-1]
    expect(page.locator("#detect-msg[data-outcome=passed]")).to_contain_text("without a map: handle found")
    assert errors == []
    page.close()


def _npz_bytes(width=64, height=48, seed=0) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    np.savez(buf, color=rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8),
             depth=rng.integers(500, 3000, (1, height, width), dtype=np.uint16), depth_scale=np.float64(0.001),
             K=np.array([[50.0, 0, (width - 1) / 2], [0, 50.0, (height - 1) / 2], [0, 0, 1]]))
    return buf.getvalue()


def _write_mcap(root: Path) -> Path:
    """A ROS 2 recording in MCAP (rosbags' own writer): colour rgb8, aligned depth 16UC1, camera_info."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    rng = np.random.default_rng(5)
    w, h = 32, 24

    def header(t_ns):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                                        frame_id="camera")

    def image(t_ns, arr, enc):
        return T["sensor_msgs/msg/Image"](header=header(t_ns), height=h, width=w, encoding=enc, is_bigendian=0,
                                          step=w * (3 if enc == "rgb8" else 2),
                                          data=np.ascontiguousarray(arr).view(np.uint8).reshape(-1))

    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    K = np.array([30.0, 0, 15.5, 0, 30.0, 11.5, 0, 0, 1])
    info = T["sensor_msgs/msg/CameraInfo"](header=header(10**9), height=h, width=w, distortion_model="plumb_bob",
                                           d=np.zeros(5), k=K, r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0,
                                           binning_y=0, roi=roi)
    path = root / "rec"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c_color = writer.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_depth = writer.add_connection("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_info = writer.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        writer.write(c_info, 10**9, ts.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
        for i in range(2):
            t = 10**9 + i * 33_000_000
            color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            depth = rng.integers(500, 3000, (h, w), dtype=np.uint16)
            writer.write(c_color, t, ts.serialize_cdr(image(t, color, "rgb8"), "sensor_msgs/msg/Image"))
            writer.write(c_depth, t + 2_000_000, ts.serialize_cdr(image(t + 2_000_000, depth, "16UC1"),
                                                                  "sensor_msgs/msg/Image"))
    return next(path.glob("*.mcap"))


def _uploaded_row(page, name):
    return page.locator(f"#upload-list li[data-file='{name}']").first


def test_uploads_in_the_browser(demo, browser, tmp_path):
    base = demo["base"]
    page, errors = open_page(browser, demo, "/#detect")
    expect(page.locator("#upload-limit")).to_have_text(f"{MAX_UPLOAD_MB:.1f} MB")
    sel = "#detect-form [name=capture_id]"
    # ---- an .npz: progress, stored, selected
    (tmp_path / "wall.npz").write_bytes(_npz_bytes())
    page.set_input_files("#capture-file", str(tmp_path / "wall.npz"))
    row = _uploaded_row(page, "wall.npz")
    expect(row).to_have_attribute("data-outcome", "passed", timeout=30_000)
    new = httpx.get(f"{base}/api/captures").json()[-1]
    assert new["name"] == "wall.npz" and new["width"] == 64
    assert int(row.get_attribute("data-progress-events")) >= 1
    assert row.locator("progress").evaluate("p => p.value") == 1
    expect(page.locator(sel)).to_have_value(str(new["id"]))
    # ---- refused by the API: its reason beside the file's name; the page goes on working
    bad = _npz_bytes()
    data = dict(np.load(io.BytesIO(bad)))
    data["depth"] = data["depth"].astype(np.float32)
    buf = io.BytesIO()
    np.savez(buf, **data)
    (tmp_path / "float-depth.npz").write_bytes(buf.getvalue())
    n_before = len(httpx.get(f"{base}/api/captures").json())
    page.set_input_files("#capture-file", str(tmp_path / "float-depth.npz"))
    row = _uploaded_row(page, "float-depth.npz")
    expect(row).to_have_attribute("data-outcome", "refused", timeout=30_000)
    reason = httpx.post(f"{base}/api/captures", files={"file": ("x.npz", buf.getvalue())}).json()["detail"]
    expect(row.locator(".status")).to_contain_text("(422)")
    expect(row.locator(".status")).to_contain_text(reason)
    assert len(httpx.get(f"{base}/api/captures").json()) == n_before
    expect(page.locator(sel)).to_have_value(str(new["id"]))  # the selection stays
    # ---- a colour PNG + 16-bit depth PNG + intrinsics .json, dropped together
    rng = np.random.default_rng(3)
    cv2.imwrite(str(tmp_path / "c.png"), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "d.png"), rng.integers(500, 3000, (48, 64), dtype=np.uint16))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5, "depth_scale": 0.001}))
    page.set_input_files("#capture-file", [str(tmp_path / n) for n in ("d.png", "c.png", "k.json")])
    row = _uploaded_row(page, "c.png + d.png")
    expect(row).to_have_attribute("data-outcome", "passed", timeout=30_000)
    png = httpx.get(f"{base}/api/captures").json()[-1]
    assert png["source"] == "png" and png["K"][0][0] == 50.0
    expect(page.locator(sel)).to_have_value(str(png["id"]))
    # ---- an MCAP recording: topics read, suggested, imported
    mcap = _write_mcap(tmp_path)
    page.set_input_files("#capture-file", str(mcap))
    expect(page.locator("#bag-pair")).to_be_visible(timeout=30_000)
    expect(page.locator("#bag-pair [name=depth_topic]")).to_have_value("/camera/aligned_depth_to_color/image_raw")
    page.click("#bag-upload")
    expect(page.locator(f"#upload-list li[data-file='{mcap.name}'][data-outcome=passed]")).to_be_visible(timeout=30_000)
    bag = httpx.get(f"{base}/api/captures").json()[-1]
    assert bag["source"] == "rosbag" and bag["n_frames"] == 2
    expect(page.locator(sel)).to_have_value(str(bag["id"]))
    # ---- over the server's limit: refused here, nothing sent
    big = tmp_path / "big.npz"
    big.write_bytes(b"\0" * int((MAX_UPLOAD_MB + 0.5) * 2**20))
    sent = []
    page.on("request", lambda r: sent.append(r.url) if r.method == "POST" else None)
    page.set_input_files("#capture-file", str(big))
    row = _uploaded_row(page, "big.npz")
    expect(row).to_have_attribute("data-outcome", "refused")
    expect(row.locator(".status")).to_contain_text(f"over the server's upload limit of {MAX_UPLOAD_MB:.1f} MB")
    page.wait_for_timeout(300)
    assert sent == []
    # ---- the streaming robot's latest frame, kept with one click
    robot = httpx.get(f"{base}/api/robots").json()[0]
    expect(page.locator("#keep-robot")).to_have_value(str(robot["id"]))
    page.click("#keep-frame")
    expect(page.locator("#keep-msg[data-outcome=passed]")).to_be_visible(timeout=20_000)
    kept = httpx.get(f"{base}/api/captures").json()[-1]
    assert kept["source"] == "live" and kept["robot_id"] == robot["id"] and kept["n_frames"] == 1 and kept["has_pose"]
    expect(page.locator(sel)).to_have_value(str(kept["id"]))
    assert errors == []
    page.close()


def test_keep_frame_of_a_robot_that_never_streamed_is_a_404(demo):
    base = demo["base"]
    robot = httpx.post(f"{base}/api/robots", json={"name": "idle"}).json()
    r = httpx.post(f"{base}/api/robots/{robot['id']}/captures", json={})
    assert r.status_code == 404 and r.json()["field"] == "robot_id"
    assert httpx.get(f"{base}/api/robots/{robot['id']}/latest").status_code == 404
    assert httpx.get(f"{base}/api/robots/{robot['id']}/depth.png").status_code == 404
    httpx.delete(f"{base}/api/robots/{robot['id']}")


def test_live_view_shows_pictures_and_plots(demo, browser, out_dir):
    base = demo["base"]
    robot = httpx.get(f"{base}/api/robots").json()[0]
    page, errors = open_page(browser, demo, "/#live")
    expect(page.locator(f"#live-robots tr[data-robot-id='{robot['id']}'].selected")).to_be_visible(timeout=30_000)
    # the picture of a processed frame: seq advances, the detection drawn over it, as /latest has it
    rgb = page.locator("#live-rgb")
    expect(rgb).to_have_attribute("data-seq", re.compile(r"\d+"), timeout=30_000)
    first = int(rgb.get_attribute("data-seq"))
    wait_until(lambda: int(rgb.get_attribute("data-seq") or 0) > first + 1, 30, "newer frames drawn")
    latest = httpx.get(f"{base}/api/robots/{robot['id']}/latest").json()
    assert latest["estimate"]["found"], latest
    assert len(latest["estimate"]["cluster_uv"]) > 0
    width = latest["image_size"][0]
    wait_until(lambda: rgb.get_attribute("data-found") == "1" and rgb.get_attribute("data-has-box") == "1"
               and int(rgb.get_attribute("data-cluster-pixels")) > 0, 20, "a found estimate drawn")
    # depth beside it: not blank, coloured
    depth_pixels = page.evaluate("""() => { const c = document.getElementById('live-depth');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let lit = 0, hue = new Set();
      for (let i = 0; i < d.length; i += 4 * 97) { if (d[i] + d[i + 1] + d[i + 2] > 30) lit++; hue.add(d[i] >> 5 << 6 | d[i + 1] >> 5 << 3 | d[i + 2] >> 5); }
      return { lit, colours: hue.size, w: c.width }; }""")
    assert depth_pixels["w"] == width and depth_pixels["lit"] > 100 and depth_pixels["colours"] > 8, depth_pixels
    # plots: samples of the offset to the prior, σ, frame rate, replans
    for plot in ("plot-move", "plot-sigma", "plot-fps", "plot-replans"):
        wait_until(lambda p=plot: int(page.locator(f"#{p}").get_attribute("data-points") or 0) >= 3, 20, f"{plot} samples")
    # the frame kept from here
    page.click("#live-keep")
    expect(page.locator("#live-keep-msg[data-outcome=passed]")).to_be_visible(timeout=20_000)
    assert httpx.get(f"{base}/api/captures").json()[-1]["source"] == "live"
    page.screenshot(path=str(out_dir / "first-use-live.png"))
    assert errors == []
    page.close()


OUTCOME_CASES = {
    "passed": {"status": "finished", "success": True, "time_to_open_s": 13.24, "peak_force_n": 23.4,
               "result": {"after_open": ""}},
    "stopped": {"status": "finished", "success": True, "time_to_open_s": 17.4, "peak_force_n": 61.0,
                "result": {"after_open": "hand force over the limit (90 N)"}},
    "failed": {"status": "finished", "success": False, "cause": "stalled: the leaf does not follow", "peak_force_n": 61.0,
               "result": {"after_open": "", "stopped_phase": "swing"}},
    "locked": {"status": "finished", "success": False, "peak_force_n": 52.0,
               "cause": "locked: the handle turned twice and the leaf did not give (peak 52 N)",
               "result": {"outcome": "locked", "after_open": "", "locked": True, "retries": [["unlatch", "x"]]}},
    "refused": {"status": "error", "message": "the plan was deleted"},
    "pending": {"status": "running", "progress": 0.5},
}


def test_outcomes_in_plain_colours(module_page):
    """One helper (web/js/outcome.js) says what happened and gives it one colour, the same on every tab."""
    base = {"id": 4, "mode": "prior", "seed": 1, "progress": 0.0, "message": "", "cause": "", "time_to_open_s": None,
            "peak_force_n": None, "success": None, "result": None}
    module_page.evaluate("""() => { if (!document.querySelector('link[href="/css/console.css"]')) {
      const l = document.createElement('link'); l.rel = 'stylesheet'; l.href = '/css/console.css'; document.head.appendChild(l); } }""")
    module_page.wait_for_function("() => [...document.styleSheets].some((s) => (s.href || '').endsWith('console.css'))")
    colours = {}
    for kind, trial in OUTCOME_CASES.items():
        got = module_page.evaluate("""async (t) => { const m = await import('/js/outcome.js');
          const o = m.trialOutcome(t); const el = document.createElement('div'); document.body.appendChild(el);
          m.showOutcome(el, o); const cs = getComputedStyle(el); const b = getComputedStyle(el.querySelector('.badge'));
          const r = { kind: o.kind, label: o.label, text: o.text, cls: el.className, bg: cs.backgroundColor, badge: b.backgroundColor };
          el.remove(); return r; }""", {**base, **trial})
        assert got["kind"] == kind and f"outcome-{kind}" in got["cls"], got
        colours[kind] = (got["bg"], got["badge"])
        if kind == "stopped":  # opened, but it stopped letting go: said, and not green
            assert got["label"] == "Opened, then stopped"
            assert got["text"] == ("Opened in 17.4 s, then stopped while letting go: hand force over the limit (90 N)"
                                   " · peak hand force 61 N (prior, seed 1)")
            assert " ok" not in f" {got['cls']}"
        if kind == "locked":  # the robot's own verdict, in its own colour and words
            assert got["label"] == "Locked"
            assert got["text"].startswith("Locked: the robot tried the handle twice and reported the door locked")
    assert len({bg for bg, _ in colours.values()}) == 6 and len({b for _, b in colours.values()}) == 6, colours
    # plans and detections take the same kinds (and so the same colours)
    kinds = module_page.evaluate("""async () => { const m = await import('/js/outcome.js'); return [
      m.planOutcome({ id: 1, status: 'ok', n_waypoints: 9, duration_s: 3 }).kind,
      m.planOutcome({ id: 2, status: 'refused', reason: 'base: collides with wall' }).kind,
      m.detectionOutcome({ id: 3, found: true }).kind, m.detectionOutcome({ id: 4, found: false, reason: 'no plane' }).kind,
      m.refusedOutcome('No plan', 422, 'x').kind]; }""")
    assert kinds == ["passed", "refused", "passed", "failed", "refused"]


def test_the_3d_view_shows_the_live_frame_on_the_camera_frustum(app_server):
    """A live.frame in the primary worker carries its colour frame; the 3D view puts it on a frustum at the
    camera's pose, with the detection drawn in as the Live tab draws it (app/viz/live_camera.py)."""
    from app.viz.live_camera import LIVE_CAMERA_NODE, detection_picture
    from conftest import wait_for_scene
    from pipeline.geometry.se3 import rotation_to_quat_wxyz

    scene = app_server["app"].state.services.viser_scene
    W, H = 640, 360
    K = np.array([[455.0, 0, 319.5], [0, 455.0, 179.5], [0, 0, 1]])
    X_WC = np.array([[0.0, 0, 1, 1.0], [-1, 0, 0, 2.0], [0, -1, 0, 1.2], [0, 0, 0, 1]])  # looking along +x_W
    color = np.full((H, W, 3), 90, np.uint8)
    p_WH = [2.0, 2.0, 1.2]  # 1 m straight ahead: the image centre
    prior = np.eye(4)
    prior[:3, 3] = [2.0, 1.9, 1.2]  # 10 cm to the camera's right... of W's -y: image right
    uv = np.array([[100 + i, 50] for i in range(40)], dtype=float)
    estimate = {"found": True, "p_WH": p_WH, "box_xyxy": [80, 30, 200, 90], "cluster_uv": uv}
    picture = detection_picture(color, estimate, X_WC, K, prior)
    s = picture.shape[1] / W
    assert picture.shape == (round(H * s), 320, 3)
    assert tuple(picture[round(50 * s), round(120 * s)]) == (255, 0, 220)  # a handle point, magenta
    assert tuple(picture[round(30 * s), round(140 * s)]) == (255, 212, 0)  # the box's top edge, yellow
    assert tuple(picture[round(179.5 * s), round(319.5 * s)]) == (255, 32, 32)  # the estimate, red, at the centre
    u_prior = 319.5 + 455.0 * 0.1 / 1.0
    assert tuple(picture[round(179.5 * s), round(u_prior * s)]) == (42, 123, 255)  # the prior, blue, to its right
    event = {"robot_id": 99, "seq": 1, "color": color, "X_WC": X_WC.tolist(), "K": K.tolist(),
             "estimate": dict(estimate, cluster_uv=uv), "prior_X_WH": prior.tolist(),
             "points_W": np.zeros((0, 3), np.float32), "colors": np.zeros((0, 3), np.uint8)}

    def our_frustum():
        # viser registers the handle before it sets the handle's image; and the node shows the newest frame of
        # any robot (another test's robot may still stream into this shared server): wait for ours, image set
        handle = scene.server.scene.get_handle_by_name(LIVE_CAMERA_NODE)
        ours = (handle is not None and getattr(handle, "image", None) is not None
                and np.allclose(handle.position, X_WC[:3, 3]))
        return handle if ours else None

    deadline = time.monotonic() + 30
    node = None
    while node is None:  # sent again if another robot's frame replaced ours before it was read
        assert time.monotonic() < deadline, "the live frustum never showed this frame"
        scene.on_event("live.frame", event)
        wait_for_scene(scene, lambda: our_frustum() is not None, 2.0)
        node = our_frustum()
    np.testing.assert_allclose(node.position, X_WC[:3, 3])
    np.testing.assert_allclose(np.abs(node.wxyz), np.abs(rotation_to_quat_wxyz(X_WC[:3, :3])), atol=1e-9)
    assert node.image is not None and node.image.shape[1] == 320
    assert abs(node.fov - 2 * np.arctan2(H / 2, K[1, 1])) < 1e-9 and abs(node.aspect - W / H) < 1e-9
