"""``doorkit bench-loc``: localisation and base-control numbers on the sample office map.

Runs scripted drives (corridor, out of an office through its doorway, the corridor among
unmapped clutter, the corridor with the LiDARs seeing the true wall polylines instead of the
grid, turning in place at random spots) from random initial errors of 1 m / 20 deg, and reports convergence, final errors, filter milliseconds per update,
beside the odometry-only baseline in the same runs; plus LiDAR ray-casting time per scan and
path-tracking errors of the PID base controller.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from pipeline.control.tracking import TrackConfig, track_path
from pipeline.io.ros_map import load_ros_map, load_walls
from pipeline.localisation.drive import DriveConfig, corridor_drive_path, run_drive, with_clutter
from pipeline.localisation.lidar import LidarConfig, RayCaster, WallRayCaster, scan_points_M, simulate_scans
from pipeline.localisation.particle_filter import LikelihoodField, ParticleFilter, ParticleFilterConfig

DEFAULT_MAP = Path(__file__).resolve().parents[2] / "maps" / "office" / "office.yaml"


def doorway_drive_path(n: int = 101, duration_s: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """From inside office-n1 south through its doorway (x 1.5..2.45 m) into the corridor, then east."""
    t = np.linspace(0.0, duration_s, n)
    s = t / duration_s
    s = 3 * s ** 2 - 2 * s ** 3
    waypoints = np.array([[1.975, 8.0, -np.pi / 2], [1.975, 6.0, -np.pi / 2], [1.975, 5.0, -np.pi / 2],
                          [3.5, 5.0, 0.0]])
    along = np.linspace(0.0, 1.0, len(waypoints))
    path = np.column_stack([np.interp(s, along, waypoints[:, i]) for i in range(3)])
    return path, t


def turn_in_place_path(occupancy_map, rng: np.random.Generator, clearance_m: float = 0.6
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Turn 1 rad in place over 5 s at a random free spot at least clearance_m from any wall."""
    field = LikelihoodField(occupancy_map, max_occ_dist_m=clearance_m + 0.1)
    free = np.argwhere(occupancy_map.free_mask())
    while True:
        p = occupancy_map.grid_to_world(free[rng.integers(len(free))][None])[0]
        if field.distance(p[None])[0] >= clearance_m:
            break
    t = np.linspace(0.0, 5.0, 51)
    theta = rng.uniform(-np.pi, np.pi) + t / 5.0
    return np.column_stack([np.full(51, p[0]), np.full(51, p[1]), theta]), t


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, default=DEFAULT_MAP, help="ROS map YAML (default: the sample office)")
    parser.add_argument("--n", type=int, default=10, help="drives per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _stats(values: np.ndarray) -> dict:
    values = np.asarray(values, dtype=float)
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)), "max": float(values.max())}


def run(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise ValueError("n: expected >= 1")
    occupancy_map = load_ros_map(args.map)
    scenarios = {"corridor": corridor_drive_path(), "doorway": doorway_drive_path(),
                 "corridor+clutter": corridor_drive_path(), "corridor@walls": corridor_drive_path(),
                 "random-spot-turn": None}
    clutter = with_clutter(occupancy_map) if args.map == DEFAULT_MAP else None
    walls_path = Path(args.map).parent / "walls.json"
    wall_world = WallRayCaster(load_walls(walls_path)) if walls_path.exists() else None
    report: dict = {"map": str(args.map), "n_per_scenario": args.n, "initial_error": "1 m at a random bearing, 20 deg",
                    "scenarios": {}}
    for name, fixed_path in scenarios.items():
        if name.endswith("+clutter") and clutter is None:
            continue  # the clutter boxes are placed for the sample office
        if name.endswith("@walls") and wall_world is None:
            continue  # needs the polylines the map was made from
        world = clutter if name.endswith("+clutter") else wall_world if name.endswith("@walls") else None
        final_pos, final_head, odom_pos, converge_s, update_ms, n_particles, settled = [], [], [], [], [], [], []
        for i in range(args.n):
            seed = args.seed + i
            rng = np.random.default_rng(seed)
            path, times = fixed_path if fixed_path is not None else turn_in_place_path(occupancy_map, rng)
            bearing = rng.uniform(-np.pi, np.pi)
            config = DriveConfig(initial_error_xytheta=(np.cos(bearing), np.sin(bearing),
                                                        float(np.deg2rad(20.0)) * rng.choice([-1.0, 1.0])), seed=seed)
            result = run_drive(occupancy_map, path, times, config, world_map=world)
            final_pos.append(result.position_error_m[-1])
            final_head.append(np.rad2deg(result.heading_error_rad[-1]))
            odom_pos.append(np.linalg.norm(result.odometry_xytheta[-1, :2] - result.truth_xytheta[-1, :2]))
            converge_s.append(result.converged_after_s())
            settled.append(result.position_error_m[result.t_s - result.t_s[0] > 2.0].max())
            update_ms.extend(result.update_ms[1:].tolist())  # the first update weighs the full initial cloud
            n_particles.extend(result.n_particles.tolist())
        final_pos, final_head = np.array(final_pos), np.array(final_head)
        report["scenarios"][name] = {
            "converged_fraction": float(np.mean((final_pos < 0.05) & (final_head < 2.0))),
            "final_position_error_cm": _stats(100 * final_pos),
            "final_heading_error_deg": _stats(final_head),
            "odometry_only_final_error_cm": _stats(100 * np.array(odom_pos)),
            "converged_after_s": _stats(np.array(converge_s)),
            "max_error_after_2s_cm": _stats(100 * np.array(settled)),
            "update_ms": _stats(np.array(update_ms)),
            "particles": _stats(np.array(n_particles)),
        }
    # Filter cost at fixed particle counts (the drives' counts adapt): best of 5 updates each.
    lidar = LidarConfig()
    truth = np.array([3.0, 5.0, 0.3])
    points = scan_points_M(simulate_scans(occupancy_map, truth, lidar), ParticleFilterConfig().max_beams_per_sensor)
    by_count = {}
    for n in (300, 1000, 3000):
        pf = ParticleFilter(occupancy_map, ParticleFilterConfig(n_min=n, n_max=n, resample_neff_fraction=1.0))
        pf.initialise(truth, np.array([0.05, 0.05, 0.02]), np.zeros(3))
        times_ms = []
        for k in range(5):
            pf.update(np.array([0.01 * (k + 1), 0.0, 0.0]), points)
            times_ms.append(pf.timing_ms["total"])
        by_count[str(n)] = {"best_ms": float(min(times_ms)), "beams": int(len(points))}
    report["filter_update_ms_by_particles"] = by_count
    caster = RayCaster(occupancy_map)
    simulate_scans(caster, np.array([3.0, 5.0, 0.3]), lidar)
    t0 = time.perf_counter()
    for k in range(20):
        simulate_scans(caster, np.array([2.0 + 0.25 * k, 5.0, 0.1 * k]), lidar)
    report["lidar"] = {"beams_per_scan": int(4 * len(lidar.beam_angles_rad())),
                       "angular_resolution_deg": float(np.rad2deg(lidar.angular_resolution_rad)),
                       "ms_per_4_sensor_scan": 1e3 * (time.perf_counter() - t0) / 20}
    tracking = {}
    for name in ("corridor", "doorway"):
        path, times = scenarios[name]
        result = track_path(path, times, replace(TrackConfig(), seed=args.seed))
        tracking[name] = {"max_position_error_mm": 1e3 * result.max_position_error_m,
                          "final_position_error_mm": 1e3 * result.final_position_error_m,
                          "max_heading_error_deg": float(np.rad2deg(result.max_heading_error_rad))}
    report["tracking"] = tracking
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for name, r in report["scenarios"].items():
            print(f"{name:16s} converged {100 * r['converged_fraction']:5.1f} %  final {r['final_position_error_cm']['median']:.2f} cm "
                  f"(p95 {r['final_position_error_cm']['p95']:.2f}) / {r['final_heading_error_deg']['median']:.2f} deg  "
                  f"odometry-only {r['odometry_only_final_error_cm']['median']:.1f} cm  "
                  f"update {r['update_ms']['median']:.1f} ms (p95 {r['update_ms']['p95']:.1f})  "
                  f"converged after {r['converged_after_s']['median']:.1f} s, then max {r['max_error_after_2s_cm']['median']:.1f} cm")
        print("filter update (best of 5): " + ", ".join(f"{n} particles {v['best_ms']:.1f} ms"
                                                       for n, v in report["filter_update_ms_by_particles"].items()))
        print(f"lidar: {report['lidar']['ms_per_4_sensor_scan']:.1f} ms per {report['lidar']['beams_per_scan']}-beam scan")
        for name, r in tracking.items():
            print(f"tracking {name}: max {r['max_position_error_mm']:.1f} mm, final {r['final_position_error_mm']:.2f} mm, "
                  f"heading {r['max_heading_error_deg']:.2f} deg")
    return 0
