"""The FastAPI application: ``create_app(settings=None) -> FastAPI``.

The lifespan opens the database (SQLite file by default, PostgreSQL by URL), applies the Alembic
migrations, sweeps blobs a crash left behind, starts the job runner and live hub, the viser 3D view
(``settings.viser_enabled`` and app.viz present), the live Foxglove server (``settings.foxglove_port``) and,
with ``settings.demo``, the demo data and robot.
"""

from __future__ import annotations

import importlib.util
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from app import __version__
from app.api.main import api_router, ws_router
from app.core.config import Settings
from app.core.errors import install_error_handlers
from app.core.limits import BodySizeLimit
from app.core.redact import install_token_redaction
from app.db.migrate import upgrade_to_head
from app.db.session import make_engine, make_session_factory, wait_for_database
from app.services.blobs import BlobStore
from app.services.container import Services
from app.services.storage import sweep_orphans

log = logging.getLogger("doorkit.app")


def _start(app: FastAPI, settings: Settings) -> None:
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings.resolved_database_url)
    wait_for_database(engine, settings.database_wait_s)
    upgrade_to_head(engine)
    session_factory = make_session_factory(engine)
    blobs = BlobStore(settings.data_dir / "blobs")
    services = Services(settings, engine, session_factory, blobs)
    sweep_orphans(blobs, session_factory, alone=services.registry.alive_workers() == [services.registry.id])
    services.jobs.recover()
    services.trials.recover()
    services.jobs.start()
    app.state.engine, app.state.session_factory, app.state.blobs, app.state.services = (
        engine, session_factory, blobs, services)
    if not services.registry.primary:
        # What exists once per site runs in the primary worker only (docs/scaling.md): its 3D view hears
        # every worker's events over the bus; the demo robot's frames land on any worker.
        log.info("worker %s: the 3D view, the Foxglove server and the demo robot run in the primary worker",
                 services.registry.id)
        return
    if settings.viser_enabled and importlib.util.find_spec("app.viz.scene") is not None:
        from app.viz.scene import start_viser

        record = None
        if settings.trial_dir is not None:
            from pipeline.execution.record import load_record

            record = load_record(settings.trial_dir)  # ValueError names what is missing: the start fails
        try:
            services.viser_scene = start_viser(settings.viser_host, settings.viser_port, settings, record,
                                               f"record {settings.trial_dir}")
        except OSError as exc:  # port taken: the API still serves, the console says the 3D view is off
            log.warning("viser 3D view not started on port %s: %s", settings.viser_port, exc)
    if settings.foxglove_port is not None:
        from app.services.foxglove_live import FoxgloveLive
        from app.services.recordings import robot_description

        try:
            services.foxglove = FoxgloveLive(settings.foxglove_host, settings.foxglove_port, session_factory,
                                             services.live, robot_description(None)).start()
        except RuntimeError as exc:  # foxglove-sdk's bind failure: the API still serves, without the live view
            log.warning("Foxglove live server not started on port %s: %s", settings.foxglove_port, exc)
    if settings.demo:
        from app.services.demo import DemoRobot, seed_demo, start_demo_captures

        ids = seed_demo(session_factory, blobs, settings.demo_map_dir, seed=settings.demo_seed)
        services.demo_captures = start_demo_captures(session_factory, blobs, ids, settings.display_cloud_points)
        if ids["robot_id"] is not None:
            # The demo door takes the simulated scene's dims only when this start seeded it (never over edits).
            services.demo_robot = DemoRobot(settings.base_url, ids["robot_id"], ids["door_id"], settings.demo_rate_hz,
                                            settings.demo_seed, settings.api_token, adopt_door=ids["seeded"]).start()


def _stop(app: FastAPI) -> None:
    services = getattr(app.state, "services", None)
    if services is not None:
        services.close()
    engine = getattr(app.state, "engine", None)
    if engine is not None:
        engine.dispose()


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    install_token_redaction()  # a token a client put in a URL never reaches the access log

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # A second lifespan on the same app (a test client opened inside another, as schemathesis'
        # ASGI calls do) shares the running services: starting them again would leave the first job
        # runner claiming jobs from the database with nobody to stop it.
        depth = getattr(app.state, "lifespans", 0)
        if depth == 0:
            await run_in_threadpool(_start, app, settings)
        app.state.lifespans = depth + 1
        try:
            yield
        finally:
            app.state.lifespans -= 1
            if app.state.lifespans == 0:
                await run_in_threadpool(_stop, app)

    app = FastAPI(title="doorkit", version=__version__, lifespan=lifespan, openapi_url="/api/openapi.json",
                  docs_url="/api/docs", redoc_url=None,
                  description="Maps, doors, robots, captures, detections and door-opening plans; live robot frames.")
    app.state.settings = settings
    install_error_handlers(app)
    app.include_router(api_router, prefix="/api")
    app.include_router(ws_router, prefix="/api")
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_credentials=False,
                           allow_methods=["GET", "POST", "PATCH", "PUT", "DELETE"],
                           allow_headers=["Authorization", "Content-Type", "If-Match"], expose_headers=["ETag"])
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes)
    if (settings.web_dir / "index.html").exists():
        app.mount("/", StaticFiles(directory=settings.web_dir, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False)
        def _no_console():
            return HTMLResponse("<h1>doorkit</h1><p>The console (web/) is not in this build. "
                                "API: <a href='/api/docs'>/api/docs</a></p>")
    return app
