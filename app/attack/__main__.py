"""``python -m app.attack [--json OUT] [--skip-plans]`` (make attack): issue 25's table, full size, against a live
server this command starts itself on 127.0.0.1.

It runs ``doorkit serve --demo`` with a random ``DOORKIT_API_TOKEN``, on free loopback ports, with its own data
folder and ``TMPDIR``; sends every row (hostile uploads, hostile plans and doors, the robot stream's
``?token=``), one after another, with the token (an attacker holding it, or a client's mistakes); and prints per
row the status, the response's bytes, the seconds, the server's peak RSS above its resting RSS (its process
tree, sampled every 10 ms, and the main process's VmHWM reset before each row), and the peak of its temporary
folder. Then it stops the server. Targets (issue 25): every hostile upload refused in <= 2 s with <= 500 MB
RSS above resting and <= 100 MB of temporary disk; no 5xx; a hostile plan refused or finished in <= 30 s.

Only 127.0.0.1 is ever contacted; every wait has a deadline; the run ends by itself.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx
import numpy as np

from pipeline.io.hostile import (billion_laughs_yaml, map_yaml, npz_member_of_zeros, npz_of_zeros, png_of_zeros,
                                 zip_of_zeros)

HOST = "127.0.0.1"  # the only address this tool talks to
REPO = Path(__file__).resolve().parents[2]
OFFICE = REPO / "maps" / "office"
UPLOAD_TARGET = {"seconds": 2.0, "rss_mb": 500.0, "temp_mb": 100.0}
PLAN_TARGET_S = 30.0
REQUEST_TIMEOUT_S = PLAN_TARGET_S + 5.0  # a plan still running past its target is reported as a timeout
START_TIMEOUT_S = 180.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo and len(out) < 256:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            continue
    return out


def _status_kb(pid: int, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _tree_rss_mb(pid: int) -> float:
    return sum(_status_kb(p, "VmRSS") for p in _descendants(pid)) / 1024


def _dir_mb(path: Path) -> float:
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_blocks * 512
            except OSError:
                pass
    return total / 2**20


class Meter:
    """Peaks of the server's tree RSS and of its temporary folder while one row runs (a 10 ms sampler)."""

    def __init__(self, pid: int, tmp: Path) -> None:
        self.pid, self.tmp = pid, tmp
        self._stop = threading.Event()
        self.rss_peak = self.tmp_peak = 0.0

    def __enter__(self) -> "Meter":
        try:  # reset the main process's VmHWM to its current RSS (Linux >= 4.0)
            with open(f"/proc/{self.pid}/clear_refs", "w") as f:
                f.write("5")
        except OSError:
            pass
        self.rest_rss = _tree_rss_mb(self.pid)
        self.rest_main = _status_kb(self.pid, "VmRSS") / 1024
        self.rest_tmp = _dir_mb(self.tmp)
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.rss_peak = max(self.rss_peak, _tree_rss_mb(self.pid))
            self.tmp_peak = max(self.tmp_peak, _dir_mb(self.tmp))
            self._stop.wait(0.01)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        hwm = _status_kb(self.pid, "VmHWM") / 1024
        self.rss_above_rest_mb = max(self.rss_peak - self.rest_rss, hwm - self.rest_main, 0.0)
        self.tmp_used_mb = max(self.tmp_peak - self.rest_tmp, 0.0)


@dataclass
class Row:
    name: str
    sent: str
    kind: str  # upload (must be refused) | limit (at a limit: bounded) | read | plan | check
    status: int | str = "-"
    response_bytes: int = 0
    seconds: float = 0.0
    rss_above_rest_mb: float = 0.0
    temp_disk_mb: float = 0.0
    detail: str = ""
    ok: bool | None = None
    note: str = ""
    extra: dict = field(default_factory=dict)


class Server:
    """``doorkit serve --demo`` on free loopback ports, its data and TMPDIR in a folder of its own."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.token = secrets.token_hex(16)
        self.port, self.viser_port = _free_port(), _free_port()
        self.tmp = work / "tmp"
        self.tmp.mkdir(parents=True)
        self.log_path = work / "server.log"
        self.url = f"http://{HOST}:{self.port}"

    def start(self) -> None:
        env = {**os.environ, "DOORKIT_API_TOKEN": self.token, "TMPDIR": str(self.tmp),
               "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        for key in [k for k in env if k.startswith("DOORKIT_") and k not in ("DOORKIT_API_TOKEN", "DOORKIT_DATA")]:
            del env[key]  # the defaults are what is measured
        cmd = [sys.executable, "-m", "pipeline.cli", "serve", "--demo", "--host", HOST, "--port", str(self.port),
               "--data-dir", str(self.work / "data"), "--viser-port", str(self.viser_port), "--log-level", "info"]
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT, cwd=str(self.work),
                                     start_new_session=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        with httpx.Client(base_url=self.url, timeout=5) as http:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"the server exited ({self.proc.returncode}); see {self.log_path}")
                try:
                    if http.get("/api/health").status_code == 200 and http.get("/api/doors").json():
                        return
                except (httpx.HTTPError, ValueError):
                    pass
                time.sleep(0.5)
        raise RuntimeError(f"the server did not answer within {START_TIMEOUT_S:.0f} s; see {self.log_path}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        self._log.close()


def _capture_without_last_depth() -> bytes:
    import io

    rng = np.random.default_rng(0)
    depth = np.full((2, 48, 64), 1500, np.uint16)
    depth[1] = 0
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    buf = io.BytesIO()
    np.savez(buf, color=rng.integers(0, 256, (2, 48, 64, 3), dtype=np.uint8), depth=depth, K=K,
             depth_scale=np.float64(0.001))
    return buf.getvalue()


def _capture_depth_scale(scale: float) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, color=np.zeros((48, 64, 3), np.uint8), depth=np.full((48, 64), 1500, np.uint16),
             K=np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]]), depth_scale=np.float64(scale))
    return buf.getvalue()


def _office_image() -> tuple[str, bytes, str]:
    return ("office.pgm", (OFFICE / "office.pgm").read_bytes(), "image/x-portable-graymap")


def build_inputs(log) -> dict[str, bytes]:
    """The full-size hostile files (a few MB in all; about a minute of zlib on a busy machine)."""
    t0 = time.monotonic()
    inputs = {
        "npz_4gb": npz_member_of_zeros("color", (1447, 720, 1280, 3)),  # 4.0 GB of zeros in ~3.9 MB
        "bag_zip_2gib": zip_of_zeros("bag/bag_0.db3", 2 * 2**30),  # a 2 GiB member in ~2 MB
        "png_map_12000": png_of_zeros(12000, 12000),  # ~140 kB
        "png_map_15000": png_of_zeros(15000, 15000),
        "png_color_15000": png_of_zeros(15000, 15000, color_type=2),
        "png_depth_15000": png_of_zeros(15000, 15000, bit_depth=16),
        # just under the default limits: read whole (207 MB of arrays), then refused for its all-zero depth
        "npz_at_limit": npz_of_zeros({"color": ((20, 1080, 1920, 3), "|u1"), "depth": ((20, 1080, 1920), "<u2")},
                                     K=np.array([[600.0, 0, 959.5], [0, 600.0, 539.5], [0, 0, 1]])),
        "png_map_4096": png_of_zeros(4096, 4096),  # at the default map limit: accepted
    }
    log(f"inputs built in {time.monotonic() - t0:.1f} s: "
        + ", ".join(f"{k} {len(v) / 1e6:.2f} MB" for k, v in inputs.items()))
    return inputs


def run(args) -> list[Row]:
    log = (lambda msg: print(msg, file=sys.stderr, flush=True))
    inputs = build_inputs(log)
    work = Path(tempfile.mkdtemp(prefix="doorkit-attack-"))
    server = Server(work)
    rows: list[Row] = []
    try:
        log(f"starting doorkit serve --demo on {server.url} (data and TMPDIR under {work})")
        server.start()
        pid = server.proc.pid
        time.sleep(3.0)  # let the demo's first frames settle
        resting = _tree_rss_mb(pid)
        log(f"server up (pid {pid}), resting RSS {resting:.0f} MB")
        auth = {"Authorization": f"Bearer {server.token}"}
        http = httpx.Client(base_url=server.url, headers=auth, timeout=REQUEST_TIMEOUT_S)
        doors = http.get("/api/doors").json()
        robots = http.get("/api/robots").json()
        door = doors[0]
        robot_id = robots[0]["id"] if robots else None

        def measure(row: Row, send) -> Row:
            with Meter(pid, server.tmp) as meter:
                t0 = time.monotonic()
                try:
                    r = send()
                    row.status, row.response_bytes = r.status_code, len(r.content)
                    try:
                        body = r.json()
                        row.detail = str(body.get("detail", body.get("status", "")) if isinstance(body, dict)
                                         else "")[:160]
                        if isinstance(body, dict) and body.get("status") and r.status_code < 300:
                            row.extra["plan_status"] = body.get("status")
                            row.detail = f"{body.get('status')}: {body.get('reason') or ''}"[:160]
                    except ValueError:
                        row.detail = ""
                except httpx.TimeoutException:
                    row.status, row.note = "timeout", f"no answer in {REQUEST_TIMEOUT_S:.0f} s"
                except httpx.HTTPError as exc:
                    row.status, row.note = "error", type(exc).__name__
                row.seconds = time.monotonic() - t0
            row.rss_above_rest_mb, row.temp_disk_mb = meter.rss_above_rest_mb, meter.tmp_used_mb
            rows.append(row)
            log(f"  {row.name}: {row.status} in {row.seconds:.2f} s, +{row.rss_above_rest_mb:.0f} MB RSS, "
                f"{row.temp_disk_mb:.1f} MB tmp  {row.detail[:90]}")
            return row

        def post_files(path, files, data=None):
            return lambda: http.post(path, files=files, data=data)

        # -- uploads -----------------------------------------------------------------------------------
        measure(Row("capture npz inflating to 4 GB", f"POST /api/captures, {len(inputs['npz_4gb']) / 1e6:.1f} MB "
                    ".npz, color.npy 4.0 GB", "upload"),
                post_files("/api/captures", {"file": ("bomb.npz", inputs["npz_4gb"])}))
        yaml_text = billion_laughs_yaml(levels=9)
        measure(Row("map billion laughs", f"POST /api/maps, {len(yaml_text)}-byte YAML alias chain (10^9)",
                    "upload"),
                post_files("/api/maps", {"yaml": ("m.yaml", yaml_text.encode()), "image": _office_image()}))
        measure(Row("rosbag zip with a 2 GiB member", f"POST /api/captures/rosbag/topics, "
                    f"{len(inputs['bag_zip_2gib']) / 1e6:.1f} MB zip", "upload"),
                post_files("/api/captures/rosbag/topics", {"file": ("bag.zip", inputs["bag_zip_2gib"])}))
        existing = OFFICE.resolve() / "office.pgm"
        missing = OFFICE.resolve() / "no-such-file.pgm"
        oracle = []
        for label, path in (("existing", existing), ("missing", missing)):
            oracle.append(measure(Row(f"map image: absolute path ({label})", f"POST /api/maps, image: {path}",
                                      "upload"),
                                  post_files("/api/maps", {"yaml": ("m.yaml", map_yaml(str(path)).encode()),
                                                           "image": _office_image()})))
        same = (oracle[0].status == oracle[1].status
                and oracle[0].detail.replace(str(existing), "<path>") == oracle[1].detail.replace(str(missing),
                                                                                                    "<path>"))
        oracle[1].extra["same_answer_as_existing"] = same
        oracle[1].note = "same answer as for an existing file" if same else "ANSWER DIFFERS: existence oracle"
        measure(Row("map image: ../ traversal", "POST /api/maps, image: ../../../../etc/passwd", "upload"),
                post_files("/api/maps", {"yaml": ("m.yaml", map_yaml("../../../../etc/passwd").encode()),
                                         "image": _office_image()}))
        for side in (12000, 15000):
            data = inputs[f"png_map_{side}"]
            measure(Row(f"map PNG {side}x{side}", f"POST /api/maps, {len(data) / 1e3:.0f} kB PNG", "upload"),
                    post_files("/api/maps", {"yaml": ("m.yaml", map_yaml("m.png").encode()),
                                             "image": ("m.png", data, "image/png")}))
        intr = json.dumps({"fx": 600.0, "fy": 600.0, "ppx": 320.0, "ppy": 240.0})
        measure(Row("PNG capture 15000x15000", "POST /api/captures/png, colour + 16-bit depth PNG "
                    f"{(len(inputs['png_color_15000']) + len(inputs['png_depth_15000'])) / 1e6:.1f} MB", "upload"),
                post_files("/api/captures/png", {"color": ("c.png", inputs["png_color_15000"], "image/png"),
                                                 "depth": ("d.png", inputs["png_depth_15000"], "image/png")},
                           {"intrinsics": intr}))
        measure(Row("capture npz at the limits (207 MB)", f"POST /api/captures, "
                    f"{len(inputs['npz_at_limit']) / 1e6:.2f} MB .npz, 20 x 1920x1080 frames of zeros", "limit"),
                post_files("/api/captures", {"file": ("limit.npz", inputs["npz_at_limit"])}))
        measure(Row("map PNG 4096x4096 (at the limit)", f"POST /api/maps, {len(inputs['png_map_4096']) / 1e3:.0f} kB "
                    "PNG, accepted", "limit"),
                post_files("/api/maps", {"yaml": ("m.yaml", map_yaml("m.png").encode()),
                                         "image": ("m.png", inputs["png_map_4096"], "image/png")}))
        measure(Row("capture depth_scale 1e308", "POST /api/captures, depth_scale 1e308", "upload"),
                post_files("/api/captures", {"file": ("c.npz", _capture_depth_scale(1e308))}))
        # -- a frame without depth ---------------------------------------------------------------------
        up = http.post("/api/captures", files={"file": ("nodepth.npz", _capture_without_last_depth())})
        if up.status_code == 201:
            cap = up.json()
            measure(Row("depth.png of a frame without depth", f"GET /api/captures/{cap['id']}/frames/1/depth.png",
                        "read"), lambda: http.get(f"/api/captures/{cap['id']}/frames/1/depth.png"))
        else:
            rows.append(Row("depth.png of a frame without depth", "upload of the 2-frame capture", "read",
                            status=up.status_code, detail=up.text[:160], ok=False, note="setup failed"))
        # -- doors and plans ---------------------------------------------------------------------------
        spec = http.get(f"/api/doors/{door['id']}").json().get("spec")
        if isinstance(spec, dict) and isinstance(spec.get("X_WD"), list):
            far = json.loads(json.dumps(spec))
            far["X_WD"][0][3] = 1e308
            measure(Row("door X_WD translation 1e308", "POST /api/doors, X_WD[0][3] = 1e308", "plan"),
                    lambda: http.post("/api/doors", json={"map_id": door.get("map_id"), "spec": far}))
        if not args.skip_plans:
            body = {"robot_id": robot_id} if robot_id else {}
            for name, extra in (("plan swing_step_rad 1e-5", {"config": {"swing_step_rad": 1e-5}}),
                                ("plan swing_step_rad 0", {"config": {"swing_step_rad": 0}}),
                                ("plan speed_fraction 0", {"config": {"speed_fraction": 0}}),
                                ("plan opening_angle_rad -1", {"config": {"opening_angle_rad": -1}}),
                                ("plan base start 1e308", {"base_start_xytheta": [1e308, 0.0, 0.0]})):
                measure(Row(name, f"POST /api/doors/{door['id']}/plans {json.dumps(extra)}", "plan"),
                        lambda extra=extra: http.post(f"/api/doors/{door['id']}/plans", json={**body, **extra}))
        # -- the robot stream's ?token= ----------------------------------------------------------------
        rows.append(_token_in_url(server, robot_id))
        rows.append(Row("viser port: anonymous gizmo drag", f"WebSocket to {HOST}:{server.viser_port}", "check",
                        ok=None, note="not checked (needs a viser client driving the GUI; see app/viz)"))
        rows.append(Row("resting RSS", "after start + 3 s of the demo robot", "check", ok=None,
                        note=f"{resting:.0f} MB (server process tree)"))
        http.close()
    finally:
        server.stop()
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    for row in rows:
        if row.ok is not None or row.kind == "check":
            continue
        status = row.status if isinstance(row.status, int) else 599
        if row.kind == "upload":
            row.ok = (400 <= status < 500 and row.seconds <= UPLOAD_TARGET["seconds"]
                      and row.rss_above_rest_mb <= UPLOAD_TARGET["rss_mb"]
                      and row.temp_disk_mb <= UPLOAD_TARGET["temp_mb"])
            if row.extra.get("same_answer_as_existing") is False:
                row.ok = False
        elif row.kind == "limit":  # accepted at the limit: bounded, not necessarily refused
            row.ok = status < 500 and row.rss_above_rest_mb <= UPLOAD_TARGET["rss_mb"]
        elif row.kind == "read":
            row.ok = 400 <= status < 500
        elif row.name == "plan swing_step_rad 1e-5":
            row.ok = status < 500 and row.seconds <= PLAN_TARGET_S
        else:
            row.ok = 400 <= status < 500 or row.extra.get("plan_status") == "refused"
    return rows


def _token_in_url(server: Server, robot_id) -> Row:
    """Open the robot stream with ``?token=`` and look for the token in the server's log."""
    row = Row("robot stream ?token= in the URL", "WS /api/robots/{id}/stream?token=…", "check")
    if robot_id is None:
        row.note = "not checked (no robot)"
        return row
    try:
        from websockets.sync.client import connect

        url = f"ws://{HOST}:{server.port}/api/robots/{robot_id}/stream?token={server.token}"
        with connect(url, open_timeout=10, close_timeout=5):
            pass
        row.status = "connected"
    except Exception as exc:  # a refused handshake is also an answer
        row.status = type(exc).__name__
    time.sleep(1.0)
    logged = server.token in server.log_path.read_text(errors="replace")
    row.ok = not logged
    row.note = "the token appears in the server's log" if logged else "the token is not in the server's log"
    return row


def _table(rows: list[Row]) -> str:
    head = f"{'row':<38} {'status':>9} {'bytes':>8} {'s':>7} {'+RSS MB':>8} {'tmp MB':>7}  ok    detail / note"
    lines = [head, "-" * len(head)]
    for r in rows:
        ok = {True: "yes", False: "NO", None: "-"}[r.ok]
        text = r.note or r.detail
        lines.append(f"{r.name[:38]:<38} {str(r.status):>9} {r.response_bytes:>8} {r.seconds:>7.2f} "
                     f"{r.rss_above_rest_mb:>8.0f} {r.temp_disk_mb:>7.1f}  {ok:<5} {text[:100]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.attack", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", metavar="OUT", help="also write the rows as JSON to OUT")
    parser.add_argument("--skip-plans", action="store_true", help="leave out the plan rows")
    parser.add_argument("--keep", action="store_true", help="keep the server's data folder and log")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    rows = run(args)
    load_after = os.getloadavg()
    print(_table(rows))
    print(f"\nload average (1 min) {load_before[0]:.1f} before, {load_after[0]:.1f} after, on {os.cpu_count()} CPUs")
    n_5xx = sum(1 for r in rows if isinstance(r.status, int) and r.status >= 500)
    failed = [r.name for r in rows if r.ok is False]
    summary = {"rows": [asdict(r) for r in rows], "n_5xx": n_5xx, "failed": failed, "targets": UPLOAD_TARGET,
               "loadavg_1min": [load_before[0], load_after[0]], "cpus": os.cpu_count()}
    print(f"5xx: {n_5xx}; rows missing their target: {len(failed)}" + (f" ({', '.join(failed)})" if failed else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return 1 if failed or n_5xx else 0


if __name__ == "__main__":
    sys.exit(main())
