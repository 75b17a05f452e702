"""End to end over real sockets: ``doorkit serve`` in a subprocess, ``doorkit sim-robot`` streaming into it,
and ``doorkit serve --demo`` coming up live by itself (what ``make run`` starts)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

from api_helpers import OFFICE, REPO
from pg_cluster import free_port


def _serve(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--port", str(port), "--data-dir",
                             str(tmp_path / "data"), "--no-viser", "--log-level", "warning", *extra], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "server.log", "ab"))
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"server did not start: {(tmp_path / 'server.log').read_text()[-2000:]}")


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the server did not stop within 30 s of SIGTERM") from None


def test_sim_robot_cli_streams_into_a_running_server(tmp_path):
    proc, url = _serve(tmp_path)
    try:
        spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
        door = httpx.post(f"{url}/api/doors", json={"spec": spec}).json()
        robot = httpx.post(f"{url}/api/robots", json={"name": "sim", "target_door_id": door["id"]}).json()
        out = subprocess.run([sys.executable, "-m", "pipeline.cli", "sim-robot", "--server", url, "--robot",
                              str(robot["id"]), "--door", str(door["id"]), "--adopt-door", "--rate", "5",
                              "--frames", "3", "--views", "2", "--seed", "4", "--json"],
                             cwd=REPO, capture_output=True, text=True, timeout=240)
        assert out.returncode == 0, out.stderr[-2000:]
        summary = json.loads(out.stdout.strip().splitlines()[-1])
        assert summary["frames_sent"] == 3 and summary["results"] == 3 and not summary["errors"]
        assert summary["found"] >= 2, summary
        after = httpx.get(f"{url}/api/doors/{door['id']}").json()
        assert after["version"] == 2  # --adopt-door is one explicit, versioned write
        np.testing.assert_allclose(after["spec"]["X_WD"], door["spec"]["X_WD"], atol=1e-12)  # placed on the door
        state = httpx.get(f"{url}/api/robots/{robot['id']}").json()["state"]
        # the robot's state carries the estimate of the last frame, the one the client got back last
        last = summary["last"]["estimate"]
        assert state["frames"] == 3 and state["last_estimate"]["found"] is last["found"]
        assert state["last_estimate"]["p_WH"] == last["p_WH"] and state["last_estimate"]["reason"] == last["reason"]
        assert state["M"] is not None  # the simulated robot reports its base pose
    finally:
        _stop(proc)


def test_serve_demo_comes_up_live(tmp_path):
    proc, url = _serve(tmp_path, "--demo", "--demo-rate", "2")
    try:
        maps = httpx.get(f"{url}/api/maps").json()
        assert [m["name"] for m in maps] == ["office"]
        doors = httpx.get(f"{url}/api/doors").json()
        assert len(doors) == len(list((OFFICE / "doors").glob("*.json")))
        robot = httpx.get(f"{url}/api/robots").json()[0]
        deadline = time.monotonic() + 120
        state = robot["state"]
        while time.monotonic() < deadline and state.get("frames", 0) < 2:
            time.sleep(0.5)
            state = httpx.get(f"{url}/api/robots/{robot['id']}").json()["state"]
        assert state.get("frames", 0) >= 2 and state["connected"], state
        assert state["door_id"] == robot["target_door_id"]
        assert httpx.get(f"{url}/").status_code == 200
        assert httpx.get(f"{url}/api/robots/{robot['id']}/frame.jpg").content[:2] == b"\xff\xd8"
    finally:
        _stop(proc)
