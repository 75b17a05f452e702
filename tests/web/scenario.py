"""The browser tests' scene: a simulated door capture moved onto a door placed on the office map.

The simulator renders a door at its own pose; the test places a door with the editor on a doorway
of ``maps/office``. Moving the whole simulated scene (door and camera together) by
``X_WD_placed @ inv(X_WD_prior)`` keeps every relative pose, so the capture shows the true door
where the editor put the a-priori one, off by the simulator's prior error, as a real door would be.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.se3 import invert
from pipeline.io.capture import Capture, capture_to_bytes

SIM_SEED = 2  # a cw door with levers on both faces, seen from its -y face


@dataclass(frozen=True)
class DoorForm:
    """What the editor's form gets: door dims and, per face, the handle's placement and dims."""

    width: float
    height: float
    thickness: float
    swing: str
    handles: dict  # face -> {type, height, latch_offset, length, radius, standoff}


def sim_sample():
    from pipeline.sim import simulate

    return simulate(SIM_SEED)


def form_from_prior(prior) -> DoorForm:
    """Form values that rebuild the simulator's prior door (rounded as a person would type them)."""
    handles = {}
    for h in prior.handles:
        p = np.asarray(h.X_DH)[:3, 3]
        half = (h.length or 0.0) / 2 if h.type in ("lever", "push_bar") else 0.0
        handles[h.face] = dict(type=h.type, height=round(float(p[2]), 3),
                               latch_offset=round(float(prior.width - (p[0] + half)), 3),
                               length=round(float(h.length or 0.0), 3), radius=round(float(h.radius), 3),
                               standoff=round(float(h.standoff), 3))
    return DoorForm(width=round(prior.width, 3), height=round(prior.height, 3), thickness=round(prior.thickness, 3),
                    swing=prior.swing, handles=handles)


def moved_capture_npz(sample, X_WD_placed: np.ndarray) -> bytes:
    """The sample's capture with its camera poses moved by X_WD_placed @ inv(X_WD_prior), as .npz bytes."""
    X_move = np.asarray(X_WD_placed, dtype=float) @ invert(sample.prior.X_WD)
    cap = sample.capture
    moved = Capture(cap.color, cap.depth, cap.depth_scale, cap.K, X_WC=X_move @ cap.X_WC, M=None, a=None,
                    timestamp=cap.timestamp)
    return capture_to_bytes(moved, compressed=False)  # loopback upload: skip the slow zlib


def npz_file(data: bytes, name: str = "capture.npz"):
    return {"file": (name, io.BytesIO(data), "application/octet-stream")}
