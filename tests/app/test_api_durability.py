"""Durability: kill -9 the server in the middle of a write loop, restart it, and check that every
acknowledged write is there, whole, and that nothing half-written (rows or blobs) is left."""

from __future__ import annotations

import hashlib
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

from api_helpers import OFFICE, REPO, npz_bytes, synthetic_capture_arrays
from pg_cluster import free_port


def _start_server(data_dir: Path, database_url: str, port: int) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "serve", "--port", str(port), "--data-dir", str(data_dir),
         "--database-url", database_url, "--no-viser", "--log-level", "warning"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=open(data_dir.parent / f"server-{port}.log", "ab"))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise AssertionError("server did not come up")


def test_kill_9_mid_write_loses_nothing_committed(database_url, tmp_path):
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    port = free_port()
    server = _start_server(data_dir, database_url, port)
    base = f"http://127.0.0.1:{port}"
    spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
    acked_doors: dict[int, str] = {}
    acked_captures: dict[int, str] = {}
    acked_patch: list[tuple[int, float]] = []
    stop = threading.Event()
    with httpx.Client(base_url=base, timeout=10) as http:
        patched = http.post("/api/doors", json={"spec": dict(spec, name="patched")}).json()

    def door_writer():
        with httpx.Client(base_url=base, timeout=10) as http:
            i = 0
            while not stop.is_set():
                name = f"door-{i}"
                try:
                    r = http.post("/api/doors", json={"spec": dict(spec, name=name)})
                except httpx.HTTPError:
                    return
                if r.status_code == 201:
                    acked_doors[r.json()["id"]] = name
                i += 1

    def capture_writer():
        with httpx.Client(base_url=base, timeout=10) as http:
            seed = 0
            while not stop.is_set():
                data = npz_bytes(**synthetic_capture_arrays(seed=seed, width=96, height=72))
                try:
                    r = http.post("/api/captures", files={"file": ("c.npz", data)})
                except httpx.HTTPError:
                    return
                if r.status_code == 201:
                    acked_captures[r.json()["id"]] = hashlib.sha256(data).hexdigest()
                seed += 1

    def patcher():
        with httpx.Client(base_url=base, timeout=10) as http:
            version, height = 1, 2.0
            while not stop.is_set():
                height = round(height + 0.001, 3)
                try:
                    r = http.patch(f"/api/doors/{patched['id']}", json={"spec": dict(spec, name="patched", height=height)},
                                   headers={"If-Match": f'"{version}"'})
                except httpx.HTTPError:
                    return
                if r.status_code == 200:
                    version = r.json()["version"]
                    acked_patch.append((version, height))

    threads = [threading.Thread(target=f) for f in (door_writer, capture_writer, patcher)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 20
    while (len(acked_doors) < 15 or len(acked_captures) < 8 or len(acked_patch) < 8) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(server.pid, signal.SIGKILL)  # mid-write: the writers are still sending
    server.wait()
    stop.set()
    for t in threads:
        t.join()
    assert len(acked_doors) >= 15 and len(acked_captures) >= 8 and len(acked_patch) >= 8

    server = _start_server(data_dir, database_url, port)
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            doors = {d["id"]: d for d in http.get("/api/doors", params={"limit": 500}).json()}
            for door_id, name in acked_doors.items():
                assert doors[door_id]["name"] == name and doors[door_id]["spec"]["width"] == spec["width"]
            assert len(doors) - 1 - len(acked_doors) <= 1  # at most the one in flight, and then whole
            last_version, last_height = acked_patch[-1]
            door = doors[patched["id"]]
            assert door["version"] in (last_version, last_version + 1)
            if door["version"] == last_version:
                assert door["spec"]["height"] == last_height
            captures = {c["id"]: c for c in http.get("/api/captures", params={"limit": 500}).json()}
            for capture_id, sha in acked_captures.items():
                assert captures[capture_id]["sha256"] == sha
            assert len(captures) - len(acked_captures) <= 1
            for capture_id, c in captures.items():  # every row, acknowledged or not, is whole
                blob = http.get(f"/api/captures/{capture_id}/download").content
                assert hashlib.sha256(blob).hexdigest() == c["sha256"]
                cloud = np.load(io.BytesIO(http.get(f"/api/captures/{capture_id}/cloud").content))
                assert len(cloud["points_W"]) == c["cloud_points"]
            blob_files = [p for p in (data_dir / "blobs").rglob("*") if p.is_file()]
            assert not [p for p in blob_files if p.name.startswith(".tmp-")]
            referenced = {c["sha256"] for c in captures.values()}
            npz_files = {p.name.split(".")[0] for p in blob_files if p.name.endswith(".npz") and ".cloud." not in p.name}
            assert npz_files == referenced  # orphans from the killed write were swept on start
            job = http.post("/api/jobs", json={"kind": "verify-blobs"}).json()
            for _ in range(200):
                job = http.get(f"/api/jobs/{job['id']}").json()
                if job["status"] not in ("queued", "running"):
                    break
                time.sleep(0.05)
            assert job["status"] == "succeeded", job
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
