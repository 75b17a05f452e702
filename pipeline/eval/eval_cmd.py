"""``doorkit eval``: sweep simulated doors, report handle-position error per method and clusterer.

Every door is rendered once and every variant runs on the same capture. Writes report.json,
report.md, error_histogram.png and doors.jsonl to --out.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from pipeline.eval.pool import add_backend_arguments
from pipeline.eval.report import write_report
from pipeline.eval.sweep import EvalConfig, door_result_from_json, parse_variants, run_sweep
from pipeline.sim.config import SENSORS, SimConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=10000, help="number of doors")
    parser.add_argument("--seed", type=int, default=0, help="base seed (door i uses door_seed(seed, i))")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--out", type=Path, default=Path("results/eval"), help="output directory")
    parser.add_argument("--json", action="store_true", help="print report.json to stdout")
    parser.add_argument("--methods", nargs="+", default=["refined", "paper"], help="refined and/or paper")
    parser.add_argument("--clusterers", nargs="+", default=["dbscan"], help="dbscan kmeans optics em (OPTICS is slow)")
    parser.add_argument("--detector", choices=("prior", "learned"), default="learned",
                        help="learned (default): the shipped torch detector, falling back to the prior box "
                             "when it boxes no handle agreeing with the map; prior: project the a-priori handle")
    parser.add_argument("--frames", type=int, default=1, help="frames per capture")
    parser.add_argument("--sensor", choices=SENSORS, default=SENSORS[0],
                        help="depth/colour sensor model: d435i-iid (Intel's RMS, i.i.d.) or d435i-realistic "
                             "(correlated noise, ripple, scale and registration error, flying pixels, shadows, "
                             "chrome/gloss holes, exposure, motion blur; docs/simulator.md)")
    parser.add_argument("--no-map", action="store_true",
                        help="detect without the a-priori door: the learned detector alone boxes the handle, the "
                             "plane is fitted around its box (found = the grasp point inside the true handle's box)")
    parser.add_argument("--distance", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                        help="camera distance range [m] (default: the simulator's 0.4-1.2)")
    parser.add_argument("--handle-types", nargs="+", default=None,
                        help="handle types to draw from (default: lever knob pull_bar push_bar; flush too)")
    parser.add_argument("--width", type=int, default=1280, help="image width [px]")
    parser.add_argument("--height", type=int, default=720, help="image height [px]")
    parser.add_argument("--chunksize", type=int, default=8, help="doors per worker task")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_backend_arguments(parser)
    parser.add_argument("--resume", action="store_true",
                        help="keep the doors already in OUT/doors.partial.jsonl from the same settings, run the rest")
    parser.add_argument("--report-only", action="store_true",
                        help="with --resume: write the report from the doors done so far, run nothing")


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def run(args: argparse.Namespace) -> int:
    variants = parse_variants(args.methods, args.clusterers)
    scene = {}
    if args.distance is not None:
        scene["camera_distance_m"] = tuple(args.distance)
    if args.handle_types:
        scene["handle_types"] = tuple(args.handle_types)
    sim = SimConfig(image_width=args.width, image_height=args.height, render_color="flat", raycast_threads=1,
                    sensor=args.sensor, **scene)
    config = EvalConfig(n_doors=args.n, seed=args.seed, variants=variants, detector=args.detector,
                        n_frames=args.frames, workers=args.workers, sim=sim, no_map=args.no_map)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=args.n, unit="door", file=sys.stderr, smoothing=0.05)
    last = [0]

    def progress(k: int) -> None:
        if bar is not None:
            bar.update(k - last[0])
            last[0] = k

    commit = _git_commit()  # the code this run imported (HEAD may move while it runs)
    args.out.mkdir(parents=True, exist_ok=True)
    settings = {"n": args.n, "seed": args.seed, "variants": [v.name for v in variants], "detector": args.detector,
                "frames": args.frames, "image": f"{args.width}x{args.height}", "sensor": args.sensor}
    if args.no_map or scene:  # absent from sweeps made before these options: those still resume
        settings.update(no_map=args.no_map, **{k: list(v) for k, v in scene.items()})
    partial = args.out / "doors.partial.jsonl"
    settings_file = args.out / "sweep.json"
    done = {}
    if args.resume and partial.exists() and settings_file.exists():
        old = json.loads(settings_file.read_text())
        old.setdefault("sensor", SENSORS[0])  # sweeps from before the sensor models
        if {k: v for k, v in old.items() if k != "n"} != {k: v for k, v in settings.items() if k != "n"}:
            raise ValueError(f"--resume: {args.out} holds a sweep with other settings ({old})")
        for line in partial.read_text().splitlines():
            try:
                r = door_result_from_json(json.loads(line))
            except (json.JSONDecodeError, TypeError):
                continue  # a line cut off by an interrupted run
            done[r.index] = r
    elif args.report_only:
        raise ValueError("--report-only: needs --resume and a partial sweep in --out")
    settings_file.write_text(json.dumps(settings))
    if bar is not None:
        bar.update(min(len(done), args.n))
        last[0] = min(len(done), args.n)
    t0 = time.perf_counter()
    if args.report_only:
        results = [done[i] for i in sorted(done) if i < args.n]
        if not results:
            raise ValueError("--report-only: no finished doors yet")
    else:
        with partial.open("a" if args.resume else "w") as f:
            if args.resume and partial.stat().st_size and not partial.read_bytes().endswith(b"\n"):
                f.write("\n")  # a line cut off by a killed run: the next one starts on its own line
            def append(r) -> None:
                f.write(json.dumps(r.to_json()) + "\n")
                f.flush()

            results = run_sweep(config, progress, chunksize=args.chunksize, done=done, on_result=append,
                                backend=args.backend, address=args.address, ship_code=args.ship_code)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    meta = {"n": args.n, "n_done": len(results), "resumed_doors": len(done), "seed": args.seed,
            "workers": args.workers, "backend": args.backend, "detector": args.detector, "frames": args.frames,
            "image": f"{args.width}x{args.height}", "sensor": args.sensor, "no_map": args.no_map,
            **{k: list(v) for k, v in scene.items()}, "variants": [v.name for v in variants],
            "wall_s": round(wall, 1),
            "doors_per_s": round((len(results) - len(done)) / wall, 2) if wall > 0 else None, "commit": commit}
    report = write_report(results, args.out, meta)
    if args.json:
        print(json.dumps(report))
    else:
        for name, v in report["variants"].items():
            fmt = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
            print(f"{name:16s} found {100 * v['found_rate']:6.2f} %  mean {fmt(v['mean_mm'])} mm  "
                  f"median {fmt(v['median_mm'])} mm  p95 {fmt(v['p95_mm'])} mm  max {fmt(v['max_mm'])} mm")
            ne = v["normal_error_deg"]
            if ne:
                fmt3 = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
                print(f"{'':16s} normal mean {fmt3(ne['mean'])} deg  p95 {fmt3(ne['p95'])} deg  "
                      f"within 3 deg {100 * ne['within_3deg']:.1f} %  RMS error / RMS sigma_n {fmt(ne['sigma_calibration'])}")
        print(f"{len(results)} doors ({len(done)} resumed) in {wall:.0f} s, {args.workers} workers ({args.backend}) -> {args.out}")
    return 0
