"""``doorkit serve [--host] [--port] [--workers N] [--demo] [--foxglove-port P]``: the FastAPI service
(uvicorn), the viser 3D view and, when asked, the live Foxglove WebSocket server.

``--workers N`` runs N uvicorn worker processes on the one port, all on one PostgreSQL (SQLite is one
process: refused). Each worker is a whole app; they share the database and the data dir, events and
job notices cross between them over LISTEN/NOTIFY, and the 3D view, the Foxglove server and the demo
robot run in the primary worker only (docs/scaling.md). uvicorn starts a worker again if one dies.

Every port binds loopback unless given an address of its own (``--host`` for HTTP, ``--viser-host``,
``--foxglove-host``), and a non-loopback one for any of them needs ``DOORKIT_API_TOKEN`` (exit 2 without)."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="HTTP bind address (default 127.0.0.1; any other needs DOORKIT_API_TOKEN)")
    parser.add_argument("--port", type=int, default=8000, help="HTTP port (default 8000)")
    parser.add_argument("--workers", type=int, default=1,
                        help="service worker processes on this port (> 1 needs PostgreSQL: --database-url)")
    parser.add_argument("--demo", action="store_true",
                        help="empty database: import maps/office and a robot; stream a simulated robot")
    parser.add_argument("--data-dir", help="blobs, job logs, SQLite file (DOORKIT_DATA_DIR, default ./data)")
    parser.add_argument("--database-url", help="SQLAlchemy URL (DOORKIT_DATABASE_URL), e.g. postgresql://...")
    parser.add_argument("--no-viser", action="store_true", help="do not start the viser 3D view")
    parser.add_argument("--viser-port", type=int, help="viser port (DOORKIT_VISER_PORT, default 8081)")
    parser.add_argument("--viser-host", help="bind address of the viser 3D view (DOORKIT_VISER_HOST, default "
                        "127.0.0.1 whatever --host says; any other needs DOORKIT_API_TOKEN)")
    parser.add_argument("--foxglove-port", type=int,
                        help="also serve the live robot, estimates and plans to Foxglove on this WebSocket port")
    parser.add_argument("--foxglove-host", help="bind address of the Foxglove server (DOORKIT_FOXGLOVE_HOST, default "
                        "127.0.0.1; any other needs DOORKIT_API_TOKEN)")
    parser.add_argument("--demo-rate", type=float, help="demo robot frame rate [Hz] (default 1)")
    parser.add_argument("--trial", metavar="DIR",
                        help="play this trial record back in the 3D view (trial.npz + trial.json: doorkit trial --out DIR)")
    parser.add_argument("--log-level", default="info")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from app.core.config import Settings
    from app.main import create_app

    overrides: dict = {"demo": bool(args.demo)}
    if args.data_dir:
        overrides["data_dir"] = args.data_dir
    if args.database_url:
        overrides["database_url"] = args.database_url
    if args.no_viser:
        overrides["viser_enabled"] = False
    if args.viser_port:
        overrides["viser_port"] = args.viser_port
    if args.viser_host:
        overrides["viser_host"] = args.viser_host
    if args.demo_rate:
        overrides["demo_rate_hz"] = args.demo_rate
    if args.foxglove_port is not None:
        overrides["foxglove_port"] = args.foxglove_port
    if args.foxglove_host:
        overrides["foxglove_host"] = args.foxglove_host
    if args.trial:
        from pipeline.execution.record import load_record

        try:  # say what is wrong with the folder before anything starts
            load_record(args.trial)
        except ValueError as exc:
            print(f"doorkit serve: --trial {args.trial}: {exc}", file=sys.stderr)
            return 2
        if args.no_viser:
            print("doorkit serve: --trial needs the 3D view (drop --no-viser)", file=sys.stderr)
            return 2
        overrides["trial_dir"] = args.trial
    url_host = "127.0.0.1" if args.host in ("0.0.0.0", "::", "") else args.host
    overrides["base_url"] = f"http://{url_host}:{args.port}"
    settings = Settings(**overrides)
    # Every port that can be reached from elsewhere needs the token: HTTP, and the viser and Foxglove
    # ports, which stay on loopback whatever --host says unless their own address is given.
    ports = [("HTTP (--host)", args.host),
             ("the viser 3D view (--viser-host / DOORKIT_VISER_HOST)", settings.viser_host if settings.viser_enabled
              else None),
             ("the Foxglove server (--foxglove-host / DOORKIT_FOXGLOVE_HOST)",
              settings.foxglove_host if settings.foxglove_port is not None else None)]
    for what, host in ports:
        if host is not None and not settings.api_token and not _is_loopback(host):
            print(f"doorkit serve: refusing to bind {what} to {host or 'every address'} with open writes; set "
                  "DOORKIT_API_TOKEN", file=sys.stderr)
            return 2
    if args.workers < 1:
        print("doorkit serve: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.workers > 1 and not settings.resolved_database_url.startswith(("postgresql", "postgres")):
        print("doorkit serve: --workers > 1 needs PostgreSQL (--database-url postgresql://...); SQLite is one "
              "process", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # the 3D view polls the API; its requests are noise
    if args.workers > 1:
        # every worker process builds its own app from the environment: hand the settings over there
        for name, value in overrides.items():
            os.environ[f"DOORKIT_{name.upper()}"] = str(value).lower() if isinstance(value, bool) else str(value)
        print(f"doorkit: {args.workers} workers on {settings.base_url}/ (API docs {settings.base_url}/api/docs"
              + (f", 3D view port {settings.viser_port} in the primary worker" if settings.viser_enabled else "")
              + ")", flush=True)
        uvicorn.run("app.main:create_app", factory=True, workers=args.workers, host=args.host, port=args.port,
                    log_level=args.log_level, ws_max_size=settings.max_upload_bytes,
                    ws_per_message_deflate=settings.ws_deflate)
        return 0
    app = create_app(settings)
    print(f"doorkit: console on {settings.base_url}/  (API docs {settings.base_url}/api/docs"
          + (f", 3D view {settings.viser_host}:{settings.viser_port}" if settings.viser_enabled else "")
          + (f", Foxglove ws://{settings.foxglove_host}:{settings.foxglove_port}" if settings.foxglove_port else "")
          + ")", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, ws_max_size=settings.max_upload_bytes,
                ws_per_message_deflate=settings.ws_deflate)
    return 0
