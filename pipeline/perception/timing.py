"""Timing of the perception back ends on simulated 1280x720 frames (prints a JSON object).

``python -m pipeline.perception.timing --n 20 [--json]``:
* RANSAC plane: vectorised numpy vs Open3D ``segment_plane`` on the same door-region points;
* DBSCAN: KD-tree (scipy) vs scikit-learn vs Open3D ``cluster_dbscan`` on the same voxel centroids;
* ``detect_handle`` stages (median / p95 ms) for ``refined`` and ``paper`` with the prior box.
The defaults in ``RansacConfig`` / ``ClusterConfig`` are the faster back ends measured here.
"""

from __future__ import annotations

import argparse
import json
from time import perf_counter

import numpy as np


def _ms(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = perf_counter()
        fn()
        best = min(best, (perf_counter() - t0) * 1e3)
    return best


def measure(n: int = 20, seed: int = 0) -> dict:
    from pipeline.sim import SimConfig, simulate

    from . import detect as D
    from .cluster.clustering import ClusterConfig, cluster_points, voxelize
    from .config import DetectConfig
    from .plane import door_plane
    from .plane.ransac import RansacConfig, fit_plane_ransac

    samples = [simulate(seed + i, SimConfig(render_color="flat")) for i in range(n)]
    ransac = {"numpy": [], "open3d": []}
    dbscan = {"kdtree": [], "sklearn": [], "open3d": []}
    stages = {"refined": {k: [] for k in D.STAGES}, "paper": {k: [] for k in D.STAGES}}

    # capture the inputs of the plane and cluster stages as detect_handle builds them
    inputs: dict[str, list] = {"plane": [], "cluster": []}
    real_ransac, real_cluster = door_plane.fit_plane_ransac, D.cluster_points

    def spy_ransac(points, config):
        inputs["plane"].append(points)
        return real_ransac(points, config)

    def spy_cluster(points, config):
        inputs["cluster"].append(points)
        return real_cluster(points, config)

    door_plane.fit_plane_ransac, D.cluster_points = spy_ransac, spy_cluster
    try:
        for s in samples:
            D.detect_handle(s.capture, s.prior)
    finally:
        door_plane.fit_plane_ransac, D.cluster_points = real_ransac, real_cluster

    for pts in inputs["plane"]:
        for backend in ransac:
            cfg = RansacConfig(backend=backend)
            ransac[backend].append(_ms(lambda: fit_plane_ransac(pts, cfg)))
    for pts in inputs["cluster"]:
        centroids, _, _ = voxelize(pts, ClusterConfig().voxel_m)
        for backend in dbscan:
            cfg = ClusterConfig(dbscan_backend=backend, voxel_m=0.0)
            dbscan[backend].append(_ms(lambda: cluster_points(centroids, cfg)))

    errors = {"refined": [], "paper": []}
    for s in samples:
        for method in stages:
            est = D.detect_handle(s.capture, s.prior, config=DetectConfig(method=method))
            for k in D.STAGES:
                stages[method][k].append(est.timing_ms.get(k, 0.0))
            if est.found:
                errors[method].append(float(np.linalg.norm(est.p_WH - s.truth.p_WH)) * 1e3)

    def summary(values):
        a = np.asarray(values, dtype=float)
        return {"median_ms": round(float(np.median(a)), 3), "p95_ms": round(float(np.percentile(a, 95)), 3)}

    return {
        "n_frames": n, "image": "1280x720",
        "ransac_plane": {k: summary(v) for k, v in ransac.items()},
        "ransac_points": int(np.median([len(p) for p in inputs["plane"]])),
        "dbscan": {k: summary(v) for k, v in dbscan.items()},
        "dbscan_voxels": int(np.median([len(voxelize(p, ClusterConfig().voxel_m)[0]) for p in inputs["cluster"]])),
        "detect_stages": {m: {k: summary(v) for k, v in st.items()} for m, st in stages.items()},
        "error_mm": {m: {"mean": round(float(np.mean(v)), 3), "median": round(float(np.median(v)), 3),
                         "max": round(float(np.max(v)), 3), "found": len(v)} for m, v in errors.items() if v},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.perception.timing", description=__doc__)
    parser.add_argument("--n", type=int, default=20, help="simulated frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="one-line JSON instead of indented")
    args = parser.parse_args(argv)
    result = measure(args.n, args.seed)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
