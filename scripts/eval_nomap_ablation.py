"""What the no-map fallbacks buy: the no-map eval (``doorkit eval --no-map``) on the same seeded doors
with the learned detector's first pass alone, with the other scales and native tiles, and with the
depth proposals as well (the default). A door counts when the grasp point lies inside the true
handle's image box.

    .venv/bin/python scripts/eval_nomap_ablation.py --n 300 --seed 30000 --sensor d435i-realistic
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pipeline.eval.sweep import EvalConfig, parse_variants, run_sweep
from pipeline.sim import SimConfig
from pipeline.sim.config import SENSORS

CASES = (("first pass only", (("multiscale", False), ("rgbd_proposals", False))),
         ("+ scales and tiles", (("rgbd_proposals", False),)),
         ("+ depth proposals (default)", ()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--seed", type=int, default=30000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--sensor", choices=SENSORS, default="d435i-realistic")
    parser.add_argument("--distance", type=float, nargs=2, default=(0.3, 1.5))
    args = parser.parse_args()
    sim = SimConfig(image_width=1280, image_height=720, render_color="full", raycast_threads=1, sensor=args.sensor,
                    camera_distance_m=tuple(args.distance),
                    handle_types=("lever", "knob", "pull_bar", "push_bar", "flush"))
    for name, overrides in CASES:
        config = EvalConfig(n_doors=args.n, seed=args.seed, variants=parse_variants(["refined"], ["dbscan"]),
                            detector="learned", workers=args.workers, sim=sim, no_map=True,
                            detect_overrides=overrides)
        results = run_sweep(config)
        outcomes = [r.outcomes["refined-dbscan"] for r in results]
        in_box = np.array([bool(o["in_box"]) for o in outcomes])
        by_type = {t: round(100 * float(np.mean([b for b, r in zip(in_box, results) if r.handle_type == t])), 1)
                   for t in sorted({r.handle_type for r in results})}
        err = np.array([o["error_mm"] for o, b in zip(outcomes, in_box) if b])
        print(json.dumps({"case": name, "n": args.n, "found": int(sum(o["found"] for o in outcomes)),
                          "in_box": int(in_box.sum()), "in_box_pct": round(100 * float(in_box.mean()), 1),
                          "in_box_by_type_pct": by_type, "error_in_box_median_mm": round(float(np.median(err)), 2)}),
              flush=True)


if __name__ == "__main__":
    main()
