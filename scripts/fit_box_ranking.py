"""Fit the no-map box ranking's logistic coefficients (pipeline/perception/boxes/rank.py) on simulated frames.

Every frame: a seeded simulated door (1280x720, d435i-realistic, all five handle types, 0.3-1.5 m);
in half of them a perforated metal panel (pipeline/sim/panels.py) beside the handle; the shipped
detector's boxes from every source (first pass, other scales, tiles, depth proposals) plus confident
distractor boxes (colour score 0.5-0.95) on the panel and on bare surfaces, the failure seen on real
frames. A box is a positive when it holds the true grasp point's pixel and overlaps the true handle
box (IoU >= 0.1, ``--min-iou``; 0.3 was tried: the same no-map eval, a worse Brier score on the
check frames, 0.111 against 0.087). L2-regularised logistic regression (scikit-learn, C = 1) on the ranking's
features; then a check on other seeds: the positives' rank and the score's calibration
(reliability bins). Prints the coefficients to paste into RankConfig.

    PYTHONPATH=$PWD nice -n 15 .venv/bin/python scripts/fit_box_ranking.py --n 40 --seed 7000 --n-check 20
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from pipeline.geometry.plane import Plane
from pipeline.geometry.se3 import invert
from pipeline.perception.boxes.rank import (FEATURES, BoxCandidate, RankConfig, _costly_candidates,
                                            _proposal_candidates, box_features)
from pipeline.perception.context import box_iou
from pipeline.perception.detectors.shipped import load_default_detector
from pipeline.sim import SimConfig, simulate
from pipeline.sim.panels import PanelConfig, add_perforated_panel, panel_region_beside

SIM = SimConfig(image_width=1280, image_height=720, render_color="full", raycast_threads=1, sensor="d435i-realistic",
                camera_distance_m=(0.3, 1.5), handle_types=("lever", "knob", "pull_bar", "push_bar", "flush"))


def door_plane_C(sample) -> Plane:
    X_CW = invert(sample.capture.camera_pose(0))
    n = X_CW[:3, :3] @ sample.truth.n_W
    p = X_CW[:3, :3] @ sample.truth.p_WH + X_CW[:3, 3]
    return Plane(n, -float(n @ p))


def frame_rows(seed: int, detector, config: RankConfig, min_iou: float) -> tuple[list[np.ndarray], list[int], list[str]]:
    """Features, labels and sources of every candidate box of one simulated frame."""
    rng = np.random.default_rng(seed)
    sample = simulate(seed, SIM)
    capture, truth = sample.capture, sample.truth
    tb = truth.box_xyxy[0]
    if not np.all(np.isfinite(tb)):
        return [], [], []
    intr = capture.intrinsics
    region = panel_region_beside(tb, intr.width, intr.height) if rng.random() < 0.5 else None
    if region is not None:
        try:
            capture = add_perforated_panel(capture, 0, region, door_plane_C(sample),
                                           PanelConfig(pitch_m=rng.uniform(0.006, 0.012), hole_radius_m=rng.uniform(0.0015, 0.0028),
                                                       behind_m=rng.uniform(0.05, 0.4), seed=seed))
        except ValueError:
            region = None
    color, depth = capture.color[0], capture.depth[0]
    first = list(detector.detect(color))
    cands = [BoxCandidate(np.asarray(d.box_xyxy, float), float(d.score), "detector") for d in first
             if d.class_name == "handle"]
    cands += _proposal_candidates(detector, color, depth, capture.depth_scale, intr, first, config)
    cands += _costly_candidates(detector, color, first, config)
    # distractors: handle-sized boxes, confident colour, on the panel and on bare surfaces
    w, h = max(tb[2] - tb[0], 20.0), max(tb[3] - tb[1], 20.0)
    spots = []
    if region is not None:
        spots += [(rng.uniform(region[0], max(region[0] + 1, region[2] - w)),
                   rng.uniform(region[1], max(region[1] + 1, region[3] - h))) for _ in range(2)]
    for _ in range(20):
        x, y = rng.uniform(0, intr.width - w), rng.uniform(0, intr.height - h)
        if box_iou(np.array([x, y, x + w, y + h]), tb) == 0.0:
            spots.append((x, y))
            break
    cands += [BoxCandidate(np.array([x, y, x + w, y + h]), float(rng.uniform(0.5, 0.95)), "distractor")
              for x, y in spots]
    u, v = tb[0] + 0.5 * (tb[2] - tb[0]), tb[1] + 0.5 * (tb[3] - tb[1])  # the truth box's centre
    X, y, src = [], [], []
    for c in cands:
        b = c.box_xyxy
        label = int(b[0] <= u <= b[2] and b[1] <= v <= b[3] and box_iou(b, tb) >= min_iou)
        X.append(box_features(b, c.colour_score, c.source, depth, capture.depth_scale, intr, config))
        y.append(label)
        src.append(c.source)
    return X, y, src


def collect(seeds, detector, config, min_iou):
    X, y, frames = [], [], []
    for s in seeds:
        fx, fy, _ = frame_rows(int(s), detector, config, min_iou)
        X += fx
        y += fy
        frames += [int(s)] * len(fy)
    return np.array(X).reshape(-1, len(FEATURES)), np.array(y), np.array(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=40, help="frames to fit on")
    parser.add_argument("--seed", type=int, default=7000)
    parser.add_argument("--n-check", type=int, default=20, help="frames to check on (seeds after the fit's)")
    parser.add_argument("--min-iou", type=float, default=0.1, help="a box on the handle overlaps its true box this much")
    args = parser.parse_args()
    from sklearn.linear_model import LogisticRegression

    detector = load_default_detector()
    config = RankConfig()
    X, y, _ = collect(range(args.seed, args.seed + args.n), detector, config, args.min_iou)
    model = LogisticRegression(C=1.0, max_iter=2000).fit(X, y)
    coef = tuple(round(float(c), 3) for c in model.coef_[0])
    fitted = replace(config, coefficients=coef, intercept=round(float(model.intercept_[0]), 3))
    print(json.dumps({"fit_boxes": int(len(y)), "positives": int(y.sum()), "features": list(FEATURES),
                      "coefficients": coef, "intercept": fitted.intercept}))
    Xc, yc, fc = collect(range(args.seed + args.n, args.seed + args.n + args.n_check), detector, config, args.min_iou)
    logit = fitted.intercept + Xc @ np.array(fitted.coefficients)
    p = 1.0 / (1.0 + np.exp(-logit))
    bins = np.clip((p * 5).astype(int), 0, 4)
    reliability = [{"bin": f"{b / 5:.1f}-{(b + 1) / 5:.1f}", "n": int((bins == b).sum()),
                    "positive_rate": round(float(yc[bins == b].mean()), 3) if (bins == b).any() else None}
                   for b in range(5)]
    top_right = [bool(yc[fc == f][np.argmax(p[fc == f])]) for f in np.unique(fc) if yc[fc == f].any()]
    print(json.dumps({"check_boxes": int(len(yc)), "brier": round(float(np.mean((p - yc) ** 2)), 4),
                      "frames_with_a_true_box": len(top_right), "best_box_true": int(sum(top_right)),
                      "reliability": reliability}))


if __name__ == "__main__":
    main()
