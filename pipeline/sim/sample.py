"""``simulate``: one randomised door capture with its a-priori spec and ground truth; save/load."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.io.capture import Capture, capture_from_arrays, load_capture, save_capture
from pipeline.io.door_spec import DoorSpec, door_spec_to_dict, load_door_spec, parse_door_spec, save_door_spec
from pipeline.sim.config import Part, SimConfig
from pipeline.sim.render import box_from_mask, render_scene
from pipeline.sim.scene import SimScene, perturb_door, sample_camera_poses, sample_scene

__all__ = ["SimTruth", "SimSample", "simulate", "save_sample", "load_sample", "door_seed", "mask_to_rle",
           "rle_to_mask"]


@dataclass(frozen=True)
class SimTruth:
    """Ground truth of a simulated capture (frames l, image H x W).

    door: the true DoorSpec (handles on both faces, the seen one first); face / handle_type: the
    seen handle; X_WD, X_WH (4, 4); p_WH (3,) grasp point [m]; n_W (3,) outward normal of the
    seen face (toward the camera); box_xyxy (l, 4) tight handle box [px, exclusive max, NaN if
    unseen]; handle_mask (l, H, W) bool (grip/neck/knob pixels, not the rosette);
    door_box_xyxy (l, 4) box of the visible leaf + its handles; camera_distance_m (l,) camera
    centre to p_WH; params: the sampled scene parameters.
    """

    door: DoorSpec
    face: str
    handle_type: str
    X_WD: np.ndarray
    X_WH: np.ndarray
    p_WH: np.ndarray
    n_W: np.ndarray
    box_xyxy: np.ndarray
    handle_mask: np.ndarray
    door_box_xyxy: np.ndarray
    camera_distance_m: np.ndarray
    params: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "door": door_spec_to_dict(self.door), "face": self.face, "handle_type": self.handle_type,
            "X_WD": self.X_WD.tolist(), "X_WH": self.X_WH.tolist(), "p_WH": self.p_WH.tolist(),
            "n_W": self.n_W.tolist(), "box_xyxy": _nan_to_none(self.box_xyxy),
            "door_box_xyxy": _nan_to_none(self.door_box_xyxy), "camera_distance_m": self.camera_distance_m.tolist(),
            "params": self.params, "handle_mask_rle": mask_to_rle(self.handle_mask),
        }

    @classmethod
    def from_json(cls, d: dict) -> "SimTruth":
        return cls(door=parse_door_spec(d["door"]), face=d["face"], handle_type=d["handle_type"],
                   X_WD=np.asarray(d["X_WD"], float), X_WH=np.asarray(d["X_WH"], float),
                   p_WH=np.asarray(d["p_WH"], float), n_W=np.asarray(d["n_W"], float),
                   box_xyxy=_none_to_nan(d["box_xyxy"]), handle_mask=rle_to_mask(d["handle_mask_rle"]),
                   door_box_xyxy=_none_to_nan(d["door_box_xyxy"]),
                   camera_distance_m=np.asarray(d["camera_distance_m"], float), params=dict(d.get("params", {})))


@dataclass(frozen=True)
class SimSample:
    """A simulated capture, the a-priori (perturbed) door spec, and the truth."""

    capture: Capture
    prior: DoorSpec
    truth: SimTruth


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if not np.isfinite(x) else float(x) for x in row] for row in np.asarray(a, float)]


def _none_to_nan(rows: list) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in row] for row in rows], dtype=float).reshape(-1, 4)


def mask_to_rle(mask: np.ndarray) -> dict:
    """Bool mask (l, H, W) -> {"shape": [l, H, W], "counts": [run lengths per frame, starting with False]}."""
    mask = np.asarray(mask, dtype=bool)
    counts = []
    for m in mask.reshape(mask.shape[0], -1):
        change = np.flatnonzero(np.diff(m.astype(np.int8))) + 1
        edges = np.concatenate([[0], change, [m.size]])
        runs = np.diff(edges).tolist()
        if m[0]:
            runs = [0] + runs
        counts.append(runs)
    return {"shape": list(mask.shape), "counts": counts}


def rle_to_mask(rle: dict) -> np.ndarray:
    l, H, W = rle["shape"]
    out = np.zeros((l, H * W), dtype=bool)
    for i, runs in enumerate(rle["counts"]):
        values = np.arange(len(runs)) % 2 == 1
        out[i] = np.repeat(values, runs)
    return out.reshape(l, H, W)


def door_seed(base_seed: int, index: int) -> int:
    """Seed of door ``index`` in a sweep started from ``base_seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


def simulate(seed: int, config: SimConfig = SimConfig(), n_frames: int = 1) -> SimSample:
    """Render a random closed door (a capture of ``n_frames`` at 30 Hz) with prior spec and truth.

    The same (seed, config, n_frames) gives the same sample.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames: must be >= 1, got {n_frames}")
    rng = np.random.default_rng(int(seed))
    scene = sample_scene(rng, config, name=f"sim-{int(seed)}")
    prior = perturb_door(rng, scene.door, config.prior_pos_error_m, config.prior_rot_error_rad,
                         config.prior_dim_error_frac)
    X_WC = sample_camera_poses(rng, scene, config, n_frames)
    frames = render_scene(scene, X_WC, config, rng)
    t0 = float(rng.uniform(0.0, 1000.0))
    capture = capture_from_arrays({
        "color": np.stack([f.color for f in frames]), "depth": np.stack([f.depth for f in frames]),
        "depth_scale": config.depth_scale_m, "K": config.K, "X_WC": X_WC,
        "timestamp": t0 + np.arange(n_frames) / config.frame_rate_hz,
    })
    return SimSample(capture=capture, prior=prior, truth=truth_of(scene, frames, X_WC))


def truth_of(scene: SimScene, frames: list, X_WC: np.ndarray) -> SimTruth:
    handle = scene.seen_handle
    X_WH = scene.X_WH
    p_WH = X_WH[:3, 3].copy()
    masks = np.stack([f.part == Part.HANDLE for f in frames])
    door_parts = np.stack([np.isin(f.part, (Part.LEAF, Part.HANDLE, Part.ROSETTE)) for f in frames])
    return SimTruth(
        door=scene.door, face=handle.face, handle_type=handle.type, X_WD=scene.door.X_WD.copy(), X_WH=X_WH,
        p_WH=p_WH, n_W=scene.door.X_WD[:3, :3] @ handle.normal_D, box_xyxy=np.stack([box_from_mask(m) for m in masks]),
        handle_mask=masks, door_box_xyxy=np.stack([box_from_mask(m) for m in door_parts]),
        camera_distance_m=np.linalg.norm(X_WC[:, :3, 3] - p_WH, axis=1), params=scene.params.to_json(),
    )


def save_sample(directory: str | Path, stem: str, sample: SimSample) -> None:
    """Write ``<stem>.npz`` (capture), ``<stem>.door.json`` (prior spec), ``<stem>.truth.json``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    save_capture(directory / f"{stem}.npz", sample.capture)
    save_door_spec(directory / f"{stem}.door.json", sample.prior)
    (directory / f"{stem}.truth.json").write_text(json.dumps(sample.truth.to_json()))


def load_sample(directory: str | Path, stem: str) -> SimSample:
    directory = Path(directory)
    truth = SimTruth.from_json(json.loads((directory / f"{stem}.truth.json").read_text()))
    return SimSample(capture=load_capture(directory / f"{stem}.npz"),
                     prior=load_door_spec(directory / f"{stem}.door.json"), truth=truth)
