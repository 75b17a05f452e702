"""RGB-D door simulator: randomised closed doors seen by a D435i-like camera, with ground truth.

``simulate(seed, config, n_frames) -> SimSample(capture, prior, truth)``; ``render_scene`` renders a
sampled :class:`SimScene` from given camera poses (detector training). See docs/simulator.md.
"""

from pipeline.sim.config import HANDLE_PARTS, Part, SimConfig
from pipeline.sim.render import RenderedFrame, box_from_mask, render_frame, render_scene
from pipeline.sim.sample import SimSample, SimTruth, door_seed, load_sample, save_sample, simulate
from pipeline.sim.scene import SimScene, perturb_door, sample_camera_poses, sample_scene

__all__ = [
    "SimConfig", "Part", "HANDLE_PARTS", "SimScene", "SimSample", "SimTruth", "RenderedFrame", "simulate",
    "save_sample", "load_sample", "render_scene", "render_frame", "sample_scene", "sample_camera_poses",
    "perturb_door", "box_from_mask", "door_seed",
]
