"""``doorkit eval-detector``: score a detector on YOLO-format data or simulator frames.

Reports AP50 and AP50:95 per class (COCO 101-point), precision / recall at the operating score
threshold (IoU 0.5), and the detector's time per 1280x720 frame (letterbox + network + NMS).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from .base import DOORDETECT_CLASSES
from .dataset import list_ids, load_samples, resolve_data_dir, split_ids_with_test, synthetic_samples
from .metrics import ImageBoxes, evaluate_detections


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=None, help="DoorDetect-layout folder (images/, labels/); default $DOORKIT_DATA "
                                                      "or ../shared/data/doordetect")
    parser.add_argument("--split", choices=("val", "test", "train", "all"), default=None,
                        help="which part of DIR to score (default: val when DIR is the training data, else all); "
                             "test: the images train-detector --test-fraction held back")
    parser.add_argument("--val-fraction", type=float, default=0.15, help="split used in training")
    parser.add_argument("--test-fraction", type=float, default=0.10,
                        help="test share held back in training (train-detector --test-fraction); with --split train "
                             "the train ids of that three-way split")
    parser.add_argument("--split-seed", type=int, default=0, help="split seed used in training")
    parser.add_argument("--sim", type=int, default=0, metavar="N", help="score on N simulator frames instead")
    parser.add_argument("--sim-seed", type=int, default=5_000_000, help="first simulator seed (training used 1,000,000+)")
    parser.add_argument("--weights", default=None, help="HandleNet weights (default: the shipped ones)")
    parser.add_argument("--input-size", type=int, default=None,
                        help="HandleNet input side [px] (default: the one stored with the weights)")
    parser.add_argument("--refiner", default="default",
                        help="handle-box refiner weights for --weights' HandleNet: 'default' (the shipped one when it "
                             "matches the weights), a path, or 'none' for HandleNet alone")
    parser.add_argument("--onnx", default=None, help="score a YOLOv5/v8 ONNX model instead")
    parser.add_argument("--darknet-cfg", default=None, help="score a Darknet model (with --darknet-weights)")
    parser.add_argument("--darknet-weights", default=None)
    parser.add_argument("--class-names", default=",".join(DOORDETECT_CLASSES),
                        help="comma-separated classes of an --onnx/--darknet model")
    parser.add_argument("--score-threshold", type=float, default=0.3, help="operating threshold for precision/recall")
    parser.add_argument("--limit", type=int, default=None, help="score only the first N images")
    parser.add_argument("--threads", type=int, default=2, help="inference threads")
    parser.add_argument("--timing-repeats", type=int, default=30, help="timed runs per frame size")
    parser.add_argument("--json", action="store_true", help="print JSON")


def _make_detector(args: argparse.Namespace):
    names = tuple(n.strip() for n in args.class_names.split(",") if n.strip())
    if args.onnx:
        from .onnx_yolo import OnnxYoloDetector
        return OnnxYoloDetector(args.onnx, names, score_threshold=args.score_threshold, num_threads=args.threads)
    if args.darknet_cfg or args.darknet_weights:
        if not (args.darknet_cfg and args.darknet_weights):
            raise ValueError("darknet-cfg: --darknet-cfg and --darknet-weights go together")
        from .darknet import DarknetYoloDetector
        return DarknetYoloDetector(args.darknet_cfg, args.darknet_weights, names, score_threshold=args.score_threshold)
    from .torch_detector import TorchHandleDetector
    refiner = None if args.refiner.lower() == "none" else args.refiner
    return TorchHandleDetector(args.weights, score_threshold=args.score_threshold, num_threads=args.threads,
                               input_size=args.input_size, refiner=refiner)


def time_per_frame_ms(detector, image, repeats: int = 30,
                      size: tuple[int, int] = (1280, 720)) -> dict[str, float]:
    """Median / min wall time [ms] of ``detector.predict`` (letterbox + network + NMS, and the
    refiner where there is one) on ``image`` - one (H, W, 3) array or a list of them, taken in
    turn: the refiner's cost depends on how many candidates a frame has - resized to ``size``
    (width, height)."""
    images = image if isinstance(image, (list, tuple)) else [image]
    if not images:
        raise ValueError("image: no frames to time")
    frames = [cv2.resize(im, size, interpolation=cv2.INTER_LINEAR) for im in images]
    for frame in frames[:3]:
        detector.predict(frame)
    times, cpu_times = [], []
    for i in range(repeats):
        frame = frames[i % len(frames)]
        start, cpu_start = time.perf_counter(), time.process_time()
        detector.predict(frame)
        times.append((time.perf_counter() - start) * 1000.0)
        cpu_times.append((time.process_time() - cpu_start) * 1000.0)
    # CPU time (all threads of this process) is what a frame costs when the machine is shared
    # and wall time is mostly waiting for a core.
    return {"median_ms": round(float(np.median(times)), 2), "min_ms": round(float(np.min(times)), 2),
            "cpu_median_ms": round(float(np.median(cpu_times)), 2)}


def run(args: argparse.Namespace) -> int:
    import torch
    torch.set_num_threads(max(1, args.threads))
    detector = _make_detector(args)
    class_names = tuple(detector.class_names)
    if args.sim:
        samples = synthetic_samples(args.sim, seed=args.sim_seed, config=_eval_sim_config())
        source = {"sim": args.sim, "sim_seed": args.sim_seed, "image_size": [1280, 720]}
    else:
        data_dir = resolve_data_dir(args.data)
        ids = list_ids(data_dir)
        split = args.split
        if split is None:
            trained_on = getattr(detector, "metadata", {}).get("data")
            same = {Path(data_dir).resolve(), resolve_data_dir(None).resolve()}
            split = "val" if (trained_on and Path(trained_on).resolve() in same) or \
                Path(data_dir).resolve() == resolve_data_dir(None).resolve() else "all"
        if split != "all":
            train_ids, val_ids, test_ids = split_ids_with_test(ids, args.val_fraction, args.test_fraction,
                                                               args.split_seed)
            ids = {"val": val_ids, "test": test_ids, "train": train_ids}[split]
        if args.limit:
            ids = ids[:args.limit]
        samples = load_samples(data_dir, ids)
        source = {"data": str(data_dir), "split": split, "val_fraction": args.val_fraction,
                  "test_fraction": args.test_fraction,
                  "split_seed": args.split_seed}
    if not samples:
        raise ValueError("data: no images to score")
    predictions, truths, times = [], [], []
    for sample in samples:
        start = time.perf_counter()
        boxes, scores, ids = detector.predict(sample.image, score_threshold=0.001)
        times.append((time.perf_counter() - start) * 1000.0)
        predictions.append(ImageBoxes(boxes, ids, scores))
        truths.append(ImageBoxes(sample.boxes, sample.class_ids))
    metrics = evaluate_detections(predictions, truths, class_names, score_threshold=args.score_threshold)
    # Handle precision / recall at other thresholds, for choosing an operating point.
    sweep = []
    if "handle" in class_names:
        for threshold in (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5):
            h = evaluate_detections(predictions, truths, class_names, score_threshold=threshold,
                                    iou_thresholds=np.array([0.5])).by_name("handle")
            sweep.append({"score_threshold": threshold, "precision": None if np.isnan(h.precision) else round(h.precision, 4),
                          "recall": None if np.isnan(h.recall) else round(h.recall, 4), "n_detections": h.n_detections})
    repeats = max(1, args.timing_repeats)
    timed = [s.image for s in samples[:10]]  # several frames: the refiner's work varies with the image
    timing = time_per_frame_ms(detector, timed, repeats)
    side = getattr(detector, "input_size", None)
    at_input = time_per_frame_ms(detector, timed, repeats, (side, side)) if side else None
    refiner = getattr(detector, "refiner", None)
    report = {"detector": detector.name, "refiner": refiner.source if refiner is not None else None,
              **metrics.to_json(), **source,
              "ms_per_frame_1280x720": timing["median_ms"], "ms_per_frame_1280x720_min": timing["min_ms"],
              "cpu_ms_per_frame_1280x720": timing["cpu_median_ms"],
              "ms_per_frame_at_input_size": at_input["median_ms"] if at_input else None,
              "cpu_ms_per_frame_at_input_size": at_input["cpu_median_ms"] if at_input else None,
              "input_size": side,
              "handle_operating_points": sweep, "threads": args.threads, "mean_ms_per_image_during_eval": round(float(np.mean(times)), 2)}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{detector.name}{' + refiner' if refiner is not None else ''} on "
              f"{report.get('data', 'simulator')} ({report.get('split', 'sim')}), "
              f"{metrics.n_images} images, operating threshold {args.score_threshold}")
        print(f"{'class':<20}{'AP50':>8}{'AP50:95':>9}{'P':>8}{'R':>8}{'truth':>7}")
        for c in metrics.classes:
            def fmt(v: float) -> str:
                return "   -" if np.isnan(v) else f"{v:.3f}"
            print(f"{c.name:<20}{fmt(c.ap50):>8}{fmt(c.ap50_95):>9}{fmt(c.precision):>8}{fmt(c.recall):>8}{c.n_truth:>7}")
        print(f"{'mean':<20}{metrics.map50:>8.3f}{metrics.map50_95:>9.3f}")
        if sweep:
            print("handle P/R by threshold: " + ", ".join(
                f"{p['score_threshold']}: {p['precision']}/{p['recall']}" for p in sweep))
        print(f"time per 1280x720 frame: {timing['median_ms']:.1f} ms median wall, {timing['cpu_median_ms']:.1f} ms CPU "
              f"({args.threads} threads)" + (f"; at the {side}x{side} input size: {at_input['median_ms']:.1f} ms wall, "
                                             f"{at_input['cpu_median_ms']:.1f} ms CPU" if at_input else ""))
    return 0


def _eval_sim_config():
    """Full-size (1280x720) simulator frames with cluttered backgrounds, noise as configured."""
    from pipeline.sim import SimConfig
    return SimConfig(background="clutter", camera_distance_m=(0.4, 3.0))


