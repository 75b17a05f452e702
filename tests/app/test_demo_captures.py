"""The demo's simulated captures (app/services/demo_captures.py): one of a map door per handle type, never
the robot's door, one on no map; each shows its door where the map has it, off by the prior error, so the
real detector finds the handle against the stored spec."""

from __future__ import annotations

import numpy as np
from sqlalchemy import select

from app.db.migrate import upgrade_to_head
from app.db.models import CaptureRow
from app.db.session import make_engine, make_session_factory
from app.services.blobs import BlobStore
from app.services.captures import load_capture_bytes
from app.services.demo import seed_demo
from app.services.demo_captures import DEMO_HANDLE_TYPES, seed_demo_captures
from app.services.detection import make_config, run_detect
from app.services.doors import spec_of


def test_demo_captures_show_the_map_doors_and_one_off_the_map(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'doorkit.sqlite'}")
    upgrade_to_head(engine)
    session_factory = make_session_factory(engine)
    blobs = BlobStore(tmp_path / "blobs")
    ids = seed_demo(session_factory, blobs, "maps/office", seed=0)
    stored = seed_demo_captures(session_factory, blobs, ids["demo_doors"], ids["map_id"], ids["door_id"], 20_000)
    assert len(stored) == 1 + len(DEMO_HANDLE_TYPES)
    doors = {d.name: d for d in ids["demo_doors"]}
    with session_factory() as s:
        rows = list(s.scalars(select(CaptureRow).order_by(CaptureRow.id)))
        assert [r.map_id for r in rows] == [None] + [ids["map_id"]] * len(DEMO_HANDLE_TYPES)  # mapped ones last
        seen_types = []
        for row in rows[1:]:
            _, name, handle_type, face = row.name.split()[:4]
            door = doors[name]
            assert door.id != ids["door_id"]  # the demo robot rewrites its own door: not shown
            assert (row.width, row.height, row.source, row.n_frames) == (640, 360, "sim", 1)
            capture = load_capture_bytes(blobs.read(row.sha256, "npz"))
            estimate = run_detect(capture, spec_of(door.spec), detector_name="prior", config=make_config(None, {}))
            assert estimate.found and estimate.handle_type == handle_type, (row.name, estimate.reason)
            prior_p = (np.asarray(door.spec["X_WD"]) @ np.asarray(
                next(h for h in door.spec["handles"] if h["face"] == face.strip("()"))["X_DH"]))[:3, 3]
            assert np.linalg.norm(np.asarray(estimate.p_WH) - prior_p) < 0.1  # the prior error, not another door
            seen_types.append(handle_type)
    assert sorted(seen_types) == sorted(DEMO_HANDLE_TYPES)
    engine.dispose()
