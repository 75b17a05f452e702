"""``doorkit demo``: render a simulated door, detect its handle, print the estimate next to the
truth (error in mm) and write an overlay PNG (boxes, handle-candidate pixels, estimate vs truth)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import project_points
from pipeline.geometry.plane import Plane
from pipeline.geometry.se3 import invert, transform_points
from pipeline.sim.config import SimConfig
from pipeline.sim.sample import SimSample, save_sample, simulate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="door seed")
    parser.add_argument("--out", type=Path, default=Path("results/demo"), help="output directory")
    parser.add_argument("--method", choices=("refined", "paper"), default="refined")
    parser.add_argument("--clusterer", choices=("dbscan", "kmeans", "optics", "em"), default="dbscan")
    parser.add_argument("--detector", choices=("prior", "learned"), default="prior")
    parser.add_argument("--frames", type=int, default=1, help="frames in the capture")
    parser.add_argument("--width", type=int, default=1280, help="image width [px]")
    parser.add_argument("--height", type=int, default=720, help="image height [px]")
    parser.add_argument("--json", action="store_true", help="print estimate and truth as JSON")


def overlay(sample: SimSample, estimate, min_height_m: float, max_height_m: float, frame: int = 0) -> np.ndarray:
    """RGB (H, W, 3) uint8: truth box (green), detection box (yellow), off-plane pixels in the box
    (magenta), truth grasp point (green circle) and estimate (red cross) with its normal."""
    import cv2

    cap = sample.capture
    img = cap.color[frame].copy()
    intr = cap.intrinsics
    X_CW = invert(cap.camera_pose(frame))
    if estimate.found and estimate.box_xyxy is not None and estimate.plane_W is not None:
        x0, y0, x1, y1 = np.clip(np.round(estimate.box_xyxy).astype(int), 0, [intr.width, intr.height] * 2)
        plane_C = Plane(np.asarray(estimate.plane_W[:3]), float(estimate.plane_W[3])).transformed(X_CW)
        z = cap.depth_m(frame)[y0:y1, x0:x1]
        v, u = np.mgrid[y0:y1, x0:x1]
        pts = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=-1)
        h = pts @ plane_C.normal + plane_C.offset
        if plane_C.offset < 0:
            h = -h
        sel = (z > 0) & (h > min_height_m) & (h < max_height_m)
        region = img[y0:y1, x0:x1]
        region[sel] = (0.4 * region[sel] + 0.6 * np.array([255, 0, 255])).astype(np.uint8)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), (255, 220, 0), 2)
    tb = sample.truth.box_xyxy[frame]
    if np.isfinite(tb).all():
        cv2.rectangle(img, (int(tb[0]), int(tb[1])), (int(tb[2]), int(tb[3])), (0, 220, 0), 1)

    def px(p_W):
        uv, ok = project_points(transform_points(X_CW, np.asarray(p_W)[None]), intr)
        return (int(round(uv[0, 0])), int(round(uv[0, 1]))) if ok[0] else None

    t = px(sample.truth.p_WH)
    if t:
        cv2.circle(img, t, 7, (0, 255, 0), 2)
    if estimate.found:
        e = px(estimate.p_WH)
        tip = px(np.asarray(estimate.p_WH) + 0.05 * np.asarray(estimate.n_W))
        if e:
            cv2.drawMarker(img, e, (255, 0, 0), cv2.MARKER_CROSS, 16, 2)
            if tip:
                cv2.arrowedLine(img, e, tip, (255, 0, 0), 2, tipLength=0.2)
    return img


def run(args: argparse.Namespace) -> int:
    import cv2

    from pipeline.eval.sweep import load_detector
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle

    sim = SimConfig(image_width=args.width, image_height=args.height)
    sample = simulate(args.seed, sim, n_frames=args.frames)
    detector = load_detector(args.detector)
    config = DetectConfig(method=args.method, clusterer=args.clusterer, seed=args.seed)
    est = detect_handle(sample.capture, sample.prior, detector, config)
    truth = sample.truth
    err_mm = float(np.linalg.norm(est.p_WH - truth.p_WH) * 1e3) if est.found else None
    args.out.mkdir(parents=True, exist_ok=True)
    frame = est.frame_index if est.frame_index is not None else 0
    img = overlay(sample, est, config.min_height_m, config.max_height_m, frame)
    png = args.out / "demo_overlay.png"
    cv2.imwrite(str(png), img[..., ::-1])
    save_sample(args.out, "demo", sample)
    result = {"seed": args.seed, "handle_type": truth.handle_type, "face": truth.face,
              "camera_distance_m": float(truth.camera_distance_m[0]), "estimate": est.to_json(),
              "truth": {"p_WH": truth.p_WH.tolist(), "n_W": truth.n_W.tolist(), "box_xyxy": truth.box_xyxy[0].tolist()},
              "error_mm": err_mm, "overlay": str(png)}
    (args.out / "demo.json").write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"door seed {args.seed}: {truth.handle_type} on face {truth.face}, camera {truth.camera_distance_m[0]:.2f} m away")
    print(f"method {args.method} / {args.clusterer}, detector {args.detector}")
    if est.found:
        fmt = lambda v: "[" + ", ".join(f"{x:+.4f}" for x in v) + "]"  # noqa: E731
        print(f"  estimate p_WH {fmt(est.p_WH)} m   n_W {fmt(est.n_W)}")
        print(f"  truth    p_WH {fmt(truth.p_WH)} m   n_W {fmt(truth.n_W)}")
        sig = f", believed 1-sigma {est.sigma_p_m * 1e3:.2f} mm" if est.sigma_p_m is not None else ""
        print(f"  error {err_mm:.2f} mm{sig}; {est.n_points} handle points; {est.timing_ms.get('total', 0):.1f} ms")
    else:
        print(f"  not found: {est.reason}")
    print(f"overlay: {png}")
    return 0
