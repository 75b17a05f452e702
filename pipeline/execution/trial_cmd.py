"""``doorkit trial``: open one door of a map in physics, recorded (docs/trials.md).

Writes OUT/trial.npz and OUT/trial.json (the time series, :func:`save_record`), OUT/result.json
(the outcome) and OUT/force.png, OUT/leaf_angle.png. Exit code 0 when the door opened, 1 when
it did not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--door", required=True, help="door spec JSON (docs/conventions.md)")
    parser.add_argument("--map", required=True, help="ROS map_server YAML (the walls around the door)")
    parser.add_argument("--mode", choices=("perception", "prior", "oracle", "nomap"), default="perception",
                        help="perception: look, detect, replan; prior: the door as the spec says; oracle: the truth; "
                             "nomap: no door spec for the robot (it is put in front of the door, looks, builds the "
                             "door, finds the swing by touch; --base-pose is then ignored)")
    parser.add_argument("--seed", type=int, default=0, help="draws the door's dynamics and every error source")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--face", nargs="?", choices=["+y", "-y"], default=None,
                        help="which handle (default: the side --base-pose is on, else the spec's first handle "
                             "with room in front of it)")
    # argparse reads a bare "-y" as an option; accept it so `--face -y` works as written
    parser.add_argument("-y", dest="face", action="store_const", const="-y", help=argparse.SUPPRESS)
    parser.add_argument("--base-pose", default=None,
                        help="x,y,theta of the base's start in W [m, m, rad] (default: 1.5 m in front of the "
                             "handle, facing the door; 1.2 or 1.0 m where the map has no room)")
    parser.add_argument("--dynamics", choices=("random", "nominal"), default="random",
                        help="random: drawn from the seed (as in doorkit trials); nominal: mid-range, no closer")
    parser.add_argument("--mechanics", choices=("gentle", "standard"), default="gentle",
                        help="the ranges --dynamics random draws from: gentle (default) or standard (docs/physics.md)")
    parser.add_argument("--no-compliance", action="store_true", help="stiff execution (the ablation)")
    parser.add_argument("--detector", choices=("learned", "prior"), default="learned",
                        help="perception's box: learned (the shipped network) or prior (the map's projection)")
    parser.add_argument("--renderer", choices=("mujoco", "raycast"), default=None,
                        help="what draws perception's frames: mujoco (the physics world, the robot in view; needs "
                             "MUJOCO_GL=egl) or raycast (the ray caster, no robot); default as doorkit trials")
    parser.add_argument("--sensor", choices=("d435i-iid", "d435i-realistic"), default=None,
                        help="the sensor model applied to the frames (docs/simulator.md); default as doorkit trials "
                             "(d435i-realistic)")
    parser.add_argument("--scene", choices=("dressed", "plain"), default=None,
                        help="dressed (kick plate, signs, glass panel, door stop, furniture... drawn from the seed) or "
                             "plain (the door in its wall alone); default as doorkit trials (dressed)")
    parser.add_argument("--map-errors", choices=("none", "bounded", "gross"), default="bounded",
                        help="how wrong the map is: none (the spec exact), bounded (default: its pose off by up to "
                             "3 cm / 3°) or gross (bounded, and with 20 %% chance wrong in one way; docs/trials.md)")
    parser.add_argument("--swing-probe", choices=("auto", "always", "never"), default="auto",
                        help="find the swing by touch after turning the handle and replan on it: auto (default: with "
                             "--map-errors gross), always, never (docs/physics.md)")
    parser.add_argument("--json", action="store_true", help="print result.json to stdout")


def run(args: argparse.Namespace) -> int:
    from pipeline.eval.sweep import load_detector
    from pipeline.execution.record import save_record
    from pipeline.execution.spec_case import trial_case_from_spec
    from pipeline.execution.trial import SEEING_MODES, TrialConfig, run_trial
    from pipeline.execution.trials_plots import plot_record
    from pipeline.io.door_spec import load_door_spec
    from pipeline.io.ros_map import load_ros_map
    from pipeline.physics.dynamics import mechanics_ranges, nominal_door_dynamics
    from pipeline.physics.render import check_renderer
    from pipeline.planning.plan_cmd import _numbers
    from pipeline.robot.model import load_default_robot

    if not Path(args.door).is_file():  # load_door_spec would raise FileNotFoundError, not a reason
        raise ValueError(f"--door: file not found: {args.door}")
    door = load_door_spec(args.door)
    occupancy = load_ros_map(args.map)
    robot = load_default_robot()
    start = _numbers(args.base_pose, 3, "--base-pose") if args.base_pose else None
    case = trial_case_from_spec(door, occupancy, robot, args.face, start)
    dynamics = nominal_door_dynamics(case.door, case.door.handle_on(case.face).type) if args.dynamics == "nominal" else None
    base = TrialConfig()
    config = TrialConfig(mode=args.mode, compliance=not args.no_compliance, record=True,
                         dynamics=mechanics_ranges(args.mechanics), renderer=args.renderer or base.renderer,
                         scene=args.scene or base.scene, map_errors=args.map_errors, swing_probe=args.swing_probe,
                         perception=replace(base.perception, sim=replace(base.perception.sim,
                                                                         sensor=args.sensor or base.perception.sim.sensor)))
    if args.mode == "nomap" and args.detector != "learned":
        raise ValueError("--detector prior: without a map there is no prior box (nomap needs --detector learned)")
    if config.renderer == "mujoco" and args.mode in SEEING_MODES:
        check_renderer()  # refused with its reason before the trial, never swapped for the ray caster
    detector = load_detector(args.detector) if args.mode in SEEING_MODES else None
    result, record = run_trial(0, args.seed, config, detector=detector, robot=robot, case=case, dynamics=dynamics)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    summary = {**result.to_json(), "door": door.name, "face": case.face, "start_xytheta": case.start_xytheta.tolist(),
               "files": ["result.json"]}
    if record is not None:
        save_record(record, out)
        plots = plot_record(record, out, title=f"{door.name} {case.face}, {args.mode}, seed {args.seed}")
        summary["files"] += ["trial.npz", "trial.json", *(p.name for p in plots)]
    (out / "result.json").write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        x, y, th = case.start_xytheta
        head = (f"{door.name} {case.face} ({case.label}), {args.mode}, seed {args.seed}, start ({x:.2f}, {y:.2f}, "
                f"{th:.2f}), scene: {result.scene}")
        if result.success:
            print(f"{head}: opened to {result.max_leaf_angle_deg:.0f}° in {result.time_to_open_s:.1f} s "
                  f"(plan {result.plan_duration_s:.1f} s), peak hand force {result.peak_force_n:.0f} N")
        else:
            print(f"{head}: not opened ({result.cause}; stopped in {result.stopped_phase or '-'}), "
                  f"leaf reached {result.max_leaf_angle_deg:.0f}°")
        if result.after_open:
            print(f"after the door was open: {result.after_open}")
        if result.locked:
            print(f"the door is locked ({args.mechanics} mechanics)")
        elif result.force_to_open_n is not None:
            print(f"door ({args.mechanics} mechanics): {result.force_to_open_n:.0f} N at the handle to swing it open, "
                  f"{result.handle_release_force_n:.0f} N at the grip to free its latch")
        print(f"files in {out}: {', '.join(summary['files'])}")
    return 0 if result.success else 1
