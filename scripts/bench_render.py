"""Time one perception capture (n_frames 1280x720 RGB-D frames, the d435i-realistic sensor) from
MuJoCo's offscreen renderer on the physics world, beside the ray caster's, and print JSON.

Usage: python scripts/bench_render.py [--repeats 5] [--target-s 0.5] [--scene dressed|plain]
Target (issue 29): a three-frame MuJoCo capture in at most 0.5 s on the CPU (Mesa's llvmpipe
under MUJOCO_GL=egl). Exit code 1 when the median misses --target-s. ``--scene dressed`` (the
default, as in doorkit trials) puts every dressing item there is around the door (each drawn with
probability 1: the costliest scene a trial can draw); ``plain`` the door in its wall alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pipeline.execution.perceive import PerceptionConfig, camera_facing_handle, render_capture, render_capture_mujoco, world_camera  # noqa: E402
from pipeline.physics.dressing import DressingConfig, draw_dressing  # noqa: E402
from pipeline.physics.dynamics import nominal_door_dynamics  # noqa: E402
from pipeline.physics.world import build_world  # noqa: E402
from pipeline.planning.scenarios import COMBINATIONS, make_case  # noqa: E402
from pipeline.robot.model import load_default_robot  # noqa: E402
from pipeline.sim.config import SimConfig  # noqa: E402
from pipeline.sim.scene import scene_for_door  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="captures timed per renderer (after one warm-up)")
    parser.add_argument("--target-s", type=float, default=0.5, help="the MuJoCo capture's target [s]")
    parser.add_argument("--scene", choices=("dressed", "plain"), default="dressed",
                        help="dressed: every dressing item around the door; plain: the door in its wall alone")
    args = parser.parse_args()

    robot = load_default_robot()
    case = make_case(5, next(c for c in COMBINATIONS if c == ("ccw", "+y", "lever")))
    handle = case.door.handles[0]
    dyn = nominal_door_dynamics(case.door, handle.type)
    dressing = None
    if args.scene == "dressed":
        every = DressingConfig(**{k: 1.0 for k in DressingConfig.__dataclass_fields__ if k.startswith("p_")},
                               leaf_dark_p=0.0, leaf_glossy_p=1.0)  # glossy: the sensor's specular hole too
        dressing = draw_dressing(case.door, case.occupancy, dyn.open_stop_rad, np.random.default_rng(0), every,
                                 start_xy=case.base_start_xytheta[:2])
    world = build_world(robot, case.door, dyn, case.occupancy, case.base_start_xytheta[:2], dressing=dressing)
    world.reset(case.base_start_xytheta, robot.tuck_q)
    sim = SimConfig(sensor="d435i-realistic", raycast_threads=1)
    config = PerceptionConfig(sim=sim)
    scene = scene_for_door(case.door, handle.face, np.random.default_rng(0), sim, wall_thickness_m=0.10)
    X_WC = camera_facing_handle(case.door.X_WD @ handle.X_DH, 0.55, 0.1)
    rng = np.random.default_rng(0)

    t0 = time.perf_counter()
    camera = world_camera(world, scene, sim)
    startup = time.perf_counter() - t0
    timings: dict[str, list[float]] = {"mujoco": [], "mujoco_rasterise": [], "raycast": []}
    for k in range(args.repeats + 1):
        t = time.perf_counter()
        render_capture_mujoco(world, scene, X_WC, X_WC, config, rng)
        t_mj = time.perf_counter() - t
        t = time.perf_counter()
        camera.render(world.data, X_WC, sim.K)
        t_raster = time.perf_counter() - t
        t = time.perf_counter()
        render_capture(scene, X_WC, X_WC, config, rng)
        t_rc = time.perf_counter() - t
        if k:  # the first is a warm-up (shader compilation, caches)
            timings["mujoco"].append(t_mj)
            timings["mujoco_rasterise"].append(t_raster)
            timings["raycast"].append(t_rc)
    median = {k: float(np.median(v)) for k, v in timings.items()}
    fastest = {k: float(np.min(v)) for k, v in timings.items()}  # the machine's own cost when others share its cores
    report = {
        "capture": f"{config.n_frames} frames {sim.image_width}x{sim.image_height}, sensor {sim.sensor}",
        "scene": dressing.label if dressing is not None else "plain",
        "mujoco_capture_s": round(median["mujoco"], 4),
        "mujoco_rasterise_s": round(median["mujoco_rasterise"], 4),  # colour + depth + labels, no sensor model
        "raycast_capture_s": round(median["raycast"], 4),
        "mujoco_capture_min_s": round(fastest["mujoco"], 4), "raycast_capture_min_s": round(fastest["raycast"], 4),
        "mujoco_renderer_startup_s": round(startup, 4),
        "repeats": args.repeats, "target_s": args.target_s, "meets_target": median["mujoco"] <= args.target_s,
        "mujoco_gl": os.environ.get("MUJOCO_GL"), "cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(),
    }
    print(json.dumps(report))
    return 0 if report["meets_target"] else 1


if __name__ == "__main__":
    sys.exit(main())
