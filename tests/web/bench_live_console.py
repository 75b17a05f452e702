"""Does the console's Live tab keep up with a fleet? (not a test; docs/console.md reports its numbers)

    .venv/bin/python tests/web/bench_live_console.py [--robots 8] [--rate 2] [--seconds 30] [--json]

Starts ``doorkit serve --no-viser`` (SQLite, a temp dir), gives it ``--robots`` simulated robots (each its
own door, ``app.bench_fleet``'s robots: sim frames rendered beforehand, sent at ``--rate`` Hz without
waiting for answers), opens the console's Live tab in Chromium at 1500x950 watching robot 1 (its
pictures and plots), and measures in the page for ``--seconds``:

- long tasks (PerformanceObserver "longtask": main-thread work > 50 ms) — count, total, longest;
- frame intervals (requestAnimationFrame) — median, p95, p99, longest;
- what arrived and what was drawn: live.frame events handled per second (all robots), the watched robot's
  pictures fetched and drawn per second, plot redraws.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import CHROMIUM, CHROMIUM_ARGS, REPO, free_port  # noqa: E402

PERF_PROBE = """() => {
  window.__perf = { longtasks: [], frames: [] };
  new PerformanceObserver((list) => { for (const e of list.getEntries()) window.__perf.longtasks.push(e.duration); })
    .observe({ type: "longtask" });
  let last = performance.now();
  const tick = (t) => { window.__perf.frames.push(t - last); last = t; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  const frames = () => [...window.doorkitLive.robots.values()].reduce((n, r) => n + r.frames, 0);
  window.__perf.start = { t: performance.now(), frames: frames(), ...window.doorkitLive.counters };
  window.__perf.snapshot = () => ({ t: performance.now(), frames: frames(), ...window.doorkitLive.counters });
}"""


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", type=int, default=8)
    parser.add_argument("--rate", type=float, default=2.0, help="frames per second per robot")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured time in the page")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--tab", default="live", choices=["live", "map"],
                        help="the tab shown while measuring (map: the same events handled, no pictures drawn)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not 0 <= args.robots <= 32 or not 0 < args.seconds <= 300:
        parser.error("--robots 1..32, --seconds up to 300")
    from playwright.sync_api import sync_playwright

    from app.bench_fleet import _prepare, _robot

    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        env = dict(os.environ, PYTHONPATH=str(REPO), DOORKIT_DEFAULT_DETECTOR="prior")
        env.pop("DOORKIT_API_TOKEN", None)
        server = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--no-viser", "--port", str(port),
                                   "--data-dir", tmp, "--log-level", "warning"], cwd=REPO, env=env,
                                  stdout=subprocess.DEVNULL, stderr=open(Path(tmp) / "serve.log", "wb"))
        stop = threading.Event()
        threads, outs = [], []
        try:
            for _ in range(600):
                try:
                    if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            prepared = _prepare(url, args.robots, args.width, args.height, seed=0)
            for robot in prepared["robots"]:
                out: dict = {}
                outs.append(out)
                threads.append(threading.Thread(target=_robot, args=(url, robot, args.rate, stop, out), daemon=True))
            for t in threads:
                t.start()
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                page.goto(f"{url}/#{args.tab}")
                page.wait_for_selector("body[data-ready='1']")
                if prepared["robots"]:
                    first = prepared["robots"][0]["robot_id"]
                    page.wait_for_selector(f"#live-robots tr[data-robot-id='{first}']", state="attached", timeout=60_000)
                    page.evaluate("(id) => window.doorkitLive.watchRobot(id)", first)
                page.wait_for_timeout(3000)  # the first pictures in, then measure
                page.evaluate(PERF_PROBE)
                page.wait_for_timeout(int(1000 * args.seconds))
                perf = page.evaluate("() => ({ long: window.__perf.longtasks, frames: window.__perf.frames, "
                                     "start: window.__perf.start, end: window.__perf.snapshot() })")
                page.screenshot(path=str(Path(tmp) / "live.png"))
                browser.close()
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=45)
            server.terminate()
            server.wait(timeout=30)
    elapsed = (perf["end"]["t"] - perf["start"]["t"]) / 1000
    frames = np.asarray(perf["frames"][1:], dtype=float)
    long = np.asarray(perf["long"], dtype=float)
    report = {
        "robots": args.robots, "rate_hz": args.rate, "tab": args.tab, "measured_s": round(elapsed, 1),
        "robot_frames_sent": int(sum(o.get("sent", 0) for o in outs)),
        "answered_fraction": round(sum(o.get("answered", 0) for o in outs) / max(1, sum(o.get("sent", 0) for o in outs)), 3),
        "page_live_frames_per_s": round((perf["end"]["frames"] - perf["start"]["frames"]) / elapsed, 2),
        "watched_pictures_drawn_per_s": round((perf["end"]["drawn"] - perf["start"]["drawn"]) / elapsed, 2),
        "plot_redraws_per_s": round((perf["end"]["plotDraws"] - perf["start"]["plotDraws"]) / elapsed, 2),
        "main_thread_ms_per_s": {k: round((perf["end"][k] - perf["start"][k]) / elapsed, 2)
                                 for k in ("parseMs", "drawMs", "plotMs")},
        "picture_draw_max_ms": round(perf["end"]["drawMaxMs"], 1),
        "long_tasks": int(len(long)), "long_task_total_ms": round(float(long.sum()), 1),
        "long_task_max_ms": round(float(long.max()), 1) if len(long) else 0.0,
        "load_average_1min": round(os.getloadavg()[0], 1),
        "frame_interval_ms": {"p50": round(_pct(frames, 50), 1), "p95": round(_pct(frames, 95), 1),
                              "p99": round(_pct(frames, 99), 1), "max": round(float(frames.max()), 1)},
        "page_errors": errors,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for k, v in report.items():
            print(f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
