"""``doorkit detect CAPTURE.npz [--door DOOR.json] [--method refined|paper] [--clusterer ...]
[--detector auto|prior|learned] [--json [--with-pixels]]``: estimate the handle pose from a capture.

``--detector auto`` (the default) uses the learned detector when it is installed (with the
prior box as fallback when a door is given) and the prior box otherwise; without ``--door`` a
learned detector is required.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from pipeline.io.capture import load_capture
from pipeline.io.door_spec import load_door_spec

from .cluster.clustering import CLUSTERERS
from .config import METHODS, DetectConfig
from .detect import detect_handle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", help="capture bundle .npz (docs/conventions.md)")
    parser.add_argument("--door", help="a-priori door spec JSON (omit without a map: needs the learned detector)")
    parser.add_argument("--method", choices=METHODS, default="refined", help="refined (shape fit) or paper (centroid)")
    parser.add_argument("--clusterer", choices=CLUSTERERS, default="dbscan")
    parser.add_argument("--detector", choices=("auto", "prior", "learned"), default="auto",
                        help="box source: prior = projected mapped handle; learned = the shipped network")
    parser.add_argument("--network", default=None,
                        help="which shipped learned network: lite0 | residual (default $DOORKIT_DETECTOR_NETWORK, "
                             "else the pipeline's default, docs/detector.md)")
    parser.add_argument("--box-margin-px", type=float, default=DetectConfig.box_margin_px,
                        help="widening of the detector box [px]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the estimate as JSON")
    parser.add_argument("--with-pixels", action="store_true",
                        help="with --json: include the handle cluster's pixels (cluster_uv, up to 4000 [u, v]); "
                             "by default only their count (cluster_uv_count) is printed")


def load_learned_detector(network: str | None = None):
    """DET's default detector (or the shipped ``network``), imported lazily; ValueError (a clear CLI
    error) when missing."""
    try:
        from pipeline.perception.detectors.shipped import load_default_detector
    except ImportError as exc:
        raise ValueError(f"detector: the learned detector is not available in this build ({exc})") from None
    try:
        return load_default_detector(network=network)
    except (OSError, FileNotFoundError, RuntimeError) as exc:
        raise ValueError(f"detector: could not load the learned detector's weights ({exc})") from None


def run(args: argparse.Namespace) -> int:
    capture = load_capture(args.capture)
    door = load_door_spec(args.door) if args.door else None
    detector = None
    if args.detector == "learned" or (args.detector == "auto" and door is None):
        detector = load_learned_detector(args.network)
    elif args.detector == "auto":
        try:
            detector = load_learned_detector(args.network)
        except ValueError as exc:
            print(f"doorkit detect: {exc}; using the prior box", file=sys.stderr)
    elif door is None:
        raise ValueError("door: --detector prior needs --door (the prior box is the mapped handle)")
    config = DetectConfig(method=args.method, clusterer=args.clusterer, box_margin_px=args.box_margin_px,
                          seed=args.seed)
    estimate = detect_handle(capture, door, detector, config)
    if args.json:
        out = estimate.to_json()
        if not args.with_pixels:
            pixels = out.pop("cluster_uv")
            out["cluster_uv_count"] = None if pixels is None else len(pixels)
        print(json.dumps(out))
    else:
        if estimate.found:
            p = ", ".join(f"{v:.4f}" for v in estimate.p_WH)
            n = ", ".join(f"{v:.3f}" for v in estimate.n_W)
            sn = ("" if estimate.sigma_n_rad is None
                  else f" (sigma_n {math.degrees(estimate.sigma_n_rad):.2f} deg, from the {estimate.normal_source} plane)")
            print(f"handle ({estimate.handle_type}, {estimate.method}, box from {estimate.detector}): "
                  f"p_WH = [{p}] m, n_W = [{n}]{sn}, sigma = {estimate.sigma_p_m * 1e3:.2f} mm, "
                  f"{estimate.n_points} points, {estimate.timing_ms['total']:.1f} ms")
            if estimate.reason != "ok":
                print(f"note: {estimate.reason}")
        else:
            print(f"no handle found: {estimate.reason}")
    return 0 if estimate.found else 1
