"""Recording benchmark: MCAP export of a 30-frame 1280x720 capture, and the round trip back in.

    python -m app.bench_recording [--frames 30] [--width 1280] [--height 720] [--repeats 5] [--json]

The capture is a simulated door (pipeline.sim, seed 0) with a pose per frame. Export: write_recording of
the capture alone (the default RecordingConfig: raw rgb8 colour, 16UC1 depth, a 30k-point cloud per frame,
zstd level 1 on 2 threads) to a file on local disk; wall and CPU seconds, median and best of the repeats.
Round trip: the capture, its door and the estimate exported, imported back through the capture import
(app.services.captures.capture_from_bag, what POST /api/captures/rosbag runs) and detected again with the
same door, for the prior box and the learned detector: the grasp point's difference [m].
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _simulated(frames: int, width: int, height: int):
    from pipeline.sim import SimConfig, simulate

    return simulate(0, SimConfig(image_width=width, image_height=height), n_frames=frames)


def export_timing(capture, repeats: int, out: Path) -> dict:
    from pipeline.recording.writer import RecordingConfig, write_recording

    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        summary = write_recording(out, capture=capture, config=RecordingConfig())
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"frames": capture.n_frames, "width": capture.width, "height": capture.height,
            "wall_s_median": round(float(np.median(wall)), 3), "wall_s_best": round(min(wall), 3),
            "cpu_s_median": round(float(np.median(cpu)), 3), "bytes": out.stat().st_size,
            "raw_bytes": int(capture.color.nbytes + capture.depth.nbytes), "messages": sum(summary.counts.values()),
            "cores": os.cpu_count()}


def round_trip(sample, detector_name: str) -> dict:
    import io

    from app.services.captures import capture_from_bag
    from app.services.pipeline_bridge import load_detector
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle
    from pipeline.recording.writer import write_recording

    detector = load_detector(detector_name)
    first = detect_handle(sample.capture, sample.prior, detector, DetectConfig())
    buf = io.BytesIO()
    write_recording(buf, capture=sample.capture, door=sample.prior, estimate=first)
    t0 = time.perf_counter()
    again = capture_from_bag(buf.getvalue(), "recording.mcap", color_topic="/camera/color/image_raw",
                             depth_topic="/camera/aligned_depth_to_color/image_raw",
                             info_topic="/camera/color/camera_info", max_frames=sample.capture.n_frames)
    import_s = time.perf_counter() - t0
    second = detect_handle(again, sample.prior, detector, DetectConfig())
    out = {"detector": detector_name, "found": [bool(first.found), bool(second.found)], "import_s": round(import_s, 3),
           "max_abs_X_WC_diff": float(np.max(np.abs(again.X_WC - sample.capture.X_WC))),
           "images_identical": bool(np.array_equal(again.color, sample.capture.color)
                                    and np.array_equal(again.depth, sample.capture.depth))}
    if first.found and second.found:
        out["p_WH_diff_m"] = float(np.linalg.norm(np.asarray(second.p_WH) - np.asarray(first.p_WH)))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.bench_recording", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    sample = _simulated(args.frames, args.width, args.height)
    with tempfile.TemporaryDirectory(prefix="doorkit-bench-") as tmp:
        export = export_timing(sample.capture, args.repeats, Path(tmp) / "capture.mcap")
    trips = [round_trip(sample, name) for name in ("prior", "torch")]
    report = {"export": export, "round_trip": trips}
    if args.json:
        print(json.dumps(report))
    else:
        e = export
        print(f"export {e['frames']} x {e['width']}x{e['height']}: {e['wall_s_median']:.2f} s median wall "
              f"({e['wall_s_best']:.2f} s best, {e['cpu_s_median']:.2f} s CPU), {e['bytes'] / 2**20:.0f} MiB "
              f"of {e['raw_bytes'] / 2**20:.0f} MiB raw, {e['cores']} cores")
        for t in trips:
            diff = f"{t['p_WH_diff_m'] * 1e3:.2e} mm" if "p_WH_diff_m" in t else "not found"
            print(f"round trip ({t['detector']}): grasp point moved {diff}; images identical {t['images_identical']}; "
                  f"import {t['import_s']:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
