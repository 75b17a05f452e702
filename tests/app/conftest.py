"""Fixtures for the API suite: every client-based test runs on real SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import atexit
import os

import pytest
from fastapi.testclient import TestClient

from app.core.config import Settings
from app.main import create_app
from app.services import events
from pg_cluster import PgCluster



@pytest.fixture(scope="session")
def pg_cluster():
    cluster = PgCluster()
    atexit.register(cluster.stop)  # also on an interrupted run
    cluster.start()
    yield cluster
    cluster.stop()


@pytest.fixture(scope="session")
def pg_database(pg_cluster) -> str:
    """One database for the session, migrated by the first app; each test starts from empty tables
    (a database per test costs ~8 MB of catalogs each, and deleting them all takes longer than the tests)."""
    return pg_cluster.create_database(f"doorkit_test_{os.getpid()}")


def _empty_tables(url: str) -> None:
    import psycopg

    dsn = url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("SET lock_timeout = '20s'")
        tables = [r[0] for r in conn.execute(
            "SELECT tablename FROM pg_tables WHERE schemaname = 'public' AND tablename <> 'alembic_version'")]
        if tables:
            conn.execute("TRUNCATE TABLE " + ", ".join(f'"{t}"' for t in tables) + " RESTART IDENTITY CASCADE")


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request):
    return request.param


@pytest.fixture
def database_url(backend, request, tmp_path):
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'doorkit.sqlite'}"
    url = request.getfixturevalue("pg_database")
    _empty_tables(url)
    return url


@pytest.fixture
def make_client(database_url, tmp_path):
    """Factory: an app on this test's database (shared between calls) and data dir, its lifespan started."""
    opened = []

    def make(**overrides) -> TestClient:
        settings = Settings(data_dir=tmp_path / "data", database_url=database_url, viser_enabled=False,
                            web_dir=tmp_path / "no-web", **{"plan_processes": 0, **overrides})
        client = TestClient(create_app(settings))
        client.__enter__()
        opened.append(client)
        return client

    yield make
    for client in reversed(opened):
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client) -> TestClient:
    return make_client()


@pytest.fixture(scope="session")
def sim_sample():
    """One simulated door (640x360, 2 frames): capture + a-priori spec + truth. Rendered once per session."""
    from pipeline.sim import SimConfig, simulate

    return simulate(3, SimConfig(image_width=640, image_height=360), n_frames=2)


@pytest.fixture(scope="session")
def sim_npz(sim_sample) -> bytes:
    from pipeline.io.capture import capture_to_bytes

    return capture_to_bytes(sim_sample.capture, compressed=False)


@pytest.fixture
def recorded_events():
    """Every event published while the test runs, as (kind, payload)."""
    seen: list[tuple[str, dict]] = []
    unsubscribe = events.subscribe(lambda kind, payload: seen.append((kind, payload)))
    yield seen
    unsubscribe()
