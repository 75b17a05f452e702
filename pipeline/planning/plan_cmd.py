"""``doorkit plan``: build a door-opening trajectory and print it (or why not)."""

from __future__ import annotations

import argparse
import json

import numpy as np


def _numbers(text: str, n: int | None, name: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and values.shape != (n,):
        raise ValueError(f"{name}: expected {n} numbers, got {len(values)}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--door", required=True, help="door spec JSON (docs/conventions.md)")
    parser.add_argument("--map", default=None, help="ROS map_server YAML (walls); omitted: no walls")
    parser.add_argument("--base-pose", required=True, help="x,y,theta of the base in W [m, m, rad]")
    parser.add_argument("--joints", default=None, help="7 arm joints [rad], comma-separated (default: tuck)")
    parser.add_argument("--face", nargs="?", choices=["+y", "-y"], default=None,
                        help="which handle: +y or -y (default: the side the robot is on)")
    # argparse reads a bare "-y" as an option; accept it so `--face -y` works as written
    parser.add_argument("-y", dest="face", action="store_const", const="-y", help=argparse.SUPPRESS)
    parser.add_argument("--urdf", default=None, help="robot URDF (its YAML beside it); default: xArm 7 on mecanum")
    parser.add_argument("--opening-deg", type=float, default=90.0, help="target opening angle [deg]")
    parser.add_argument("--full-opening", action="store_true", help="do not stop once the gap lets the robot pass")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the whole plan as JSON")


def run(args: argparse.Namespace) -> int:
    from pipeline.io.door_spec import load_door_spec
    from pipeline.io.ros_map import load_ros_map
    from pipeline.planning.door_plan import PlanConfig, plan_door_opening
    from pipeline.robot.model import RobotModel, load_default_robot

    door = load_door_spec(args.door)
    occupancy = load_ros_map(args.map) if args.map else None
    robot = RobotModel.from_urdf(args.urdf) if args.urdf else load_default_robot()
    base = _numbers(args.base_pose, 3, "--base-pose")
    q = _numbers(args.joints, robot.n_arm, "--joints") if args.joints else None
    config = PlanConfig(opening_angle_rad=float(np.deg2rad(args.opening_deg)),
                        stop_when_passable=not args.full_opening, seed=args.seed)
    result = plan_door_opening(door, args.face, robot, occupancy, base, q, config)
    if args.json:
        out = result.to_json() if result.ok else {"ok": False, "reason": result.reason,
                                                  "colliding_part": result.colliding_part,
                                                  "timing_ms": result.timing_ms}
        print(json.dumps(out))
    else:
        if result.ok:
            print(f"ok: {result.reason}; {len(result.waypoints)} waypoints, {result.duration_s:.1f} s, "
                  f"built in {result.timing_ms.get('total', 0):.0f} ms")
        else:
            part = f" [{result.colliding_part}]" if result.colliding_part else ""
            print(f"refused: {result.reason}{part}")
    return 0 if result.ok else 1
