"""Background jobs with progress, and the Alembic migrations on both backends."""

from __future__ import annotations

from datetime import datetime, timezone

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from api_helpers import npz_bytes, synthetic_capture_arrays, wait_until_done
from app.db.migrate import alembic_config, upgrade_to_head
from app.db.models import Base
from app.db.session import make_engine


def _wait(client, job_id: int, timeout_s: float = 60.0) -> dict:
    return wait_until_done(client, f"/api/jobs/{job_id}", timeout_s)


def test_verify_blobs_job_finds_corruption(client):
    for seed in range(3):
        files = {"file": ("c.npz", npz_bytes(**synthetic_capture_arrays(seed=seed)))}
        assert client.post("/api/captures", files=files).status_code == 201
    r = client.post("/api/jobs", json={"kind": "verify-blobs"})
    assert r.status_code == 202 and r.json()["status"] in ("queued", "running", "succeeded")
    job = _wait(client, r.json()["id"])
    assert job["status"] == "succeeded" and job["progress"] == 1.0
    assert job["result"] == {"checked": 6, "corrupt": [], "missing": []}  # 3 bundles + 3 display clouds
    capture = client.get("/api/captures").json()[0]
    path = client.app.state.blobs.path_for(capture["sha256"], "npz")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte on disk
    path.write_bytes(bytes(data))
    job = _wait(client, client.post("/api/jobs", json={"kind": "verify-blobs"}).json()["id"])
    assert job["status"] == "failed" and job["result"]["corrupt"] == [f"{capture['sha256']}.npz"]
    assert client.post("/api/jobs", json={"kind": "verify-blobs", "params": {"n": 1}}).json()["field"] == "params"
    assert client.post("/api/jobs", json={"kind": "nope"}).status_code == 422


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the subprocess is backend-independent; one run is enough
def test_cli_job_runs_a_doorkit_command(client):
    r = client.post("/api/jobs", json={"kind": "bench-plan", "params": {"n": 2, "baseline_n": 1, "json": True}})
    assert r.status_code == 202, r.text
    job = _wait(client, r.json()["id"], timeout_s=120)
    assert job["status"] == "succeeded", job["message"]
    assert job["result"]["command"][:2] == ["doorkit", "bench-plan"] and "baseline" in job["result"]
    bad = client.post("/api/jobs", json={"kind": "bench-plan", "params": {"n": "--rm"}})
    assert bad.status_code == 422 and bad.json()["field"] == "params.n"


def test_migrations_reach_the_models_and_are_idempotent(database_url):
    engine = make_engine(database_url)
    try:
        upgrade_to_head(engine)
        upgrade_to_head(engine)  # a second start changes nothing
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
            version = conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar()
        assert diff == [], diff
        assert version == "0006"
        cfg = alembic_config(engine.url.render_as_string(hide_password=False))
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
        upgrade_to_head(engine)
        assert {"maps", "doors", "robots", "captures", "detections", "plans", "jobs", "trials", "service_workers",
                "event_payloads"} <= set(
            inspect(engine).get_table_names())
    finally:
        engine.dispose()


def _migrate(engine, action, revision: str) -> None:
    cfg = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        action(cfg, revision)


def test_detections_without_door_migration_up_and_down(database_url):
    """0005: detections.door_id / door_version nullable, applied_door_id backfilled for applied rows; the
    downgrade drops the door-less rows the old schema cannot hold and keeps the others."""
    now = datetime.now(timezone.utc)
    doors = sa.table("doors", sa.column("id", sa.Integer), sa.column("name", sa.String), sa.column("spec", sa.JSON),
                     sa.column("version", sa.Integer), sa.column("updated_at", sa.DateTime(timezone=True)),
                     sa.column("created_at", sa.DateTime(timezone=True)))
    columns = [sa.column("id", sa.Integer), sa.column("door_id", sa.Integer), sa.column("door_version", sa.Integer),
               sa.column("found", sa.Boolean), sa.column("reason", sa.Text), sa.column("estimate", sa.JSON),
               sa.column("config", sa.JSON), sa.column("applied_at", sa.DateTime(timezone=True)),
               sa.column("applied_door_version", sa.Integer), sa.column("created_at", sa.DateTime(timezone=True))]
    detections = sa.table("detections", *columns)

    def detection(id_, door_id, applied):
        return dict(id=id_, door_id=door_id, door_version=None if door_id is None else 1, found=True, reason="ok",
                    estimate={"found": True}, config={}, applied_at=now if applied else None,
                    applied_door_version=2 if applied else None, created_at=now)

    engine = make_engine(database_url)
    try:
        upgrade_to_head(engine)
        _migrate(engine, command.downgrade, "0004")
        with engine.begin() as conn:
            conn.execute(doors.insert(), [dict(id=1, name="d", spec={}, version=2, updated_at=now, created_at=now)])
            conn.execute(detections.insert(), [detection(1, 1, True), detection(2, 1, False)])
        with pytest.raises(sa.exc.IntegrityError):  # 0004: a detection needs a door
            with engine.begin() as conn:
                conn.execute(detections.insert(), [detection(3, None, False)])
        upgrade_to_head(engine)
        nullable = {c["name"]: c["nullable"] for c in inspect(engine).get_columns("detections")}
        assert nullable["door_id"] and nullable["door_version"] and nullable["applied_door_id"]
        with engine.begin() as conn:
            conn.execute(detections.insert(), [detection(3, None, False)])
            rows = conn.execute(sa.text("SELECT id, door_id, applied_door_id FROM detections ORDER BY id")).all()
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert [tuple(r) for r in rows] == [(1, 1, 1), (2, 1, None), (3, None, None)]  # applied: to its own door
        assert diff == [], diff
        _migrate(engine, command.downgrade, "0004")
        with engine.connect() as conn:
            kept = conn.execute(sa.text("SELECT id FROM detections ORDER BY id")).scalars().all()
        assert kept == [1, 2]  # the door-less detection went; the others are as they were
        nullable = {c["name"]: c["nullable"] for c in inspect(engine).get_columns("detections")}
        assert not nullable["door_id"] and not nullable["door_version"] and "applied_door_id" not in nullable
        assert {i["name"] for i in inspect(engine).get_indexes("detections")} >= {"ix_detections_door_id",
                                                                                "ix_detections_capture_id"}
    finally:
        upgrade_to_head(engine)
        with engine.begin() as conn:
            conn.execute(sa.text("DELETE FROM detections"))
            conn.execute(sa.text("DELETE FROM doors"))
        engine.dispose()


def test_detections_job_id_migration_backfills_from_config(database_url):
    """0006: detections.job_id, indexed, filled from config.job_id for the batch rows stored before it;
    a request's detection keeps null; down again, the rows stay (config still names the job)."""
    now = datetime.now(timezone.utc)
    detections = sa.table("detections", sa.column("id", sa.Integer), sa.column("found", sa.Boolean),
                          sa.column("reason", sa.Text), sa.column("estimate", sa.JSON), sa.column("config", sa.JSON),
                          sa.column("created_at", sa.DateTime(timezone=True)))
    engine = make_engine(database_url)
    try:
        upgrade_to_head(engine)
        _migrate(engine, command.downgrade, "0005")
        with engine.begin() as conn:
            conn.execute(detections.insert(), [
                dict(id=i, found=True, reason="ok", estimate={"found": True}, config=config, created_at=now)
                for i, config in ((1, {"method": "refined", "job_id": 7}), (2, {"method": "refined"}),
                                  (3, {"job_id": 12, "detector": "prior"}))])
        upgrade_to_head(engine)
        with engine.begin() as conn:
            rows = conn.execute(sa.text("SELECT id, job_id FROM detections ORDER BY id")).all()
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert [tuple(r) for r in rows] == [(1, 7), (2, None), (3, 12)]
        assert diff == [], diff
        assert "ix_detections_job_id" in {i["name"] for i in inspect(engine).get_indexes("detections")}
        _migrate(engine, command.downgrade, "0005")
        assert "job_id" not in {c["name"] for c in inspect(engine).get_columns("detections")}
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT count(*) FROM detections")).scalar() == 3
    finally:
        upgrade_to_head(engine)
        with engine.begin() as conn:
            conn.execute(sa.text("DELETE FROM detections"))
        engine.dispose()
