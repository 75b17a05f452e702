"""Several service workers on one real PostgreSQL: jobs claimed with SKIP LOCKED never run twice, a
dead worker's job runs again elsewhere, and `doorkit serve --workers 2` (real uvicorn processes)
shares events, jobs and robots between its workers; one of them killed with SIGKILL loses nothing."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import select

from api_helpers import OFFICE, REPO, synthetic_capture_arrays
from app.db.migrate import upgrade_to_head
from app.db.models import JobRow, ServiceWorkerRow
from app.db.session import make_engine, make_session_factory
from app.services.jobs import JobRunner
from app.services.workers import WorkerRegistry
from pg_cluster import free_port

pytestmark = pytest.mark.postgres


@pytest.fixture
def fresh_database(pg_cluster, request):
    name = "workers_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[-40:].lower()
    url = pg_cluster.create_database(f"{name}_{os.getpid()}")
    engine = make_engine(url)
    upgrade_to_head(engine)
    yield url, engine, make_session_factory(engine)
    engine.dispose()


def _queue_jobs(session_factory, n: int, kind: str = "verify-blobs") -> list[int]:
    with session_factory() as s:
        rows = [JobRow(kind=kind, params={}, status="queued", progress=0.0, message="") for _ in range(n)]
        s.add_all(rows)
        s.commit()
        return [r.id for r in rows]


def test_two_workers_claiming_at_once_never_take_the_same_job(fresh_database, tmp_path):
    url, engine, session_factory = fresh_database
    ids = _queue_jobs(session_factory, 40)
    registries = [WorkerRegistry(engine, session_factory) for _ in range(2)]
    runners = [JobRunner(session_factory, None, tmp_path, 1, r) for r in registries]
    claimed: dict[int, list[int]] = {r.worker_id: [] for r in runners}
    start = threading.Barrier(4)

    def claim_all(runner: JobRunner) -> None:
        start.wait()
        while (job_id := runner._claim_one()) is not None:
            claimed[runner.worker_id].append(job_id)

    threads = [threading.Thread(target=claim_all, args=(r,)) for r in runners for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        taken = [j for jobs in claimed.values() for j in jobs]
        assert sorted(taken) == ids  # every job once: none twice, none left
        assert all(claimed.values()), claimed  # both workers got some
        with session_factory() as s:
            rows = {r.id: r for r in s.scalars(select(JobRow))}
        for worker_id, jobs in claimed.items():
            assert all(rows[j].worker_id == worker_id and rows[j].attempts == 1 and rows[j].status == "running"
                       for j in jobs)
    finally:
        for r in registries:
            r.close()


def test_workers_starting_at_once_all_see_each_other(fresh_database):
    """A worker starting never takes another one, starting beside it, for dead (and deletes its row):
    the row and its liveness lock appear together."""
    url, engine, session_factory = fresh_database
    for _ in range(3):
        start = threading.Barrier(6)
        registries: list[WorkerRegistry] = []

        def make():
            start.wait()
            registries.append(WorkerRegistry(engine, session_factory))

        threads = [threading.Thread(target=make) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        try:
            ids = sorted(r.id for r in registries)
            assert all(r.alive_workers() == ids for r in registries)
            assert sum(r.primary for r in registries) == 1
        finally:
            for r in registries:
                r.close()


def test_a_dead_workers_job_is_queued_again_then_failed_after_max_attempts(fresh_database, tmp_path):
    url, engine, session_factory = fresh_database
    (job_id,) = _queue_jobs(session_factory, 1)
    survivor = WorkerRegistry(engine, session_factory)
    survivor_runner = JobRunner(session_factory, None, tmp_path, 1, survivor)
    try:
        for attempt in range(1, JobRunner.MAX_ATTEMPTS + 1):
            doomed = WorkerRegistry(engine, session_factory)
            assert JobRunner(session_factory, None, tmp_path, 1, doomed)._claim_one() == job_id
            assert survivor_runner.recover() == 0  # its worker lives: the job stays its
            assert survivor.is_alive(doomed.id)
            doomed._conn.close()  # as a SIGKILL leaves it: the connection gone, the row still there
            deadline = time.monotonic() + 5  # the server ends that backend (and its locks) a moment later
            while survivor.is_alive(doomed.id) and time.monotonic() < deadline:
                time.sleep(0.02)
            assert not survivor.is_alive(doomed.id)
            assert survivor_runner.recover() == 1
            with session_factory() as s:
                job = s.get(JobRow, job_id)
                expected = "queued" if attempt < JobRunner.MAX_ATTEMPTS else "failed"
                assert (job.status, job.attempts, job.worker_id) == (expected, attempt, None if expected == "queued"
                                                                     else doomed.id), job.message
        assert "not retried" in job.message
    finally:
        survivor.close()


# ------------------------------------------------------------------ doorkit serve --workers 2


class _Server:
    def __init__(self, url: str, data_dir: Path, port: int, log: Path):
        env = dict(os.environ, DOORKIT_JOB_WORKERS="2")
        self.log = log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", "serve", "--workers", "2", "--port", str(port), "--data-dir",
             str(data_dir), "--database-url", url, "--no-viser", "--log-level", "warning"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=open(log, "ab"), start_new_session=True)
        self.base = f"http://127.0.0.1:{port}"

    def workers_seen(self, want: int, tries: int = 80) -> dict[int, int]:
        """worker id -> pid, from /api/health on fresh connections (each may land on either worker)."""
        seen: dict[int, int] = {}
        for _ in range(tries):
            try:
                w = httpx.get(f"{self.base}/api/health", timeout=5).json()["worker"]
                seen[w["id"]] = w["pid"]
                if len(seen) >= want and len(w["workers"]) >= want:
                    return seen
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        raise AssertionError(f"saw workers {seen}; log: {self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)


@pytest.fixture
def two_workers(fresh_database, tmp_path):
    url, engine, session_factory = fresh_database
    server = _Server(url, tmp_path / "data", free_port(), tmp_path / "server.log")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{server.base}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.3)
        yield server, session_factory
    finally:
        server.stop()


class _SyntheticFrames:
    def frames(self):
        while True:
            arrays = synthetic_capture_arrays(1, width=64, height=48)
            yield {k: (v[0] if k in ("color", "depth") else v) for k, v in arrays.items() if k != "X_WC"} | {
                "X_WC": arrays["X_WC"][0]}


def test_serve_workers_share_events_jobs_and_robot_state(two_workers):
    from websockets.sync.client import connect

    from app.robot_client import stream_frames

    server, session_factory = two_workers
    workers = server.workers_seen(2)
    spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
    ws_url = server.base.replace("http://", "ws://") + "/api/live?kinds=door.changed"
    created, heard = [], []
    with connect(ws_url, open_timeout=20) as viewer:  # offers permessage-deflate, as websockets does by default
        assert json.loads(viewer.recv(timeout=10))["kind"] == "hello"
        assert viewer.protocol.extensions == []  # the server declines it (settings.ws_deflate)
        for i in range(12):  # a fresh connection each: the doors are made by both workers
            r = httpx.post(f"{server.base}/api/doors", json={"spec": dict(spec, name=f"door-{i}")}, timeout=10)
            assert r.status_code == 201, r.text
            created.append(r.json()["id"])
        deadline = time.monotonic() + 20
        while len(heard) < len(created) and time.monotonic() < deadline:
            try:
                heard.append(json.loads(viewer.recv(timeout=max(0.1, deadline - time.monotonic())))["payload"]["door_id"])
            except TimeoutError:
                break
    assert sorted(heard) == sorted(created)  # every worker's events, each once, on one worker's socket

    jobs = [httpx.post(f"{server.base}/api/jobs", json={"kind": "verify-blobs"}, timeout=10).json()["id"]
            for _ in range(10)]
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with session_factory() as s:
            rows = list(s.scalars(select(JobRow).where(JobRow.id.in_(jobs))))
        if all(r.status == "succeeded" for r in rows):
            break
        time.sleep(0.3)
    assert [r.status for r in rows] == ["succeeded"] * 10, [(r.status, r.message) for r in rows]
    assert all(r.attempts == 1 and r.worker_id in workers for r in rows)  # each claimed once

    robot = httpx.post(f"{server.base}/api/robots", json={"name": "r1"}, timeout=10).json()
    summary = stream_frames(server.base, robot["id"], _SyntheticFrames(), rate_hz=20.0, n_frames=3)
    assert summary["frames_sent"] == 3 and len(summary["errors"]) + summary["results"] == 3
    for _ in range(8):  # whichever worker answers: the state the stream's worker wrote, and its frame
        state = httpx.get(f"{server.base}/api/robots/{robot['id']}", timeout=10).json()["state"]
        assert state["frames"] == 3 and state["connected"] is False and state["received"] == 3
        jpeg = httpx.get(f"{server.base}/api/robots/{robot['id']}/frame.jpg", timeout=10)
        assert jpeg.status_code == 200 and jpeg.content[:2] == b"\xff\xd8"


def _eval_runs(parent: int | None = None) -> list[int]:
    """pids of the `doorkit eval --seed 5` commands running now (not their pool's forked children)."""
    import psutil

    found = {}
    for p in psutil.process_iter(["pid", "ppid", "cmdline"]):
        cmd = p.info["cmdline"] or []
        if "pipeline.cli" in cmd and "eval" in cmd and "--seed" in cmd and cmd[cmd.index("--seed") + 1] == "5":
            found[p.info["pid"]] = p.info["ppid"]
    return [pid for pid, ppid in found.items() if ppid not in found and (parent is None or ppid == parent)]


def test_a_worker_killed_mid_job_loses_nothing(two_workers):
    server, session_factory = two_workers
    server.workers_seen(2)
    params = {"n": 6, "seed": 5, "workers": 1, "width": 320, "height": 180, "detector": "prior",
              "methods": "refined", "no_progress": True, "json": True}
    job_id = httpx.post(f"{server.base}/api/jobs", json={"kind": "eval", "params": params}, timeout=10).json()["id"]
    deadline = time.monotonic() + 60
    worker_id = None
    while time.monotonic() < deadline and worker_id is None:
        with session_factory() as s:
            job = s.get(JobRow, job_id)
            worker_id = job.worker_id if job.status == "running" else None
        time.sleep(0.1)
    assert worker_id is not None, "the job never started"
    with session_factory() as s:
        pid = s.scalars(select(ServiceWorkerRow.pid).where(ServiceWorkerRow.id == worker_id)).one()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not _eval_runs(pid):  # mid-job: the worker's `doorkit eval` runs
        time.sleep(0.05)
    assert len(_eval_runs(pid)) == 1, "the job's `doorkit eval` never ran as a child of that worker"
    os.kill(pid, signal.SIGKILL)
    deadline, most_at_once = time.monotonic() + 240, 0
    while time.monotonic() < deadline:
        most_at_once = max(most_at_once, len(_eval_runs()))
        with session_factory() as s:
            job = s.get(JobRow, job_id)
        if job.status not in ("queued", "running"):
            break
        time.sleep(0.2)
    assert most_at_once == 1  # the dead worker's eval died with it (PDEATHSIG) before the job ran again
    assert job.status == "succeeded", (job.status, job.message, server.log.read_text()[-3000:])
    assert job.attempts == 2 and job.worker_id != worker_id  # run again, by another worker
    assert job.result["meta"]["n_done"] == 6 and job.result["n_doors"] == 6
    assert np.isfinite(job.result["variants"]["refined-dbscan"]["mean_mm"])


# ------------------------------------------------------------------ refusals, Ray for eval jobs


@pytest.mark.parametrize("argv, reason", [
    (["--workers", "2"], "needs PostgreSQL"),
    (["--workers", "0"], "must be >= 1"),
])
def test_serve_refuses_workers_it_cannot_run(argv, reason, tmp_path, capsys):
    import argparse

    from app import serve_cmd

    parser = argparse.ArgumentParser()
    serve_cmd.add_arguments(parser)
    args = parser.parse_args([*argv, "--data-dir", str(tmp_path), "--no-viser",
                              "--database-url", f"sqlite:///{tmp_path / 'x.sqlite'}"])
    assert serve_cmd.run(args) == 2
    assert reason in capsys.readouterr().err


def test_ray_address_puts_eval_jobs_on_ray_unless_the_job_names_a_backend():
    from app.services.jobs import cli_args, with_ray_backend

    out = Path("/tmp/out")
    assert with_ray_backend("eval", {"n": 4}, None) == {"n": 4}  # unset: today's pool
    assert cli_args("eval", with_ray_backend("eval", {"n": 4}, "ray://head:10001"), out) == [
        "eval", "--n", "4", "--backend", "ray", "--address", "ray://head:10001"]
    # Ray in the job's process, said outright: the job's environment may name a cluster in $RAY_ADDRESS
    assert with_ray_backend("eval", {"n": 4}, "local") == {"n": 4, "backend": "ray", "address": "local"}
    assert with_ray_backend("eval", {"backend": "pool"}, "head:6379") == {"backend": "pool"}  # the job's own word
    assert with_ray_backend("bench", {"n": 4}, "head:6379") == {"n": 4}  # no --backend there


def test_an_eval_job_runs_on_local_ray_with_the_pools_numbers(tmp_path, monkeypatch):
    """DOORKIT_RAY_ADDRESS=local: the service's eval job runs on a Ray started in the job's process and
    gives the same per-variant numbers as the same job on the process pool (one SQLite service), even
    where the environment names a cluster in $RAY_ADDRESS (nothing listens there)."""
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    from fastapi.testclient import TestClient

    from app.core.config import Settings
    from app.main import create_app

    params = {"n": 2, "seed": 3, "workers": 1, "width": 320, "height": 180, "detector": "prior",
              "methods": "refined", "no_progress": True, "json": True}
    results = {}
    for address in (None, "local"):
        settings = Settings(data_dir=tmp_path / f"data-{address}", database_url=f"sqlite:///{tmp_path}/{address}.db",
                            viser_enabled=False, web_dir=tmp_path / "no-web", ray_address=address)
        with TestClient(create_app(settings)) as client:
            job_id = client.post("/api/jobs", json={"kind": "eval", "params": params}).json()["id"]
            deadline = time.monotonic() + 180
            while (job := client.get(f"/api/jobs/{job_id}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, job
                time.sleep(0.5)
        assert job["status"] == "succeeded", job["message"]
        results[address] = job["result"]
    assert "--backend" not in results[None]["command"]
    assert results["local"]["command"][-4:] == ["--backend", "ray", "--address", "local"]
    assert results["local"]["meta"]["backend"] == "ray"
    def accuracy(result):  # the numbers, without the timings
        return {v: {k: x for k, x in row.items() if not k.startswith("timing")}
                for v, row in result["variants"].items()}

    assert accuracy(results["local"]) == accuracy(results[None])  # same seeds, same numbers
    assert accuracy(results[None])["refined-dbscan"]["n_found"] == 2


def test_only_the_primary_worker_computes_live_clouds(fresh_database, tmp_path, sim_sample):
    """Two apps on one PostgreSQL (two workers): a frame streamed to the primary carries its display cloud
    to the 3D view; one streamed to the other worker carries none (nobody there could draw it)."""
    from fastapi.testclient import TestClient

    from app.core.config import Settings
    from app.main import create_app
    from app.services import events
    from pipeline.io.door_spec import door_spec_to_dict

    url, engine, session_factory = fresh_database
    clouds: list[tuple[int, int]] = []
    unsubscribe = events.subscribe(lambda kind, p: clouds.append((p["seq"], len(p["points_W"])))
                                   if kind == "live.frame" and not isinstance(p["points_W"], dict) else None)
    c = sim_sample.capture
    buf = io.BytesIO()
    np.savez(buf, color=c.color[0], depth=c.depth[0], K=c.K, depth_scale=np.float64(c.depth_scale), X_WC=c.X_WC[0])
    apps = [TestClient(create_app(Settings(data_dir=tmp_path / "data", database_url=url, viser_enabled=False,
                                           web_dir=tmp_path / "no-web", live_replan=False))) for _ in range(2)]
    try:
        for client in apps:
            client.__enter__()
        assert [client.app.state.services.registry.primary for client in apps] == [True, False]
        door = apps[0].post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
        robot = apps[0].post("/api/robots", json={"name": "r", "target_door_id": door["id"]}).json()
        points = []
        for client in apps:
            clouds.clear()
            with client.websocket_connect(f"/api/robots/{robot['id']}/stream") as ws:
                ws.send_bytes(buf.getvalue())
                result = ws.receive_json()
            assert result["type"] == "result" and result["estimate"]["found"]  # both detect
            points.append([n for _, n in clouds])
        assert points[0] == [apps[0].app.state.settings.live_cloud_points] and points[1] == [0]
    finally:
        unsubscribe()
        for client in reversed(apps):
            client.__exit__(None, None, None)
