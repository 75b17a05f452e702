"""``doorkit trials``: open randomised doors in physics in every requested variant (paired by seed)
and report success with Wilson intervals, failure causes, time, force and cost (docs/trials.md).

Appends one JSON line per trial to OUT/trials.jsonl as trials finish; a rerun into the same OUT
skips every (door, variant) already there, so an interrupted sweep continues and a variant added
later runs only what is new. Writes report.json, report.md and PNG plots to OUT.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from pipeline.eval.pool import add_backend_arguments
from pipeline.eval.ray_backend import RAY_ADDRESS_ENV
from pipeline.execution.trials import (SAMPLE_RECORD_DIR, SweepConfig, parse_trial_variants, read_trials_jsonl,
                                       run_trials, run_variant_trial, sample_record_stem)
from pipeline.execution.map_errors import GROSS_KINDS, MAP_ERRORS, GrossMapErrorConfig
from pipeline.execution.swing_replan import SWING_PROBE, probe_runs
from pipeline.execution.trial import SEEING_MODES, TrialConfig
from pipeline.physics.dynamics import mechanics_ranges
from pipeline.physics.dressing import SCENES
from pipeline.physics.render import RENDERERS, check_renderer
from pipeline.sim.config import SENSORS

SETTINGS_FILE = "trials_settings.json"
DEFAULT_SENSOR = TrialConfig().perception.sim.sensor


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=200, help="number of doors")
    parser.add_argument("--seed", type=int, default=0, help="base seed (door i uses trial_seed(seed, i) in every mode)")
    parser.add_argument("--modes", default="perception,prior",
                        help="comma-separated: perception (look, detect, replan), prior (the map alone), "
                             "oracle (the true door), nomap (no map entry: put in front of the door, the robot "
                             "builds the door from what it sees and finds the swing by touch)")
    parser.add_argument("--no-compliance", action="store_true",
                        help="also run each mode stiffly (variant 'MODE/stiff'): the compliance ablation")
    parser.add_argument("--prior-scale", default=None,
                        help="comma-separated factors on the map prior's error bounds, e.g. 0.5,1,2: perception "
                             "and prior run at each (variant 'MODE@xF' where F != 1; 0 = an exact prior)")
    parser.add_argument("--detector", choices=("learned", "prior"), default="learned",
                        help="perception's box: learned (the shipped network, default) or prior (the map's projection)")
    parser.add_argument("--mechanics", choices=("gentle", "standard"), default="gentle",
                        help="door mechanics drawn per door: gentle (light closers, the latch freed by handle angle; "
                             "the default for now) or standard (EN 1154 closers, a binding latch bolt, locked doors, "
                             "seals, rub: docs/physics.md)")
    parser.add_argument("--no-pass", dest="pass_through", action="store_false",
                        help="open the door only (success: the leaf reached its passable angle, the paper's measure); "
                             "by default the robot then holds the door and drives through it, success meaning its "
                             "footprint ended beyond the doorway, with 'opened' reported beside it")
    parser.add_argument("--map-errors", choices=MAP_ERRORS, default=TrialConfig().map_errors,
                        help="how wrong the map is: none (the true door), bounded (default: its pose off by up to "
                             "3 cm / 3°) or gross (bounded, and 20 %% of doors wrong in one way: handle type, handle "
                             "height or leaf width ±10 cm, hinge side, swing; each trial's line names it)")
    parser.add_argument("--gross-kinds", default=None,
                        help="with --map-errors gross: comma-separated kinds drawn from (default: all of "
                             + ", ".join(GROSS_KINDS) + "), e.g. swing")
    parser.add_argument("--gross-share", type=float, default=None,
                        help="with --map-errors gross: the share of doors given a gross error (default "
                             f"{GrossMapErrorConfig().share:g})")
    parser.add_argument("--swing-probe", choices=SWING_PROBE, default=TrialConfig().swing_probe,
                        help="when the robot finds the swing by touch after turning the handle (a guarded push, then "
                             "a pull) and replans on a swing other than the map's: auto (default: with --map-errors "
                             "gross), always, never (docs/physics.md)")
    parser.add_argument("--renderer", choices=RENDERERS, default=TrialConfig().renderer,
                        help="what draws perception's frames: mujoco (the physics world rasterised offscreen by "
                             "MuJoCo, the robot in view; needs MUJOCO_GL=egl) or raycast (the ray caster on a scene "
                             "of the true door, no robot); never one for the other (docs/trials.md)")
    parser.add_argument("--scene", choices=SCENES, default=TrialConfig().scene,
                        help="dressed (default: kick plates, signs, posters, glass panels, a door stop, an exit sign, a "
                             "light switch, a second door, cabinets and racks, dark or glossy leaves, drawn per door; "
                             "each trial's line names them) or plain (the door in its wall alone; docs/trials.md)")
    parser.add_argument("--sensor", choices=SENSORS, default=DEFAULT_SENSOR,
                        help="the depth/colour sensor model applied to either renderer's frames (docs/simulator.md)")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--out", type=Path, default=Path("results/trials"), help="output directory")
    parser.add_argument("--json", action="store_true", help="print report.json to stdout")
    parser.add_argument("--restart", action="store_true", help="discard OUT/trials.jsonl and start over")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_backend_arguments(parser)


def _check_settings(out: Path, settings: dict, restart: bool) -> None:
    path = out / SETTINGS_FILE
    if path.is_file() and not restart:
        old = json.loads(path.read_text())
        if old != settings:
            raise ValueError(f"--out: {out} holds trials with other settings ({old}, now {settings}); "
                             "use another --out or --restart")
    path.write_text(json.dumps(settings))


def _sample_record(config: SweepConfig, out: Path):
    """The sample trial's record (door 0 of the first variant): the sweep's if it ran it, else
    run once more with recording on (a resumed sweep whose first variant ran in an earlier run)."""
    from pipeline.eval.sweep import load_detector
    from pipeline.execution.record import load_record, save_record

    variant = config.variants[0]
    directory, stem = out / SAMPLE_RECORD_DIR, sample_record_stem(variant)
    if not (directory / f"{stem}.npz").is_file():
        detector = load_detector("learned") if variant.mode in SEEING_MODES and config.detector == "learned" else None
        _, rec = run_variant_trial(0, variant, config, detector=detector, record=True)
        if rec is None:  # no plan: nothing was executed, nothing to plot
            return None
        save_record(rec, directory, stem=stem)
    return load_record(directory, stem=stem)


def run(args: argparse.Namespace) -> int:
    from pipeline.eval.eval_cmd import _git_commit
    from pipeline.execution.trials_report import write_trials_report

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    scales = _floats(args.prior_scale, "--prior-scale") if args.prior_scale else None
    variants = parse_trial_variants(modes, args.no_compliance, scales)
    base = SweepConfig().trial
    gross = base.gross
    if (args.gross_kinds is not None or args.gross_share is not None) and args.map_errors != "gross":
        raise ValueError("--gross-kinds and --gross-share shape the gross map errors: they need --map-errors gross "
                         f"(got --map-errors {args.map_errors})")
    if args.gross_kinds is not None:
        gross = replace(gross, kinds=tuple(k.strip() for k in args.gross_kinds.split(",") if k.strip()))
    if args.gross_share is not None:
        gross = replace(gross, share=args.gross_share)
    trial = replace(base, dynamics=mechanics_ranges(args.mechanics), renderer=args.renderer, scene=args.scene,
                    pass_through=args.pass_through, map_errors=args.map_errors,
                    swing_probe=args.swing_probe, gross=gross, perception=replace(base.perception, sim=replace(base.perception.sim, sensor=args.sensor)))
    config = SweepConfig(n_trials=args.n, seed=args.seed, variants=variants, detector=args.detector,
                         workers=args.workers, trial=trial)
    if args.renderer == "mujoco" and any(v.mode in SEEING_MODES for v in variants):
        check_renderer()  # before the first trial: a renderer that cannot start is refused with its reason
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    # what makes a line of trials.jsonl valid for this run; n and the variants may change
    settings = {"seed": args.seed, "detector": args.detector}
    if args.mechanics != "gentle":  # gentle sweeps keep the settings they were written with
        settings["mechanics"] = args.mechanics
    if args.pass_through:  # sweeps that only open keep the settings they were written with
        settings["pass_through"] = True
    # sweeps written before these options were ray cast with the i.i.d. sensor: their settings stay valid
    if args.renderer != "raycast":
        settings["renderer"] = args.renderer
    if args.sensor != "d435i-iid":
        settings["sensor"] = args.sensor
    if args.scene != "plain":  # sweeps written before scenes were dressed were plain
        settings["scene"] = args.scene
    if args.map_errors != "bounded":  # sweeps written before --map-errors were bounded
        settings["map_errors"] = args.map_errors
    if args.map_errors == "gross" and gross != GrossMapErrorConfig():  # a gross sweep of other kinds or share
        settings["gross"] = {"kinds": list(gross.kinds), "share": gross.share}
    if any(probe_runs(args.swing_probe, args.map_errors, v.mode) for v in variants):  # earlier sweeps ran without it
        settings["swing_probe"] = True
    _check_settings(out, settings, args.restart)
    lines = out / "trials.jsonl"
    if args.restart and lines.exists():
        lines.unlink()
    done = read_trials_jsonl(lines)
    names = [v.name for v in variants]
    total = args.n * len(variants)
    resumed = sum(1 for (i, name) in done if i < args.n and name in names)
    bar, last = None, [resumed]
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=resumed, unit="trial", file=sys.stderr, smoothing=0.05)

    def progress(k: int) -> None:
        if bar is not None:
            bar.update(k - last[0])
            last[0] = k

    commit = _git_commit()
    t0 = time.perf_counter()
    with lines.open("a") as f:
        if lines.stat().st_size and not lines.read_bytes().endswith(b"\n"):
            f.write("\n")  # a line cut off by a killed run: the next one starts on its own line
        def append(entry) -> None:
            f.write(json.dumps(entry.to_json()) + "\n")
            f.flush()

        # a cluster's workers would save the sample trial on their own disks: it is recorded here afterwards
        sample_dir = None if args.backend == "ray" and (args.address or os.environ.get(RAY_ADDRESS_ENV)) \
            else out / SAMPLE_RECORD_DIR
        entries = run_trials(config, done, on_result=append, progress=progress, sample_dir=sample_dir,
                             backend=args.backend, address=args.address, ship_code=args.ship_code)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    meta = {"n": args.n, "seed": args.seed, "mechanics": args.mechanics, "pass_through": args.pass_through,
            "renderer": args.renderer, "sensor": args.sensor, "scene": args.scene, "map_errors": args.map_errors,
            "swing_probe": args.swing_probe, "variants": names, "detector": args.detector,
            "workers": args.workers,
            "backend": args.backend, "trials": len(entries), "resumed_trials": resumed, "wall_s": round(wall, 1), "commit": commit,
            "command": " ".join(getattr(args, "command_line", []))}
    report = write_trials_report(entries, out, meta, variant_order=names, sample_record=_sample_record(config, out),
                                 sample_variant=names[0])
    if args.json:
        print(json.dumps(report))
    else:
        for name, s in report["variants"].items():
            lo, hi = s["wilson95"]
            t, force = s["time_to_open_s"], s["peak_force_n"]
            time_text = "-" if not t else f"{t['median']:.1f} s"
            force_text = "-" if not force else f"{force['median']:.0f} N"
            opened, locked = s["opened"], s["locked"]
            verdicts = f"  opened {opened['successes']}/{opened['n']}"
            if locked["locked_doors"] or locked["reported_on_unlocked"]:
                verdicts += (f"  locked reported {locked['reported_locked']}/{locked['locked_doors']} "
                             f"(+{locked['reported_on_unlocked']} on unlocked doors)")
            print(f"{name:24s} success {s['successes']:4d}/{s['n']:<4d} {100 * s['success_rate']:6.1f} % "
                  f"(Wilson 95 % {100 * lo:.1f}-{100 * hi:.1f})  time to open {time_text}  "
                  f"peak force {force_text} (median){verdicts}")
        print(f"{len(entries)} trials ({resumed} resumed) in {wall:.0f} s, {args.workers} workers ({args.backend}) -> {out}")
    return 0
