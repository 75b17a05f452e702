"""Take the README's console screenshots (not a test): the real app on a free port with the sample
office map and its doors, a plan built through the console, the 3D view beside it.

    .venv/bin/python tests/web/screenshot.py [--out docs/img]

Writes console.png (plan preview: 2D map + viser 3D view) and console-editor.png (map editor).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import CHROMIUM, CHROMIUM_ARGS, REPO, free_port  # noqa: E402

OFFICE = REPO / "maps" / "office"


def start_app(data_dir: Path):
    import uvicorn

    from app.core.config import Settings
    from app.main import create_app

    port, viser_port = free_port(), free_port()
    base = f"http://127.0.0.1:{port}"
    settings = Settings(data_dir=data_dir, viser_enabled=True, viser_host="127.0.0.1", viser_port=viser_port,
                        demo=False, api_token=None, base_url=base)
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    for _ in range(300):
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                return server, base, app
        except httpx.HTTPError:
            time.sleep(0.2)
    raise RuntimeError("app did not start")


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=str(REPO / "docs" / "img"))
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        server, base, app = start_app(Path(tmp))
        files = {"yaml": open(OFFICE / "office.yaml", "rb"), "image": open(OFFICE / "office.pgm", "rb"),
                 "walls": open(OFFICE / "walls.json", "rb")}
        map_id = httpx.post(f"{base}/api/maps", files=files).json()["id"]
        ids = {}
        for path in sorted((OFFICE / "doors").glob("*.json")):
            spec = json.loads(path.read_text())
            ids[spec["name"]] = httpx.post(f"{base}/api/doors", json={"map_id": map_id, "spec": spec}).json()["id"]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 900})
            page.goto(f"{base}/")
            page.wait_for_selector("body[data-ready='1']")
            page.click(f"#door-list li[data-door-id='{ids['office-n1']}']")
            page.wait_for_timeout(500)
            page.screenshot(path=str(out / "console-editor.png"))
            page.click("#tabs button[data-tab=plan]")
            page.click(f"#plan-door-list li[data-door-id='{ids['office-n1']}']")
            for name, value in (("x", 1.9), ("y", 7.3), ("theta_deg", -90)):
                page.fill(f"#plan-form [name={name}]", str(value))
            page.click("#build-plan")
            page.wait_for_selector("#plan-result.ok, #plan-result.refused", timeout=120_000)
            frame = page.frame_locator("#viser-frame")
            frame.locator("canvas").first.wait_for(timeout=60_000)
            page.wait_for_timeout(3000)
            # viser's "software WebGL" notice is true here (no GPU) but noise in a screenshot
            viser_frame = next(f for f in page.frames if f.url.startswith(app.state.services.viser_scene.url))
            viser_frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
            app.state.services.viser_scene.set_time(3.0)  # the 3D view at the same instant as the 2D one
            page.fill("#plan-t", "3.0")
            page.dispatch_event("#plan-t", "input")
            page.wait_for_timeout(2500)
            page.screenshot(path=str(out / "console.png"))
            browser.close()
        server.should_exit = True
        time.sleep(1)
    print(f"wrote {out / 'console.png'} and {out / 'console-editor.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
