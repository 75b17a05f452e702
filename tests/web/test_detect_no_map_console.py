"""Detect without a map, in Chromium against the real app: the Detections tab runs a detection on a simulated
capture with no door (the learned detector boxes the handle), lists it under "Without a map" with its grasp
point, handle type and σ, shows it without a prior; Apply refuses it until a door is picked, then writes it
into that door. The 3D view draws the estimate alone."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

import scenario
from conftest import open_console, wait_for_scene
from pipeline.io.capture import capture_to_bytes
from pipeline.io.door_spec import door_spec_to_dict

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def page(app_server, browser):
    page, errors = open_console(app_server, browser, "/#detect")
    yield page, errors
    page.close()


def test_detect_without_a_map_in_the_console(app_server, page, out_dir):
    page, errors = page
    base = app_server["base"]
    scene = app_server["app"].state.services.viser_scene
    sample = scenario.sim_sample()
    truth = sample.truth
    capture = httpx.post(f"{base}/api/captures", files=scenario.npz_file(
        capture_to_bytes(sample.capture, compressed=False), "no-map.npz")).json()
    # the capture.created event refreshes the capture select
    expect(page.locator(f"#detect-form [name=capture_id] option[value='{capture['id']}']")).to_have_count(
        1, timeout=10_000)
    page.select_option("#detect-form [name=capture_id]", str(capture["id"]))
    expect(page.locator("#no-map-title")).to_have_text(f"(capture #{capture['id']})")
    expect(page.locator("#no-map-list")).to_contain_text("none yet for this capture")

    page.click("#detect-no-map")
    expect(page.locator("#detect-msg")).to_contain_text("without a map: handle found", timeout=60_000)
    listed = httpx.get(f"{base}/api/detections", params={"capture_id": capture["id"], "has_door": "false"}).json()
    assert len(listed) == 1
    det = listed[0]
    est = det["estimate"]
    assert det["found"] and det["door_id"] is None and det["prior_X_WH"] is None and det["door_version"] is None
    assert np.linalg.norm(np.asarray(est["p_WH"]) - truth.p_WH) < 0.02  # within 2 cm of the simulated handle

    # its row under "Without a map": found, grasp point, handle type, σ
    row = page.locator(f"#no-map-list li[data-detection-id='{det['id']}']")
    expect(row).to_have_class("selected")
    expect(row.locator(".found")).to_have_text(f"#{det['id']} found")
    expect(row.locator(".grasp")).to_have_text("(" + ", ".join(f"{v:.3f}" for v in est["p_WH"]) + ") m")
    expect(row.locator(".handle-type")).to_have_text(truth.handle_type)
    expect(row.locator(".sigma")).to_have_text(f"σ {1000 * est['sigma_p_m']:.1f} mm")
    assert row.locator("a.mcap").get_attribute("href") == f"/api/detections/{det['id']}/recording.mcap"
    # the detail pane: the estimate, no prior
    expect(page.locator("#detection-door")).to_contain_text("without a map")
    expect(page.locator("#sigma-mm")).to_have_text(f"{1000 * est['sigma_p_m']:.1f} mm")
    expect(page.locator("#distance-mm")).to_have_text("— mm")
    # where the box came from and how sure the no-map ranking is (the API's estimate JSON)
    assert est["box_source"] and 0.0 < est["confidence"] <= 1.0 and est["box_score"] == est["confidence"]
    expect(page.locator("#box-source")).to_have_text(f"{est['box_source']} / {est['box_score']:.2f}")
    expect(page.locator("#confidence")).to_have_text(f"{est['confidence']:.2f}")
    expect(page.locator("#estimate-vs-prior")).to_contain_text(", ".join(f"{v:.4f}" for v in est["p_WH"]))
    expect(page.locator("#rgb-canvas")).to_have_attribute("data-has-box", "1", timeout=20_000)
    assert page.get_attribute("#rgb-canvas", "data-cluster-source") == "cluster"
    expect(page.locator("#apply-msg")).to_contain_text("without a map")
    # the 3D view: the estimate alone (no prior to draw)
    assert wait_for_scene(scene, lambda: "/estimate/handle" in scene.node_names() and np.allclose(
        scene.server.scene.get_handle_by_name("/estimate/handle").position, est["p_WH"], atol=1e-6), 10.0)
    assert "/estimate/prior" not in scene.node_names()
    page.screenshot(path=str(out_dir / "06-detection-no-map.png"))

    # Apply with no door picked: refused in the page, nothing written
    page.evaluate("() => { document.querySelector('#detect-form [name=door_id]').value = ''; }")
    page.click("#apply-detection")
    expect(page.locator("#apply-msg")).to_contain_text("pick the door to write it into")
    # then into a door picked in the form (on the map the console shows, so it is in the Door select)
    map_id = page.evaluate("() => window.doorkitConsole.state.mapId")
    door = httpx.post(f"{base}/api/doors", json={"map_id": map_id, "spec": {
        **door_spec_to_dict(sample.prior), "name": "no-map-target"}}).json()
    expect(page.locator(f"#detect-form [name=door_id] option[value='{door['id']}']")).to_have_count(1, timeout=10_000)
    page.select_option("#detect-form [name=door_id]", str(door["id"]))
    page.click(f"#no-map-list li[data-detection-id='{det['id']}']")
    page.select_option("#apply-target", "handle")
    page.click("#apply-detection")
    expect(page.locator("#apply-msg")).to_contain_text(f"door {door['id']} now at version 2", timeout=10_000)
    after = httpx.get(f"{base}/api/doors/{door['id']}").json()
    np.testing.assert_allclose(after["X_WH"][truth.face], est["X_WH"], atol=1e-6)
    record = httpx.get(f"{base}/api/detections/{det['id']}").json()
    assert record["applied_door_id"] == door["id"] and record["applied_door_version"] == 2
    expect(row).to_contain_text(f"applied to door {door['id']}")
    # the door goes again: the later tests of this session share the app and its map
    assert httpx.delete(f"{base}/api/doors/{door['id']}", headers={"If-Match": '"2"'}).status_code == 204
    assert httpx.get(f"{base}/api/detections/{det['id']}").json()["applied_door_id"] is None  # SET NULL

    # a capture with no handle in it (a bare wall): not found, and the row says why
    wall = httpx.post(f"{base}/api/captures", files=scenario.npz_file(_wall_npz(), "wall.npz")).json()
    expect(page.locator(f"#detect-form [name=capture_id] option[value='{wall['id']}']")).to_have_count(
        1, timeout=10_000)
    page.select_option("#detect-form [name=capture_id]", str(wall["id"]))
    page.click("#detect-no-map")
    expect(page.locator("#detect-msg")).to_contain_text("without a map: not found", timeout=60_000)
    missed = httpx.get(f"{base}/api/detections", params={"capture_id": wall["id"]}).json()[-1]
    assert not missed["found"] and missed["door_id"] is None
    missed_row = page.locator(f"#no-map-list li[data-detection-id='{missed['id']}']")
    expect(missed_row.locator(".found")).to_have_text(f"#{missed['id']} not found")
    expect(missed_row.locator(".reason")).to_have_text(missed["reason"])
    expect(page.locator(f"#no-map-list li[data-detection-id='{det['id']}']")).to_have_count(0)  # another capture's
    assert not errors, f"page errors: {errors}"


def _wall_npz() -> bytes:
    """A flat wall 1.5 m in front of the camera, random colours: nothing for the detector to box."""
    rng = np.random.default_rng(4)
    width, height = 160, 120
    arrays = {"color": rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8),
              "depth": np.full((1, height, width), 1500, np.uint16),
              "K": np.array([[150.0, 0, (width - 1) / 2], [0, 150.0, (height - 1) / 2], [0, 0, 1]]),
              "depth_scale": np.float64(0.001), "X_WC": np.eye(4)[None]}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()
