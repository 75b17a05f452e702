"""The demo's captures: its own doors rendered by the simulator (``pipeline.sim``), one per handle type,
and one door that is on no map, so **Detect** and **Detect without a map** work on the first click.

Each mapped capture shows the map door as it "really" is: the spec perturbed by the simulator's prior
error (``perturb_door``), so the stored spec is the prior a detection is compared with, a few
millimetres off, as a surveyed door would be. The camera poses are in the map frame. Rendered small
(``DEMO_CAPTURE_SIZE``) to keep ``doorkit serve --demo`` quick to start.
"""

from __future__ import annotations

import logging

import numpy as np

from app.db.models import CaptureRow
from app.services.ingest import ingest_capture
from app.services.storage import blob_transaction

log = logging.getLogger(__name__)

DEMO_HANDLE_TYPES = ("lever", "knob", "pull_bar", "push_bar")
DEMO_CAPTURE_SIZE = (640, 360)  # width, height [px]: ≈ 0.15 s a render here
UNMAPPED_SEED = 11  # the simulator's seed of the door that is on no map


def _config():
    from pipeline.sim import SimConfig

    return SimConfig(image_width=DEMO_CAPTURE_SIZE[0], image_height=DEMO_CAPTURE_SIZE[1])


def pick_demo_doors(doors: list, skip_door_id: int | None) -> list[tuple[object, str, str]]:
    """(door row, face, handle type) per handle type: the first door with a handle of that type, not
    ``skip_door_id`` (the demo robot's door, whose spec the simulated robot rewrites)."""
    picked, used = [], set()
    for handle_type in DEMO_HANDLE_TYPES:
        candidates = [(row, h) for row in doors if row.id != skip_door_id
                      for h in row.spec.get("handles", []) if h["type"] == handle_type]
        candidates.sort(key=lambda c: c[0].id in used)  # another door than those already shown, if any
        if candidates:
            row, handle = candidates[0]
            used.add(row.id)
            picked.append((row, handle["face"], handle_type))
    return picked


def render_door_capture(spec: dict, face: str, seed: int):
    """A one-frame capture of the door ``spec`` (map frame) seen from ``face``: the true door is the spec
    moved by the simulator's prior error."""
    from pipeline.io.capture import capture_from_arrays
    from pipeline.io.door_spec import parse_door_spec
    from pipeline.sim import perturb_door, render_scene, sample_camera_poses
    from pipeline.sim.scene import scene_for_door

    config = _config()
    rng = np.random.default_rng(seed)
    truth = perturb_door(rng, parse_door_spec(spec), config.prior_pos_error_m, config.prior_rot_error_rad)
    scene = scene_for_door(truth, face, rng, config)
    X_WC = sample_camera_poses(rng, scene, config, 1)
    frame = render_scene(scene, X_WC, config, rng)[0]
    return capture_from_arrays({"color": frame.color[None], "depth": frame.depth[None],
                                "depth_scale": config.depth_scale_m, "K": config.K, "X_WC": X_WC,
                                "timestamp": np.array([0.0])})


def render_unmapped_capture():
    """A simulated door that no map holds (its own pose): for Detect without a map. Returns (capture, type)."""
    from pipeline.sim import simulate

    sample = simulate(UNMAPPED_SEED, _config())
    return sample.capture, sample.truth.handle_type


def seed_demo_captures(session_factory, blobs, doors: list, map_id: int, skip_door_id: int | None,
                       display_points: int) -> list[tuple[int, int | None]]:
    """Render and store the demo's captures (an empty database's first start only): (id, map_id) each."""
    capture, handle_type = render_unmapped_capture()
    items = [(capture, f"demo door on no map ({handle_type})", None)]
    # the mapped ones last: the console selects the newest capture, and Detect needs its door on the map
    for k, (row, face, handle_type) in enumerate(pick_demo_doors(doors, skip_door_id)):
        items.append((render_door_capture(row.spec, face, seed=100 + k),
                      f"demo {row.name} {handle_type} ({face} face)", map_id))
    ids = []
    with session_factory() as s, blob_transaction(blobs, session_factory) as writes:
        rows: list[CaptureRow] = []
        for capture, name, capture_map_id in items:
            row, _ = ingest_capture(s, writes, capture, name=name, source="sim", display_points=display_points,
                                    map_id=capture_map_id)
            rows.append(row)
        s.commit()
        ids = [(r.id, r.map_id) for r in rows]
    log.info("demo: %d simulated captures (%s)", len(ids), ", ".join(name for _, name, _ in items))
    return ids
