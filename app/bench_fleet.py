"""Fleet load test: simulated robots streaming frames and operators editing doors and building plans,
against ``doorkit serve --workers W`` on one PostgreSQL, for each W asked.

    python -m app.bench_fleet [--robots 8] [--operators 4] [--workers 1,4] [--duration 60] [--rate 2]
                              [--width 640 --height 360] [--database-url URL] [--json]

Loopback only and bounded: at most ``--duration`` seconds of load per worker count (≤ 600), at most 64
robots and 32 operators, then the server is stopped. Without ``--database-url`` a throw-away PostgreSQL
cluster is started (``initdb`` + ``pg_ctl``, as the test suite does: tests/app/pg_cluster.py) and
deleted afterwards; every worker count gets a fresh database.

- **robots**: each has its own door (the simulated scene's prior) and streams ``doorkit sim-robot``'s
  frames (``SimFrameSource``, rendered before the clock starts) at ``--rate`` Hz over its stream
  socket, *without* waiting for answers (a camera does not wait). Detection latency = frame sent to
  its result received (results carry the frame's number). A frame the server drops (a newer one
  replaced it while it waited) is counted by the server and reported in every result (``dropped``);
  ``silent_drops`` = frames neither answered nor reported dropped (must be 0).
- **operators**: each loops: read a shared door, write a new name into its spec with If-Match
  (200, or 409 when another operator wrote first), then build a plan on the map's door
  ``office-n1`` from a fixed base pose. ``lost_updates`` = successful writes not reflected in the
  door's version history (versions must be exactly v0+1..v0+k for k successful writes, and the door
  ends with the last one's name); must be 0.
- **CPU per worker**: user+system CPU seconds of each service worker process during the load, over
  the load's wall time (1.0 = one core busy); **CPU of the planner processes**: the same for all the
  workers' planner processes together (``DOORKIT_PLAN_PROCESSES``, niced: they take what is left).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
OFFICE = REPO / "maps" / "office"
PLAN_DOOR, PLAN_BASE, PLAN_FACE = "office-n1", [1.975, 4.5, 1.5708], "-y"
EDITED_DOORS = ("office-n2", "office-s1")  # the operators contend on these


def _pg_cluster():
    sys.path.insert(0, str(REPO / "tests" / "app"))
    from pg_cluster import PgCluster  # the suite's throw-away cluster: initdb + pg_ctl on a free loopback port

    return PgCluster().start()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Server:
    def __init__(self, database_url: str, workers: int, data_dir: Path, log: Path, live_replan: bool):
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, DOORKIT_LIVE_REPLAN=str(live_replan).lower(), DOORKIT_DEFAULT_DETECTOR="prior")
        env.pop("DOORKIT_API_TOKEN", None)  # loopback, open writes
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", "serve", "--workers", str(workers), "--port", str(self.port),
             "--data-dir", str(data_dir), "--database-url", database_url, "--no-viser", "--log-level", "warning"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=open(log, "ab"), start_new_session=True)
        deadline, seen = time.monotonic() + 300, None
        while time.monotonic() < deadline:
            try:
                health = httpx.get(f"{self.url}/api/health", timeout=2)
                seen = health.json()["worker"] if health.status_code == 200 else health.status_code
                if health.status_code == 200 and len(seen["workers"]) >= workers:
                    return
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None:
                break
            time.sleep(0.3)
        self.stop()
        raise RuntimeError(f"the server did not start (exit status {self.proc.poll()}, last health {seen}); "
                           f"log: {log.read_text()[-2000:]}")

    def worker_pids(self, database_url: str) -> list[int]:
        import psycopg

        dsn = database_url.replace("postgresql+psycopg://", "postgresql://")
        with psycopg.connect(dsn) as conn:
            return [r[0] for r in conn.execute("SELECT pid FROM service_workers ORDER BY id")]

    def stop(self) -> None:
        import signal

        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        except ProcessLookupError:
            pass


def _cpu_seconds(pids: list[int]) -> dict[int, float]:
    import psutil

    out = {}
    for pid in pids:
        try:
            t = psutil.Process(pid).cpu_times()
            out[pid] = t.user + t.system
        except psutil.NoSuchProcess:
            out[pid] = float("nan")
    return out


def _children(pids: list[int]) -> list[int]:
    """The workers' child processes (their planner processes)."""
    import psutil

    out = []
    for pid in pids:
        try:
            out += [c.pid for c in psutil.Process(pid).children(recursive=True)]
        except psutil.NoSuchProcess:
            pass
    return out


# ---------------------------------------------------------------- set-up


def _prepare(url: str, n_robots: int, width: int, height: int, seed: int) -> dict:
    from app.robot_client import SimFrameSource, frame_npz
    from pipeline.sim import SimConfig

    with httpx.Client(base_url=url, timeout=60) as http:
        files = {"yaml": open(OFFICE / "office.yaml", "rb"), "image": open(OFFICE / "office.pgm", "rb"),
                 "walls": open(OFFICE / "walls.json", "rb")}
        map_id = http.post("/api/maps", files=files).raise_for_status().json()["id"]
        doors = {}
        for path in sorted((OFFICE / "doors").glob("*.json")):
            spec = json.loads(path.read_text())
            doors[spec["name"]] = http.post("/api/doors", json={"map_id": map_id, "spec": spec}).raise_for_status().json()
        robots = []
        for i in range(n_robots):
            source = SimFrameSource(seed=seed + i, n_views=4, config=SimConfig(image_width=width, image_height=height))
            frames, it = [], source.frames()
            for _ in range(6):  # approach and back off, rendered now: the load clock measures the server only
                frames.append(frame_npz(next(it)))
            door = http.post("/api/doors", json={"spec": dict(source.prior_spec, name=f"fleet-{i}")})
            robot = http.post("/api/robots", json={"name": f"fleet-robot-{i}"})
            robots.append({"robot_id": robot.raise_for_status().json()["id"],
                           "door_id": door.raise_for_status().json()["id"], "frames": frames})
        # warm-up, not measured: every worker loads its detector and plans once before the clock starts
        plan_door = doors[PLAN_DOOR]["id"]
        for _ in range(4):
            http.post(f"/api/doors/{plan_door}/plans", json={"face": PLAN_FACE, "base_start_xytheta": PLAN_BASE})
    warm = [threading.Thread(target=_warm_up, args=(url, r)) for r in robots]
    for t in warm:
        t.start()
    for t in warm:
        t.join()
    return {"map_id": map_id, "doors": doors, "robots": robots}


def _warm_up(url: str, robot: dict, n: int = 2) -> None:
    """A robot's first frames, each answered before the next (not measured)."""
    from websockets.sync.client import connect

    ws_url = url.replace("http://", "ws://") + f"/api/robots/{robot['robot_id']}/stream?door_id={robot['door_id']}"
    with connect(ws_url, max_size=None, open_timeout=30, close_timeout=5, compression=None) as ws:
        for frame in robot["frames"][:n]:
            ws.send(frame)
            ws.recv(timeout=120)


# ---------------------------------------------------------------- load


def _robot(url: str, robot: dict, rate_hz: float, stop: threading.Event, out: dict) -> None:
    from websockets.sync.client import connect

    ws_url = url.replace("http://", "ws://") + f"/api/robots/{robot['robot_id']}/stream?door_id={robot['door_id']}"
    sent_at: dict[int, float] = {}
    latencies, answered, errors, reported, process_ms = [], set(), [0], [0], []
    with connect(ws_url, max_size=None, open_timeout=30, close_timeout=5, compression=None) as ws:

        def receive():
            stopped_at = None
            while True:
                if stop.is_set():
                    stopped_at = stopped_at or time.monotonic()
                    if len(answered) + reported[0] >= len(sent_at) or time.monotonic() - stopped_at > 20:
                        return  # every frame accounted for (or 20 s of waiting for the last ones)
                try:
                    reply = json.loads(ws.recv(timeout=0.5))
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - the socket closed
                    return
                frame = reply.get("frame")
                if frame is None:
                    continue
                if frame in sent_at:
                    latencies.append(time.monotonic() - sent_at[frame])
                answered.add(frame)
                if reply.get("process_ms") is not None:
                    process_ms.append(float(reply["process_ms"]))
                errors[0] += reply.get("type") == "error"
                reported[0] = max(reported[0], int(reply.get("dropped") or 0))

        receiver = threading.Thread(target=receive, daemon=True)
        receiver.start()
        period, next_t, k = 1.0 / rate_hz, time.monotonic(), 0
        while not stop.is_set():
            k += 1
            sent_at[k] = time.monotonic()
            ws.send(robot["frames"][(k - 1) % len(robot["frames"])])
            next_t += period
            stop.wait(max(0.0, next_t - time.monotonic()))
        receiver.join(timeout=40)  # the last answers come in
    out.update(sent=len(sent_at), answered=len(answered), errors=errors[0], dropped=reported[0],
               silent_drops=len(sent_at) - len(answered) - reported[0], latencies=latencies,
               process_ms=process_ms)


def _operator(url: str, k: int, prepared: dict, stop: threading.Event, out: dict, rng: np.random.Generator) -> None:
    writes, conflicts, plans, plan_failures, other = [], 0, 0, 0, {}
    plan_door = prepared["doors"][PLAN_DOOR]["id"]
    with httpx.Client(base_url=url, timeout=120) as http:
        i = 0
        while not stop.is_set():
            i += 1
            name = EDITED_DOORS[int(rng.integers(len(EDITED_DOORS)))]
            door_id = prepared["doors"][name]["id"]
            door = http.get(f"/api/doors/{door_id}").json()
            spec = dict(door["spec"], name=f"{name}-op{k}-{i}")
            r = http.patch(f"/api/doors/{door_id}", json={"spec": spec}, headers={"If-Match": f'"{door["version"]}"'})
            if r.status_code == 200:
                writes.append((door_id, r.json()["version"], spec["name"]))
            elif r.status_code == 409:
                conflicts += 1
            else:
                other[r.status_code] = other.get(r.status_code, 0) + 1
            r = http.post(f"/api/doors/{plan_door}/plans", json={"face": PLAN_FACE, "base_start_xytheta": PLAN_BASE})
            if r.status_code == 201 and r.json().get("status") == "ok":
                plans += 1
            else:
                plan_failures += 1
    out.update(writes=writes, conflicts=conflicts, plans=plans, plan_failures=plan_failures, other_statuses=other)


def _lost_updates(url: str, prepared: dict, operators: list[dict]) -> int:
    """Successful writes the doors' version history does not account for."""
    lost = 0
    with httpx.Client(base_url=url, timeout=30) as http:
        for name in EDITED_DOORS:
            door_id, v0 = prepared["doors"][name]["id"], prepared["doors"][name]["version"]
            mine = sorted((v, n) for o in operators for d, v, n in o["writes"] if d == door_id)
            final = http.get(f"/api/doors/{door_id}").json()
            versions = [v for v, _ in mine]
            expected = list(range(v0 + 1, v0 + 1 + len(mine)))
            lost += len(set(expected) - set(versions)) + (len(versions) - len(set(versions)))
            if final["version"] != v0 + len(mine) or (mine and final["spec"]["name"] != mine[-1][1]):
                lost += max(1, abs(final["version"] - v0 - len(mine)))
    return lost


def run_fleet(database_url: str, workers: int, args, data_dir: Path, log: Path) -> dict:
    server = _Server(database_url, workers, data_dir, log, args.live_replan)
    try:
        prepared = _prepare(server.url, args.robots, args.width, args.height, args.seed)
        pids = server.worker_pids(database_url)
        stop = threading.Event()
        robot_out = [dict() for _ in prepared["robots"]]
        operator_out = [dict() for _ in range(args.operators)]
        threads = [threading.Thread(target=_robot, args=(server.url, r, args.rate, stop, o))
                   for r, o in zip(prepared["robots"], robot_out)]
        threads += [threading.Thread(target=_operator, args=(server.url, k, prepared, stop, o,
                                                             np.random.default_rng(args.seed + 100 + k)))
                    for k, o in enumerate(operator_out)]
        planners = _children(pids)
        cpu0, t0 = _cpu_seconds(pids + planners), time.monotonic()
        for t in threads:
            t.start()
        stop.wait(args.duration)
        stop.set()
        wall = time.monotonic() - t0
        cpu1 = _cpu_seconds(pids + planners)
        for t in threads:
            t.join(timeout=120)
        lat = np.asarray([x for o in robot_out for x in o.get("latencies", [])]) * 1e3
        plans = sum(o.get("plans", 0) for o in operator_out)
        process = [x for o in robot_out for x in o.get("process_ms", [])]
        return {
            "workers": workers, "robots": args.robots, "operators": args.operators, "rate_hz": args.rate,
            "image": f"{args.width}x{args.height}", "duration_s": round(wall, 1),
            "frames_sent": sum(o.get("sent", 0) for o in robot_out),
            "frames_answered": sum(o.get("answered", 0) for o in robot_out),
            "frames_dropped": sum(o.get("dropped", 0) for o in robot_out),
            "silent_drops": sum(o.get("silent_drops", 0) for o in robot_out),
            "frame_errors": sum(o.get("errors", 0) for o in robot_out),
            "latency_ms": {"p50": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
                           "p99": round(float(np.percentile(lat, 99)), 1) if lat.size else None,
                           "max": round(float(lat.max()), 1) if lat.size else None,
                           "server_process_p50": round(float(np.median(process)), 1) if process else None},
            "edits": sum(len(o.get("writes", [])) for o in operator_out),
            "conflicts_409": sum(o.get("conflicts", 0) for o in operator_out),
            "lost_updates": _lost_updates(server.url, prepared, operator_out),
            "plans": plans, "plans_per_min": round(plans / wall * 60, 1),
            "plan_failures": sum(o.get("plan_failures", 0) for o in operator_out),
            "cpu_per_worker": [round((cpu1[p] - cpu0[p]) / wall, 2) for p in pids],
            "cpu_planners": round(sum(cpu1[p] - cpu0[p] for p in planners) / wall, 2),
            "load_avg_1m": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count(),
        }
    finally:
        server.stop()


def _table(reports: list[dict]) -> str:
    lines = ["| workers | robots × Hz | operators | frames sent / answered / dropped / silent | detection p50 / p99 [ms] "
             "| edits / 409 / lost | plans/min | CPU per worker [cores] | CPU of the planner processes [cores] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in reports:
        lines.append(f"| {r['workers']} | {r['robots']} × {r['rate_hz']:g} | {r['operators']} | {r['frames_sent']} / "
                     f"{r['frames_answered']} / {r['frames_dropped']} / {r['silent_drops']} | {r['latency_ms']['p50']} / "
                     f"{r['latency_ms']['p99']} | {r['edits']} / {r['conflicts_409']} / {r['lost_updates']} | "
                     f"{r['plans_per_min']} | {', '.join(f'{c:.2f}' for c in r['cpu_per_worker'])} | "
                     f"{r['cpu_planners']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.bench_fleet", description=__doc__.split("\n")[0])
    parser.add_argument("--robots", type=int, default=8)
    parser.add_argument("--operators", type=int, default=4)
    parser.add_argument("--workers", default="1,4", help="worker counts to run, comma-separated (default 1,4)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of load per worker count (≤ 600)")
    parser.add_argument("--rate", type=float, default=2.0, help="frames per second per robot")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--live-replan", action="store_true", help="let live estimates trigger plans (default off)")
    parser.add_argument("--database-url", help="an empty PostgreSQL database (default: a throw-away cluster)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        counts = [int(w) for w in args.workers.split(",")]
    except ValueError:
        parser.error("--workers: comma-separated integers, e.g. 1,4")
    if not (1 <= args.robots <= 64 and 0 <= args.operators <= 32 and 0 < args.duration <= 600
            and 0 < args.rate <= 30 and all(1 <= w <= 16 for w in counts)):
        parser.error("bounds: 1-64 robots, 0-32 operators, duration (0, 600] s, rate (0, 30] Hz, 1-16 workers")
    if args.database_url and len(counts) > 1:
        parser.error("--database-url: one worker count per database (it must start empty)")
    cluster = None if args.database_url else _pg_cluster()
    reports = []
    try:
        with tempfile.TemporaryDirectory(prefix="doorkit-fleet-") as tmp:
            for workers in counts:
                url = args.database_url or cluster.create_database(f"fleet_{workers}_{os.getpid()}")
                report = run_fleet(url, workers, args, Path(tmp) / f"data-{workers}", Path(tmp) / f"serve-{workers}.log")
                reports.append(report)
                if not args.json:
                    print(json.dumps(report), file=sys.stderr, flush=True)
    finally:
        if cluster is not None:
            cluster.stop()
    print(json.dumps(reports) if args.json else _table(reports))
    return 0


if __name__ == "__main__":
    sys.exit(main())
