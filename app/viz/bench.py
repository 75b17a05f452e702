"""Benchmark of the 3D view's live path: how often a 100 k-point cloud reaches a connected viewer.

    python -m app.viz.bench [--points 100000] [--seconds 5] [--rate 0] [--json]

Starts a DoorkitScene on a free loopback port, connects a websocket client speaking viser's wire
protocol (what the browser does, minus rendering), and replaces the live cloud as fast as the
scene accepts (or at ``--rate`` Hz). Prints the update rate the scene accepted and the rate at
which complete point buffers arrived at the client, with bytes per update and the precision used.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import socket
import sys
import threading
import time

import numpy as np

__all__ = ["run_bench", "main"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _door_cloud(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A door-sized cloud (n, 3) 2.5 m in front of the origin, with colours (n, 3) uint8."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(0, 1.0, n), np.full(n, 2.5) + rng.normal(0, 0.003, n), rng.uniform(0, 2.1, n)])
    cols = rng.integers(0, 255, (n, 3), dtype=np.uint8)
    return pts, cols


class _Receiver:
    """Websocket client of the viser server: counts point buffers of the expected size as they arrive."""

    def __init__(self, url: str, point_bytes: set[int]) -> None:
        self.url = url
        self.point_bytes = point_bytes
        self.arrivals: list[float] = []
        self.bytes = 0
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    async def _run(self) -> None:
        import websockets  # noqa: PLC0415
        import zstandard  # noqa: PLC0415
        import msgspec  # noqa: PLC0415
        import viser  # noqa: PLC0415

        dctx = zstandard.ZstdDecompressor()
        async with websockets.connect(self.url, subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None) as ws:
            self.ready.set()
            while not self.stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except asyncio.TimeoutError:
                    continue
                now = time.perf_counter()
                if not isinstance(raw, bytes) or len(raw) < 16:
                    continue
                inner_len = int.from_bytes(raw[0:8], "little")
                comp_len = int.from_bytes(raw[8:16], "little")
                meta = msgspec.msgpack.decode(dctx.decompress(raw[16:16 + comp_len], max_output_size=inner_len))
                self.bytes += len(raw)
                for length in meta.get("binaryBufferLengths", ()):
                    if length in self.point_bytes:
                        self.arrivals.append(now)


def run_bench(n_points: int = 100_000, seconds: float = 5.0, rate_hz: float = 0.0, seed: int = 0) -> dict:
    from app.viz.scene import DoorkitScene  # noqa: PLC0415
    import viser  # noqa: PLC0415

    port = _free_port()
    with contextlib.redirect_stdout(sys.stderr):  # viser prints a banner; stdout stays the result
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    scene = DoorkitScene(server, urdf_path=None)
    try:
        pts, cols = _door_cloud(n_points, seed)
        point_bytes = {n_points * 3 * 2, n_points * 3 * 4}  # float16 or float32 xyz
        receiver = _Receiver(f"ws://127.0.0.1:{port}", point_bytes)
        receiver.thread.start()
        if not receiver.ready.wait(10):
            raise RuntimeError("viewer client could not connect")
        time.sleep(0.3)
        scene.update_live_cloud(pts, cols)  # first add: node creation
        time.sleep(0.3)
        receiver.arrivals.clear()
        sent = 0
        # a ring of distinct frames (sensor noise on every point), made before timing starts
        jitter = np.random.default_rng(seed + 1)
        frames = [(pts + jitter.normal(0, 0.002, pts.shape),
                   np.clip(cols.astype(int) + jitter.integers(-3, 4, cols.shape), 0, 255).astype(np.uint8))
                  for _ in range(8)]
        t0 = time.perf_counter()
        period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        while time.perf_counter() - t0 < seconds:
            scene.update_live_cloud(*frames[sent % len(frames)])
            sent += 1
            if period:
                time.sleep(max(0.0, t0 + sent * period - time.perf_counter()))
        send_s = time.perf_counter() - t0
        deadline = time.perf_counter() + 5.0
        while time.perf_counter() < deadline and len(receiver.arrivals) < sent:
            time.sleep(0.02)
        receiver.stop.set()
        receiver.thread.join(timeout=5)
        arrivals = np.array(receiver.arrivals)
        delivered_s = float(arrivals[-1] - t0) if arrivals.size else float("nan")
        gaps = np.diff(arrivals) if arrivals.size > 1 else np.array([np.nan])
        return {
            "points": n_points,
            "precision": scene.server.scene.get_handle_by_name("/live/cloud").precision,
            "seconds": round(send_s, 3),
            "updates_sent": sent,
            "updates_received": int(arrivals.size),
            "sent_hz": round(sent / send_s, 2),
            "received_hz": round(arrivals.size / delivered_s, 2) if arrivals.size else 0.0,
            "received_gap_p95_ms": round(float(np.nanpercentile(gaps, 95)) * 1000, 1),
            "mbytes_per_update": round(receiver.bytes / max(1, arrivals.size) / 1e6, 3),
            "target_hz": 10.0,
        }
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            scene.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.viz.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000, help="points per live frame")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to stream [s]")
    parser.add_argument("--rate", type=float, default=0.0, help="send rate [Hz]; 0 = as fast as possible")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = run_bench(args.points, args.seconds, args.rate, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        width = max(map(len, result))
        for key, value in result.items():
            print(f"{key.ljust(width)}  {value}")
        verdict = "meets" if result["received_hz"] >= result["target_hz"] else "MISSES"
        print(f"\nlive view at {result['points']} points: {result['received_hz']} Hz received ({verdict} the 10 Hz target)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
