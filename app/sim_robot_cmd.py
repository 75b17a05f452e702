"""``doorkit sim-robot --server URL --robot ID [--rate HZ]``: stream simulated (or RealSense) frames to a server."""

from __future__ import annotations

import argparse
import json
import logging


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", required=True, help="base URL of a running doorkit server, e.g. http://127.0.0.1:8000")
    parser.add_argument("--robot", type=int, required=True, help="robot id on that server")
    parser.add_argument("--rate", type=float, default=2.0, help="frames per second (at most) [Hz]")
    parser.add_argument("--frames", type=int, help="stop after this many frames (default: run until interrupted)")
    parser.add_argument("--door", type=int, help="door id to track (default: the robot's target door)")
    parser.add_argument("--adopt-door", action="store_true",
                        help="sim only: place the simulated scene on --door and write the scene's a-priori dims and "
                             "handles into that door (a versioned PATCH)")
    parser.add_argument("--source", choices=("sim", "realsense"), default="sim")
    parser.add_argument("--seed", type=int, default=0, help="simulated scene seed")
    parser.add_argument("--views", type=int, default=8, help="sim: camera poses rendered (then looped)")
    parser.add_argument("--token", help="bearer token (default: $DOORKIT_API_TOKEN)")
    parser.add_argument("--no-wait", action="store_true", help="do not wait for each result before the next frame")
    parser.add_argument("--compress", action="store_true", help="send compressed .npz frames")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from app.robot_client import RealSenseSource, SimFrameSource, stream_frames

    if args.rate <= 0:
        raise ValueError("rate: must be > 0 Hz")
    logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s")
    source = SimFrameSource(seed=args.seed, n_views=args.views) if args.source == "sim" else RealSenseSource()

    def show(reply: dict) -> None:
        if args.json:
            return
        est = reply.get("estimate") or {}
        where = est.get("p_WH")
        print(f"frame {reply.get('seq')}: found={est.get('found')} p_WH={None if where is None else [round(v, 4) for v in where]}"
              f" d_prior={reply.get('distance_m')} replan={reply.get('replan')} {reply.get('error') or ''}", flush=True)

    try:
        summary = stream_frames(args.server, args.robot, source, rate_hz=args.rate, n_frames=args.frames,
                                token=args.token, door_id=args.door, adopt_door=args.adopt_door,
                                wait_for_result=not args.no_wait, compressed=args.compress, on_result=show)
    except KeyboardInterrupt:
        return 0
    print(json.dumps(summary, indent=None if args.json else 2, default=str))
    return 0
