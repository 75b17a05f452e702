"""``doorkit bench``: median / p95 ms per perception stage on simulated 1280x720 frames, ours
(``refined`` and ``paper`` via detect_handle) side by side with a paper-faithful baseline
(scikit-learn RANSACRegressor on all pixels + scikit-learn DBSCAN(eps=0.02, min_samples=3)) in
the same process on the same frames, and the ratio baseline / ours.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pipeline.eval.baseline import BaselineConfig, paper_baseline
from pipeline.sim.config import SimConfig
from pipeline.sim.sample import door_seed, simulate

STAGES = ("plane", "box", "points", "cluster", "refine", "total")
GEOMETRY_TARGET_MS = 20.0  # the geometry alone, the handle boxed by the map (--detector prior)
NETWORK_TARGET_MS = 33.0  # the whole detection with the learned network boxing the handle (--detector learned)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=20, help="frames (doors) to time")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the doors")
    parser.add_argument("--width", type=int, default=1280, help="image width [px]")
    parser.add_argument("--height", type=int, default=720, help="image height [px]")
    parser.add_argument("--no-baseline", action="store_true", help="time ours only")
    parser.add_argument("--detector", choices=("prior", "learned"), default="prior",
                        help="prior: the map's handle boxes it (geometry only, target 20 ms); learned: the shipped "
                             "network boxes it on its own 2 threads, its time in the box stage (target 33 ms)")
    parser.add_argument("--no-map", action="store_true",
                        help="with --detector learned: detect without the door (the network runs before the plane, "
                             "which is fitted around its box)")
    parser.add_argument("--json", action="store_true", help="print JSON")


def _stats(values: list[float]) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "mean": float(v.mean())}


def run(args: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    from pipeline.eval.sweep import load_detector
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle

    if args.n < 1:
        raise ValueError(f"--n: must be >= 1, got {args.n}")
    detector = load_detector(args.detector)
    if args.no_map and detector is None:
        raise ValueError("--no-map: needs --detector learned (without a map nothing else boxes the handle)")
    target_ms = NETWORK_TARGET_MS if detector is not None else GEOMETRY_TARGET_MS
    if detector is not None:
        args.no_baseline = True  # the baseline boxes by the map: beside a network's time, the ratio would say nothing
    sim = SimConfig(image_width=args.width, image_height=args.height, render_color="flat")
    samples = [simulate(door_seed(args.seed, i), sim) for i in range(args.n)]
    timings = {"refined": {s: [] for s in STAGES}, "paper": {s: [] for s in STAGES}, "baseline": {s: [] for s in STAGES}}
    errors = {k: [] for k in timings}
    found = {k: 0 for k in timings}
    stages_ours = ("select", "plane", "box", "points", "cluster", "refine", "fuse", "total")
    for k in ("refined", "paper"):
        timings[k] = {s: [] for s in stages_ours}
    if detector is not None:  # warm: the network's first run allocates its buffers
        detect_handle(samples[0].capture, samples[0].prior, detector, DetectConfig(seed=0))
    with threadpool_limits(1):  # single-threaded geometry, like one eval worker (the network has its own threads)
        for i, sample in enumerate(samples):
            door = None if args.no_map else sample.prior
            for method in ("refined", "paper"):
                est = detect_handle(sample.capture, door, detector, DetectConfig(method=method, seed=i))
                for s in stages_ours:
                    timings[method][s].append(est.timing_ms.get(s, 0.0))
                if est.found:
                    found[method] += 1
                    errors[method].append(float(np.linalg.norm(est.p_WH - sample.truth.p_WH) * 1e3))
            if not args.no_baseline:
                res = paper_baseline(sample.capture, sample.prior, 0, BaselineConfig(seed=i))
                for s in STAGES:
                    timings["baseline"][s].append(res.timing_ms.get(s, 0.0))
                if res.found:
                    found["baseline"] += 1
                    errors["baseline"].append(float(np.linalg.norm(res.p_WH - sample.truth.p_WH) * 1e3))
    report = {"n_frames": args.n, "image": f"{args.width}x{args.height}", "threads": 1, "detector": args.detector,
              "no_map": bool(args.no_map),
              "target_median_ms": target_ms, "stages_ms": {}, "error_mm": {}, "found": {}}
    for k in timings:
        if k == "baseline" and args.no_baseline:
            continue
        report["stages_ms"][k] = {s: _stats(v) for s, v in timings[k].items()}
        report["error_mm"][k] = _stats(errors[k]) if errors[k] else None
        report["found"][k] = found[k] / args.n
    if not args.no_baseline:
        report["ratio_baseline_over_ours"] = {
            k: {s: report["stages_ms"]["baseline"][s]["median"] / max(report["stages_ms"][k][s]["median"], 1e-6)
                for s in STAGES} for k in ("refined", "paper")}
    report["meets_target"] = {k: report["stages_ms"][k]["total"]["median"] <= target_ms for k in ("refined", "paper")}
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    cols = [k for k in ("refined", "paper", "baseline") if k in report["stages_ms"]]
    print(f"{args.n} frames {report['image']}, median / p95 ms per stage (geometry on 1 thread), handle boxed by "
          f"{'the learned network (2 threads, in box)' if detector is not None else 'the map'}; "
          f"target {target_ms:g} ms median")
    print(f"{'stage':8s}" + "".join(f"{c:>22s}" for c in cols) + ("   ratio base/refined" if "baseline" in cols else ""))
    for s in ("select", "plane", "box", "points", "cluster", "refine", "fuse", "total"):
        row = f"{s:8s}"
        for c in cols:
            st = report["stages_ms"][c].get(s)
            row += f"{'-':>22s}" if st is None else f"{st['median']:>12.1f} / {st['p95']:>7.1f}"
        if "baseline" in cols and s in STAGES:
            row += f"   {report['ratio_baseline_over_ours']['refined'][s]:8.1f}x"
        print(row)
    for c in cols:
        e = report["error_mm"][c]
        print(f"{c:9s} found {100 * report['found'][c]:.0f} %, error median {e['median']:.2f} mm" if e else f"{c}: none found")
    return 0
