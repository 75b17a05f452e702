"""Flush handles on seeded simulator doors: found rate, position error and sigma honesty, with the
map (prior box) and without (the shipped network), under both sensor models.

    .venv/bin/python scripts/eval_flush.py --n 20 --seed 100
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pipeline.perception.detect import detect_handle
from pipeline.perception.detectors.shipped import load_default_detector
from pipeline.sim import SimConfig, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    detector = load_default_detector()
    flush = dict(image_width=640, image_height=360, handle_types=("flush",), camera_distance_m=(0.4, 0.8))
    for sensor in ("d435i-iid", "d435i-realistic"):
        for mode in ("map", "no-map"):
            err, sig, flush_n = [], [], 0
            for seed in range(args.seed, args.seed + args.n):
                s = simulate(seed, SimConfig(**flush, sensor=sensor))
                e = detect_handle(s.capture, s.prior) if mode == "map" else detect_handle(s.capture, None, detector)
                if e.found:
                    flush_n += e.handle_type == "flush"
                    err.append(float(np.linalg.norm(e.p_WH - s.truth.p_WH)) * 1e3)
                    sig.append(e.sigma_p_m * 1e3)
            err, sig = np.array(err), np.array(sig)
            print(json.dumps({"sensor": sensor, "mode": mode, "found": len(err), "n": args.n, "as_flush": flush_n,
                              "err_median_mm": round(float(np.median(err)), 2) if len(err) else None,
                              "err_p95_mm": round(float(np.percentile(err, 95)), 2) if len(err) else None,
                              "rms_sigma_over_rms_err": round(float(np.sqrt(np.mean(sig ** 2) / np.mean(err ** 2))), 2)
                              if len(err) else None}))


if __name__ == "__main__":
    main()
