"""Execute in simulation, end to end: in Chromium the Plan panel runs a built plan in physics; the trial's
telemetry (robot state messages) moves the robot and the leaf in the viser scene while it runs; the outcome
shows in the Plan panel as the API has it; Replay in 3D plays the stored record back with the leaf at the
recorded angle and the handle turned; a record folder plays back the way ``doorkit serve --trial`` hands
it over."""

from __future__ import annotations

import argparse
import json
import time

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from app.services import events
from app.viz.shapes import base_pose_to_X_WM
from app.viz.trial_playback import TRIAL_DOOR_ID, sample_at
from conftest import REPO, open_console, wait_for_scene
from pipeline.geometry.se3 import quat_wxyz_to_rotation, rot_z, rotation_to_quat_wxyz

pytestmark = pytest.mark.browser

OFFICE = REPO / "maps" / "office"
START = (1.975, 4.5, 90.0)  # x [m], y [m], θ [deg]: in the corridor, facing office-n1's -y face
SEED = 1  # (tests/app/test_api_trials.py: this plan opens the door with this seed's draws)


def _door_on_the_scene_map(base: str, scene) -> dict:
    maps = httpx.get(f"{base}/api/maps").json()
    if not maps:
        files = {"yaml": open(OFFICE / "office.yaml", "rb"), "image": open(OFFICE / "office.pgm", "rb"),
                 "walls": open(OFFICE / "walls.json", "rb")}
        maps = [httpx.post(f"{base}/api/maps", files=files).json()]
    map_id = scene._map_id if scene._map_id is not None else maps[0]["id"]
    spec = dict(json.loads((OFFICE / "doors" / "office-n1.json").read_text()), name="sim-door")
    door = httpx.post(f"{base}/api/doors", json={"map_id": map_id, "spec": spec}).json()
    assert wait_for_scene(scene, lambda: f"/doors/{door['id']}/swing/leaf" in scene.node_names(), 15.0)
    return door


def _leaf_quat(spec: dict, angle: float) -> np.ndarray:
    return rotation_to_quat_wxyz(rot_z((1.0 if spec["swing"] == "ccw" else -1.0) * angle))


def _same_rotation(q1, q2, tol: float = 1e-6) -> bool:
    return bool(np.allclose(quat_wxyz_to_rotation(np.asarray(q1)), quat_wxyz_to_rotation(np.asarray(q2)), atol=tol))


@pytest.fixture(scope="module")
def page(app_server, browser):
    page, errors = open_console(app_server, browser, "/#plan", console_errors=False)
    yield page
    page.close()
    assert not errors, errors


def test_execute_in_simulation_streams_shows_the_outcome_and_replays(app_server, page, out_dir):
    base = app_server["base"]
    scene = app_server["app"].state.services.viser_scene
    door = _door_on_the_scene_map(base, scene)
    page.reload()
    page.wait_for_selector("body[data-ready='1']", timeout=20_000)
    page.click("#tabs button[data-tab=plan]")
    for name, value in zip(("x", "y", "theta_deg"), START):
        page.fill(f"#plan-form [name={name}]", str(value))
    page.select_option("#plan-form [name=face]", "-y")
    page.click(f"#plan-door-list li[data-door-id='{door['id']}']")
    # picking the door frames it in the 3D view, from the typed start's side, outside the walls
    assert wait_for_scene(scene, lambda: scene.camera_pose is not None and np.allclose(
        scene.camera_pose.look_at[:2], (np.asarray(door["spec"]["X_WD"]) @ [0.45, 0, 0, 1])[:2], atol=0.3), 10.0)
    assert scene.camera_pose.eye[1] < 6.0 and not scene._walls.inside(scene.camera_pose.eye[None])[0]
    expect(page.locator("#trial-box")).to_be_hidden()
    page.click("#build-plan")
    expect(page.locator("#plan-result.ok")).to_be_visible(timeout=60_000)
    plan = httpx.get(f"{base}/api/plans", params={"door_id": door["id"]}).json()[-1]
    expect(page.locator("#trial-box")).to_be_visible()

    samples: list[dict] = []
    seen_in_scene = {"robot": 0, "leaf": 0}
    robot_node = scene.server.scene.get_handle_by_name("/robot")
    swing = scene.server.scene.get_handle_by_name(f"/doors/{door['id']}/swing")

    def on_event(kind, p):
        if kind == "robot.state" and p.get("trial_id") is not None:
            samples.append(p)

    unsubscribe = events.subscribe(on_event)
    try:
        page.select_option("#trial-form [name=mode]", "prior")
        page.fill("#trial-form [name=seed]", str(SEED))
        page.click("#run-trial")
        expect(page.locator("#trial-result[data-status=running]")).to_be_visible(timeout=30_000)
        expect(page.locator("#trial-result")).to_contain_text("running in simulation")
        # while it runs, the scene shows the streamed samples: the robot at a streamed base pose, the leaf
        # at a streamed angle (checked against every sample so far: the view may be a sample behind)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and page.locator("#trial-result[data-status=running]").count():
            scene.wait_idle(1.0)
            streamed = list(samples)
            if streamed and robot_node is not None:
                bases = np.array([np.asarray(s["M"])[:2, 3] for s in streamed])
                if np.min(np.linalg.norm(bases - np.asarray(robot_node.position)[:2], axis=1)) < 1e-6:
                    seen_in_scene["robot"] += 1
                angles = [s["door"]["leaf_angle_rad"] for s in streamed if s["door"]["leaf_angle_rad"] > 0.05]
                if any(_same_rotation(swing.wxyz, _leaf_quat(door["spec"], a)) for a in angles):
                    seen_in_scene["leaf"] += 1
            time.sleep(0.3)
        expect(page.locator("#trial-result[data-status=finished]")).to_be_visible(timeout=60_000)
    finally:
        unsubscribe()
    trial = httpx.get(f"{base}/api/trials", params={"plan_id": plan["id"]}).json()[-1]
    assert trial["status"] == "finished" and trial["success"], trial
    assert seen_in_scene["robot"] > 0 and seen_in_scene["leaf"] > 0, seen_in_scene
    assert scene.trial_view.counters["live_samples"] > 0
    # the outcome, in the Plan panel as the API has it
    after = trial["result"]["after_open"]  # opened, then stopped letting go: said so, in amber, not green
    opened = f"Opened in {trial['time_to_open_s']:.1f} s"
    expect(page.locator(f"#trial-result.outcome-{'stopped' if after else 'passed'} .outcome")).to_have_text(
        (f"{opened}, then stopped while letting go: {after}" if after else opened)
        + f" · peak hand force {trial['peak_force_n']:.0f} N (prior, seed {SEED})")
    # after the last sample the scene stands where the trial ended
    last = samples[-1]
    p_last = np.asarray(last["M"])[:2, 3]
    # both, since the leaf may already rest where the last sample has it while the view is a sample behind
    assert wait_for_scene(scene, lambda: _same_rotation(swing.wxyz, _leaf_quat(door["spec"], last["door"]["leaf_angle_rad"]))
                          and np.allclose(robot_node.position[:2], p_last, atol=1e-9), 5.0)
    np.testing.assert_allclose(robot_node.position[:2], p_last, atol=1e-9)
    assert "opened" in scene.trial_view.markdown.content
    row = page.locator(f"#trial-list li[data-trial-id='{trial['id']}']")
    expect(row.locator("a.mcap")).to_have_attribute("href", f"/api/trials/{trial['id']}/recording.mcap")
    page.screenshot(path=str(out_dir / "05-trial-outcome.png"))

    # Replay in 3D: the stored record, its own door at the recorded leaf angle and handle turn
    loads = scene.trial_view.counters["loads"]
    row.locator("button.replay").click()
    assert wait_for_scene(scene, lambda: scene.trial_view.counters["loads"] == loads + 1, 30.0)
    view = scene.trial_view
    record = view.record
    assert len(record) > 100 and view.door_id == TRIAL_DOOR_ID and view.face == "-y"
    stored_door = scene.server.scene.get_handle_by_name(f"/doors/{door['id']}")
    assert stored_door.visible is False  # the record's door stands in its place
    k = int(np.argmax(record.arrays["leaf_angle_rad"]))
    t_open = float(record.arrays["t_s"][k])
    for t in (t_open, t_open - 0.013, float(record.arrays["t_s"][-1]) / 3):
        view.set_time(t)
        now = sample_at(record.arrays, t)
        leaf = scene.server.scene.get_handle_by_name(f"/doors/{TRIAL_DOOR_ID}/swing")
        assert _same_rotation(leaf.wxyz, _leaf_quat(record.meta["door"], float(now["leaf_angle_rad"])), 1e-9)
        X_WM = base_pose_to_X_WM(now["base_xytheta"])
        # viser keeps a node's pose when the new one is within np.allclose of it (rtol 1e-5: 0.05 mm
        # at 5 m), so two times 13 ms apart at a standstill may show the same pose
        np.testing.assert_allclose(robot_node.position, X_WM[:3, 3], rtol=1e-5, atol=1e-8)
        from pipeline.io.door_spec import parse_door_spec
        from pipeline.planning.door_plan import handle_pose_D

        handle = parse_door_spec(record.meta["door"]).handle_on("-y")
        node = scene.server.scene.get_handle_by_name(f"/doors/{TRIAL_DOOR_ID}/swing/handles/ny")
        X_DH = handle_pose_D(handle, turn_rad=float(now["handle_position"]))
        # 10 µm: on a lever 0.4 mrad past its rest the drawn grip point sat 2 µm off handle_pose_D's,
        # the same no-op of viser's setters as above (a wrong turn or face would be off by millimetres)
        np.testing.assert_allclose(node.position, X_DH[:3, 3], atol=1e-5)
        assert _same_rotation(node.wxyz, rotation_to_quat_wxyz(X_DH[:3, :3]), 1e-4)
    assert float(np.rad2deg(record.arrays["leaf_angle_rad"][k])) >= trial["result"]["success_angle_deg"]
    assert "phase **" in view.markdown.content and "hand force" in view.markdown.content
    view.set_time(0.0)
    view.play()
    assert wait_for_scene(scene, lambda: view.time_s > 0.3, 15.0), "play did not move the trial clock"
    view.pause()
    t_paused, ticks = view.time_s, view.counters["play_ticks"]
    assert not view.playing and t_paused < float(record.arrays["t_s"][-1])
    assert wait_for_scene(scene, lambda: view.counters["play_ticks"] >= ticks + 5, 15.0)
    assert view.time_s == t_paused  # paused: later ticks of the play loop leave the clock alone
    # a new trial streaming takes the view back: the record's door goes, the stored one returns
    view.show_live(dict(last, trial_id=trial["id"]))
    assert stored_door.visible is True and f"/doors/{TRIAL_DOOR_ID}" not in scene.node_names()

    # ---- a record folder (doorkit trial --out DIR) plays back as doorkit serve --trial DIR hands it over
    folder = app_server["data"] / "record-folder"
    folder.mkdir()
    (folder / "trial.npz").write_bytes(httpx.get(f"{base}/api/trials/{trial['id']}/record.npz").content)
    (folder / "trial.json").write_bytes(httpx.get(f"{base}/api/trials/{trial['id']}/record.json").content)
    from app import serve_cmd
    from pipeline.execution.record import load_record

    parser = argparse.ArgumentParser()
    serve_cmd.add_arguments(parser)
    assert serve_cmd.run(parser.parse_args(["--trial", str(app_server["data"] / "no-such-folder")])) == 2
    loads = view.counters["loads"]
    scene.on_event("trial.record", {"record": load_record(folder), "label": "record"})
    assert wait_for_scene(scene, lambda: view.counters["loads"] == loads + 1, 10.0)
    view.set_time(t_open)
    leaf = scene.server.scene.get_handle_by_name(f"/doors/{TRIAL_DOOR_ID}/swing")
    assert _same_rotation(leaf.wxyz, _leaf_quat(record.meta["door"], float(record.arrays["leaf_angle_rad"][k])), 1e-9)
    view.unload()


def test_a_replay_shows_what_the_robot_saw_in_the_console_and_the_3d_view(app_server, page, out_dir):
    """A perception trial's Replay in 3D: the console draws each look's image with the box and the true
    handle, the estimate beside the truth; the 3D view puts the believed camera's frustum with that image
    and the two grasp points there from the look on (app/viz/trial_frames.py)."""
    from app.viz.trial_frames import CAMERA_NODE, ESTIMATE_NODE, TRUE_CAMERA_NODE, TRUTH_NODE

    base = app_server["base"]
    scene = app_server["app"].state.services.viser_scene
    door = _door_on_the_scene_map(base, scene)
    start = [START[0], START[1], float(np.deg2rad(START[2]))]
    plan = httpx.post(f"{base}/api/doors/{door['id']}/plans", json={"face": "-y", "base_start_xytheta": start},
                      timeout=120).json()
    assert plan["status"] == "ok", plan["reason"]
    trial = httpx.post(f"{base}/api/plans/{plan['id']}/trials",
                       json={"mode": "perception", "seed": SEED, "detector": "prior"}).json()
    deadline = time.monotonic() + 240
    while trial["status"] in ("queued", "running") and time.monotonic() < deadline:
        time.sleep(0.3)
        trial = httpx.get(f"{base}/api/trials/{trial['id']}").json()
    assert trial["status"] == "finished" and trial["has_record"], trial["message"]
    frames = httpx.get(f"{base}/api/trials/{trial['id']}/frames").json()
    assert frames and frames[0]["found"]

    page.reload()
    page.wait_for_selector("body[data-ready='1']", timeout=20_000)
    page.click("#tabs button[data-tab=plan]")
    page.click(f"#plan-door-list li[data-door-id='{door['id']}']")
    page.click(f"#plan-list li[data-plan-id='{plan['id']}']")
    row = page.locator(f"#trial-list li[data-trial-id='{trial['id']}']")
    loads = scene.trial_view.counters["loads"]
    row.locator("button.replay").click()
    box = page.locator("#trial-frames")
    expect(box).to_have_attribute("data-frames", str(len(frames)), timeout=15_000)
    figures = box.locator("figure.trial-frame")
    expect(figures).to_have_count(len(frames))
    first = figures.nth(0)
    expect(first.locator("canvas")).to_have_attribute("data-drawn", "1")
    expect(first.locator(".frame-found")).to_have_text("found")
    expect(first.locator(".frame-error")).to_have_text(f"{frames[0]['error_mm']:.1f} mm")
    expect(first.locator(".frame-source")).to_contain_text("prior / 1.00")
    # on the canvas: the picture, the yellow box along its top edge, the green ring round the true handle
    x0, y0, x1, _ = frames[0]["box_xyxy"]
    u, v = frames[0]["uv_true"]
    pixels = first.locator("canvas").evaluate("""(c, p) => {
        const ctx = c.getContext("2d");
        const at = (x, y) => Array.from(ctx.getImageData(Math.round(x), Math.round(y), 1, 1).data.slice(0, 3));
        return {size: [c.width, c.height], edge: at((p.x0 + p.x1) / 2, p.y0), ring: at(p.u, p.v - 10)}; }""",
        {"x0": x0, "x1": x1, "y0": y0, "u": u, "v": v})
    assert pixels["size"] == [frames[0]["width"], frames[0]["height"]]
    assert pixels["edge"][0] > 200 and pixels["edge"][1] > 170 and pixels["edge"][2] < 90, pixels  # #ffd400
    assert pixels["ring"][1] > 150 and pixels["ring"][0] < 120 and pixels["ring"][2] < 120, pixels  # #20d040
    box.screenshot(path=str(out_dir / "06-trial-frames.png"))

    # the 3D view: no frustum before the first look; from it on, the believed camera with its picture
    assert wait_for_scene(scene, lambda: scene.trial_view.counters["loads"] == loads + 1, 30.0)
    view = scene.trial_view
    assert len(view.record.frames) == len(frames)
    view.set_time(frames[0]["t_s"] - 0.5)
    assert scene.server.scene.get_handle_by_name(CAMERA_NODE) is None
    view.set_time(frames[0]["t_s"] + 0.01)
    camera = scene.server.scene.get_handle_by_name(CAMERA_NODE)
    assert camera is not None and camera.image is not None and camera.image.shape == (180, 320, 3)
    np.testing.assert_allclose(camera.position, np.asarray(frames[0]["X_WC"])[:3, 3], atol=1e-6)
    assert _same_rotation(camera.wxyz, rotation_to_quat_wxyz(np.asarray(frames[0]["X_WC"])[:3, :3]), 1e-6)
    true_camera = scene.server.scene.get_handle_by_name(TRUE_CAMERA_NODE)
    np.testing.assert_allclose(true_camera.position, np.asarray(frames[0]["X_WC_true"])[:3, 3], atol=1e-6)
    for node, X in ((ESTIMATE_NODE, frames[0]["X_WH"]), (TRUTH_NODE, frames[0]["X_WH_true"])):
        np.testing.assert_allclose(scene.server.scene.get_handle_by_name(node).position, np.asarray(X)[:3, 3],
                                   atol=1e-6)
    assert f"estimate vs truth **{frames[0]['error_mm']:.1f} mm**" in view.markdown.content
    if len(frames) > 1:  # the later look replaces it
        view.set_time(frames[-1]["t_s"] + 0.01)
        np.testing.assert_allclose(scene.server.scene.get_handle_by_name(CAMERA_NODE).position,
                                   np.asarray(frames[-1]["X_WC"])[:3, 3], atol=1e-6)
    view.unload()
    assert not [n for n in scene.node_names() if n.startswith("/trial/frames")]


def test_the_outcome_line_says_what_happened(module_page):
    """The Plan panel's outcome line for each kind of end (web/js/trials.js outcomeText)."""
    def line(trial: dict) -> str:
        base = {"id": 4, "mode": "perception", "seed": 2, "progress": 0.5, "message": "", "cause": "",
                "time_to_open_s": None, "peak_force_n": None, "success": None, "result": None}
        return module_page.evaluate("async (t) => (await import('/js/trials.js')).outcomeText(t)", {**base, **trial})

    result = {"after_open": "", "stopped_phase": "swing", "max_leaf_angle_deg": 12.0, "success_angle_deg": 44.4}
    assert line({"status": "running"}) == "trial #4 running in simulation: 50 % (perception, seed 2) — watch the 3D view"
    assert line({"status": "finished", "success": True, "time_to_open_s": 13.24, "peak_force_n": 23.4,
                 "result": result}) == "Opened in 13.2 s · peak hand force 23 N (perception, seed 2)"
    # opened, but letting go stopped: not a clean pass, and the line says so first
    assert line({"status": "finished", "success": True, "time_to_open_s": 17.44, "peak_force_n": 90.2,
                 "result": dict(result, after_open="hand force over the limit (90 N)")}) == (
        "Opened in 17.4 s, then stopped while letting go: hand force over the limit (90 N) · peak hand force 90 N "
        "(perception, seed 2)")
    assert line({"status": "finished", "success": False, "cause": "stalled: the leaf does not follow",
                 "peak_force_n": 61.0, "result": result}) == (
        "Not opened: stalled: the leaf does not follow (stopped in swing) · peak hand force 61 N (perception, seed 2)")
    # the swing ended short of the success angle and the retreat then stopped: both are said
    cause = "hand force over the limit (114 N > 80 N)"
    short = dict(result, after_open=cause, stopped_phase="retreat", max_leaf_angle_deg=41.52)
    assert line({"status": "finished", "success": False, "cause": cause, "peak_force_n": 36.3, "result": short}) == (
        f"Not opened: the leaf reached 41.5° of 44.4° · peak hand force 36 N · letting go: {cause} (perception, seed 2)")
    assert line({"status": "error", "message": "the plan was deleted"}) == "trial #4 could not run: the plan was deleted"


def test_the_outcome_line_follows_the_trials_outcome(module_page):
    """With an outcome in the result (TrialResult.outcome), the line and its colour follow it: passed through
    green, opened but stopped amber (and why: never green), not opened red, locked its own (web/js/outcome.js)."""
    def got(trial: dict) -> dict:
        base = {"id": 4, "mode": "perception", "seed": 2, "progress": 1.0, "message": "", "cause": "",
                "time_to_open_s": None, "peak_force_n": 40.0, "success": None, "status": "finished"}
        return module_page.evaluate("async (t) => (await import('/js/outcome.js')).trialOutcome(t)", {**base, **trial})

    r = {"after_open": "", "stopped_phase": "", "retries": []}
    passed = got({"success": True, "time_to_open_s": 12.44, "result": dict(r, outcome="passed", passed=True)})
    assert (passed["kind"], passed["label"]) == ("passed", "Passed through")
    assert passed["text"] == "Passed through the door · opened in 12.4 s · peak hand force 40 N (perception, seed 2)"
    # opened, no pass asked: the opening's success, green
    assert got({"success": True, "time_to_open_s": 12.44, "result": dict(r, outcome="opened")})["kind"] == "passed"
    # opened, then letting go stopped, the trial still a success (no pass asked): amber, with why
    after = "hand force over the limit (90 N mean over 50 ms > 80 N)"
    stopped = got({"success": True, "time_to_open_s": 17.44, "peak_force_n": 90.2,
                   "result": dict(r, outcome="opened_stopped", after_open=after, stopped_phase="release")})
    assert (stopped["kind"], stopped["label"]) == ("stopped", "Opened, then stopped")
    assert stopped["text"] == f"Opened in 17.4 s, but stopped: {after} · peak hand force 90 N (perception, seed 2)"
    # opened, then the pass stopped (success is now the pass): amber, never "not opened"
    passing = got({"success": False, "time_to_open_s": 15.0, "cause": "robot touched the wall (base)",
                   "result": dict(r, outcome="opened_stopped", after_open="robot touched the wall (base)")})
    assert passing["kind"] == "stopped" and "but stopped: robot touched the wall (base)" in passing["text"]
    locked = got({"success": False, "cause": "locked: the handle turned twice and the leaf did not give (peak 52 N)",
                  "result": dict(r, outcome="locked", locked=True, retries=[["unlatch", "still latched"]])})
    assert (locked["kind"], locked["label"]) == ("locked", "Locked")
    assert locked["text"] == ("Locked: the robot tried the handle twice and reported the door locked · "
                              "peak hand force 40 N (perception, seed 2)")
    wrong = got({"success": False, "cause": "locked: the bar was pressed twice and the leaf did not give (peak 50 N)",
                 "result": dict(r, outcome="locked", locked=False, retries=[["swing", "x"]])})
    assert wrong["kind"] == "locked" and "reported the door locked — the door was not locked" in wrong["text"]
    failed = got({"success": False, "cause": "stalled: the leaf does not follow",
                  "result": dict(r, outcome="not_opened", stopped_phase="swing")})
    assert (failed["kind"], failed["text"]) == ("failed", "Not opened: stalled: the leaf does not follow "
                                                          "(stopped in swing) · peak hand force 40 N (perception, seed 2)")


def test_the_3d_views_panel_line_never_says_a_stop_after_the_opening_as_opened():
    """app/viz/trial_playback.outcome_text, the Trial panel's line, in the words of outcome_sentence."""
    from app.viz.trial_playback import outcome_text

    old = {"mode": "perception", "time_to_open_s": 17.44, "peak_force_n": 90.2, "after_open": "", "cause": "",
           "retries": [], "stopped_phase": ""}  # a result stored before outcomes existed
    line = outcome_text(dict(old, success=True, after_open="hand force over the limit (90 N)"))
    assert line.startswith("**opened, then stopped** (perception): opened in 17.4 s, then stopped: hand force")
    assert outcome_text(dict(old, success=False, cause="stalled", stopped_phase="swing")) == (
        "**failed** (perception): not opened: stalled (in swing)")
    assert outcome_text(dict(old, outcome="locked", success=False, locked=True, retries=[["unlatch", "x"]])).startswith(
        "**locked** (perception): locked: the robot tried the handle twice")
    assert outcome_text({}) == ""
