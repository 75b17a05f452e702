"""Load benchmark: ``POST /api/doors/{id}/detect`` on 1280x720 captures from many concurrent clients.

    python -m app.bench_load [--server URL] [--clients 16] [--requests 96] [--json]

Without ``--server`` it starts its own ``doorkit serve`` (SQLite, temp data dir) on a free loopback port
and stops it afterwards. Captures are simulated doors (pipeline.sim), uploaded once; every request then
detects on a stored capture. Prints p50/p99 latency [ms], throughput [requests/s] and the server-side
detection time. Traffic goes to loopback only, is bounded in count, and the run stops by itself.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(data_dir: Path) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--port", str(port), "--data-dir",
                             str(data_dir), "--no-viser", "--log-level", "warning"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the benchmark server did not start")


def _prepare(url: str, n_captures: int, width: int, height: int, token: str | None) -> list[tuple[int, int]]:
    """Upload simulated captures and their a-priori doors; returns (door_id, capture_id) pairs."""
    from pipeline.io.capture import capture_to_bytes
    from pipeline.io.door_spec import door_spec_to_dict
    from pipeline.sim import SimConfig, simulate

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    pairs = []
    with httpx.Client(base_url=url, timeout=120, headers=headers) as http:
        for seed in range(n_captures):
            sample = simulate(1000 + seed, SimConfig(image_width=width, image_height=height), n_frames=1)
            door = http.post("/api/doors", json={"spec": door_spec_to_dict(sample.prior)})
            door.raise_for_status()
            cap = http.post("/api/captures", files={"file": ("bench.npz", capture_to_bytes(sample.capture, False))})
            cap.raise_for_status()
            pairs.append((door.json()["id"], cap.json()["id"]))
            http.post(f"/api/doors/{pairs[-1][0]}/detect", json={"capture_id": pairs[-1][1]}).raise_for_status()
    return pairs


def run_load(url: str, pairs: list[tuple[int, int]], clients: int, requests: int, token: str | None) -> dict:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    latencies: list[float] = []
    server_ms: list[float] = []
    statuses: dict[int, int] = {}
    found = [0]
    lock = threading.Lock()
    counter = iter(range(requests))

    def client_loop():
        with httpx.Client(base_url=url, timeout=300, headers=headers) as http:
            while True:
                with lock:
                    i = next(counter, None)
                if i is None:
                    return
                door_id, capture_id = pairs[i % len(pairs)]
                t0 = time.perf_counter()
                r = http.post(f"/api/doors/{door_id}/detect", json={"capture_id": capture_id})
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
                    if r.status_code == 201:
                        est = r.json()["estimate"]
                        found[0] += int(bool(est["found"]))
                        server_ms.append(float(est["timing_ms"].get("total", np.nan)))

    threads = [threading.Thread(target=client_loop) for _ in range(clients)]
    t_start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_start
    lat = np.asarray(latencies) * 1e3
    return {"clients": clients, "requests": len(latencies), "statuses": statuses, "wall_s": round(wall, 3),
            "throughput_rps": round(len(latencies) / wall, 3),
            "latency_ms": {"p50": round(float(np.percentile(lat, 50)), 1), "p99": round(float(np.percentile(lat, 99)), 1),
                           "mean": round(float(lat.mean()), 1), "max": round(float(lat.max()), 1)},
            "detect_total_ms_server_median": round(float(np.nanmedian(server_ms)), 1) if server_ms else None,
            "found_rate": round(found[0] / max(len(latencies), 1), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.bench_load", description=__doc__.split("\n")[0])
    parser.add_argument("--server", help="base URL of a running server (default: start one)")
    parser.add_argument("--clients", type=int, default=16)
    parser.add_argument("--requests", type=int, default=96, help="detect requests in total")
    parser.add_argument("--captures", type=int, default=4, help="distinct captures (and doors)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--token", default=os.environ.get("DOORKIT_API_TOKEN"))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.clients < 1 or args.requests < 1 or args.captures < 1:
        parser.error("clients, requests and captures must be >= 1")
    proc = None
    tmp = None
    url = args.server
    if url is None:
        tmp = tempfile.TemporaryDirectory(prefix="doorkit-bench-")
        proc, url = _start_server(Path(tmp.name) / "data")
    try:
        pairs = _prepare(url, args.captures, args.width, args.height, args.token)
        report = {"endpoint": "POST /api/doors/{id}/detect", "image": f"{args.width}x{args.height}",
                  "cpu_count": os.cpu_count(), **run_load(url, pairs, args.clients, args.requests, args.token)}
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
        if tmp is not None:
            tmp.cleanup()
    if args.json:
        print(json.dumps(report))
    else:
        lat = report["latency_ms"]
        print(f"detect under load: {report['clients']} clients, {report['requests']} requests on {report['image']}")
        print(f"  latency p50 {lat['p50']} ms, p99 {lat['p99']} ms (mean {lat['mean']}, max {lat['max']})")
        print(f"  throughput {report['throughput_rps']} requests/s; server-side detect median "
              f"{report['detect_total_ms_server_median']} ms; found {report['found_rate']:.0%}; statuses {report['statuses']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
