"""Take the console's screenshots (not a test): the real app as `doorkit serve --demo` runs it (the office map,
its doors, the simulated robot streaming, the demo's simulated captures), at 1500x950.

    .venv/bin/python tests/web/screenshot.py [--out docs/img]

Writes console-editor.png (Map & doors), console.png (Plan: 2D map + viser 3D view, a plan built from
the demo robot's pose), console-detect.png (Detections: Detect on the preselected demo capture) and
console-live.png (Live: the robot's frame with the detection, depth, plots).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import CHROMIUM, CHROMIUM_ARGS, REPO, free_port  # noqa: E402


def start_app(data_dir: Path):
    import uvicorn

    from app.core.config import Settings
    from app.main import create_app

    port, viser_port = free_port(), free_port()
    base = f"http://127.0.0.1:{port}"
    settings = Settings(data_dir=data_dir, viser_enabled=True, viser_host="127.0.0.1", viser_port=viser_port,
                        demo=True, demo_rate_hz=1.0, api_token=None, base_url=base)
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    for _ in range(600):
        try:
            if len(httpx.get(f"{base}/api/captures", timeout=1).json()) >= 5:
                return server, base, app
        except (httpx.HTTPError, ValueError):
            pass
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
        ids = {d["name"]: d["id"] for d in httpx.get(f"{base}/api/doors").json()}
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(f"{base}/")
            page.wait_for_selector("body[data-ready='1']")
            page.click(f"#door-list li[data-door-id='{ids['office-n1']}']")
            page.wait_for_timeout(500)
            page.screenshot(path=str(out / "console-editor.png"))
            page.click("#tabs button[data-tab=plan]")
            frame = page.frame_locator("#viser-frame")
            frame.locator("canvas").first.wait_for(timeout=120_000)  # software WebGL: its first frames are slow
            page.wait_for_timeout(5000)
            page.click(f"#plan-door-list li[data-door-id='{ids['office-n1']}']", timeout=120_000)
            page.click("#build-plan", timeout=120_000)  # from the demo robot's pose (preselected)
            page.wait_for_selector("#plan-result[data-outcome]", timeout=120_000)
            page.wait_for_timeout(3000)
            # viser's "software WebGL" notice is true here (no GPU) but noise in a screenshot
            viser_frame = next(f for f in page.frames if f.url.startswith(app.state.services.viser_scene.url))
            viser_frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
            app.state.services.viser_scene.set_time(3.0)  # the 3D view at the same instant as the 2D one
            page.fill("#plan-t", "3.0")
            page.dispatch_event("#plan-t", "input")
            page.wait_for_timeout(2500)
            page.screenshot(path=str(out / "console.png"))
            page.click("#tabs button[data-tab=detect]", timeout=120_000)
            page.wait_for_timeout(1000)
            page.click("#detect-form button[type=submit]", timeout=120_000)
            page.wait_for_selector("#detect-msg[data-outcome]", timeout=120_000)
            page.wait_for_selector("#rgb-canvas[data-has-box]", timeout=60_000)
            page.wait_for_timeout(1000)
            page.screenshot(path=str(out / "console-detect.png"))
            page.click("#tabs button[data-tab=live]", timeout=120_000)
            page.wait_for_function("() => Number(document.getElementById('plot-fps').dataset.points || 0) >= 8",
                                   timeout=120_000)
            page.wait_for_selector("#live-rgb[data-found='1']", timeout=60_000)
            page.wait_for_timeout(1500)
            page.screenshot(path=str(out / "console-live.png"))
            browser.close()
        server.should_exit = True
        time.sleep(1)
    print(f"wrote {', '.join(str(out / n) for n in ('console-editor.png', 'console.png', 'console-detect.png', 'console-live.png'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
