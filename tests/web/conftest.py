"""Fixtures for the browser tests: Debian's chromium through Playwright (sync API), a static server
for the console's pure modules, and the real app under uvicorn on a free loopback port."""

from __future__ import annotations

import contextlib
import functools
import http.server
import socket
import threading
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
WEB = REPO / "web"
OUT = REPO / "test-output" / "web"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def out_dir() -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    return OUT


@pytest.fixture(scope="session")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip("chromium not installed (scripts/system_deps.sh test installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def static_url():
    """web/ served as plain files (for the pure-module tests; no app needed)."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(WEB))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


@pytest.fixture(scope="session")
def module_page(browser, static_url):
    """A blank page on the static server, to import the console's modules in page.evaluate."""
    page = browser.new_page()
    page.goto(f"{static_url}/css/console.css")
    yield page
    page.close()


@contextlib.contextmanager
def running_app(data: Path, **fields):
    """The real app (SQLite in ``data``, viser on its own free port) under uvicorn in a thread of this
    process, so a test can look at the viser scene from the server side; ``fields``: more Settings."""
    import uvicorn

    from app.core.config import Settings
    from app.main import create_app

    port, viser_port = free_port(), free_port()
    base = f"http://127.0.0.1:{port}"
    fields = dict(dict(data_dir=data, viser_enabled=True, viser_host="127.0.0.1", viser_port=viser_port, demo=False,
                       api_token=None, demo_server_url=base), **fields)
    if "base_url" in Settings.model_fields:
        fields["base_url"] = base
    settings = Settings(**fields)
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn-test", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if not thread.is_alive():
            pytest.fail("app server thread exited during start-up")
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    else:
        server.should_exit = True
        pytest.fail("app did not answer /api/health in 60 s")
    try:
        yield {"base": base, "viser_port": viser_port, "data": data, "app": app, "settings": settings}
    finally:
        server.should_exit = True
        thread.join(timeout=15)


@pytest.fixture(scope="session")
def app_server(tmp_path_factory):
    """The real app with open writes (no token), for the console and 3D-view tests."""
    with running_app(tmp_path_factory.mktemp("doorkit-data")) as info:
        yield info


def wait_for_scene(scene, predicate, timeout_s: float) -> bool:
    """Poll the viser scene until ``predicate()`` holds or ``timeout_s`` [s] passes (events arrive on threads)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        scene.wait_idle(2.0)
        if predicate():
            return True
        time.sleep(0.05)
    return False


def open_console(app_server, browser, path: str = "/", console_errors: bool = True):
    """A new console page at ``path``, ready, with the embedded 3D view stubbed (its first frame
    costs ~15 s of software WebGL on this machine; test_viz_scene renders the viser page itself and
    checks the scene from the server). Returns (page, errors): uncaught page errors and, with
    ``console_errors``, console errors other than "Failed to load resource" (a refused write, a 409,
    logs that by design; anything else is a defect)."""
    page = browser.new_page(viewport={"width": 1600, "height": 950})
    viser_origin = f"http://127.0.0.1:{app_server['viser_port']}"
    page.route(f"{viser_origin}/**", lambda route: route.fulfill(status=200, content_type="text/html",
                                                                 body="<p id='viser-stub'>3D view</p>"))
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    if console_errors:
        page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}")
                if m.type == "error" and "Failed to load resource" not in m.text else None)
    page.goto(app_server["base"] + path)
    page.wait_for_selector("body[data-ready='1']", timeout=20_000)
    return page, errors
