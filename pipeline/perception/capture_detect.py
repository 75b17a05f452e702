"""One stored capture's detection as the service keeps it: the estimate (its ``frame_index`` an index into the
whole capture when one frame was picked) and the handle cluster in W that the 3D view highlights.

The single-capture endpoints (``POST /api/doors/{id}/detect``, ``POST /api/captures/{id}/detect``) and the
batch job's workers (threads in the service, or Ray tasks) all go through :func:`detect_in_capture`, so a
capture's detection does not depend on where it ran. A batch worker gets a :class:`CaptureTask`: the
bundle's bytes (it needs no access to the service's data dir or database), the door spec or None, the
detector by name (loaded once per worker process) and the DetectConfig.
"""

from __future__ import annotations

import threading
import zipfile
import zlib
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import deproject_pixels
from pipeline.geometry.se3 import transform_points
from pipeline.io.capture import Capture, load_capture
from pipeline.io.door_spec import DoorSpec
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle
from pipeline.perception.estimate import HandleEstimate

__all__ = ["CaptureDetection", "CaptureTask", "CaptureTaskResult", "detect_in_capture", "cluster_points_W",
           "run_capture_task", "init_capture_worker", "capture_task_on_worker", "DETECTOR_NAMES"]

# the box sources a request may name: the mapped handle's projection, or the shipped learned detector
DETECTOR_NAMES = ("prior", "torch")


@dataclass(frozen=True)
class CaptureDetection:
    """``estimate_json`` is what is stored (``estimate.to_json()``, frame_index into the stored capture);
    ``cluster_points_W`` (K, 3) float32 or None is what the ``detection.created`` event carries."""

    estimate: HandleEstimate
    estimate_json: dict
    cluster_points_W: np.ndarray | None


def cluster_points_W(capture: Capture, estimate: HandleEstimate) -> np.ndarray | None:
    """The chosen handle cluster in W, (K, 3) float32: the estimate's ``cluster_uv`` pixels (at most
    CLUSTER_UV_MAX, spread over the cluster) deprojected in the frame it came from. None when the
    estimate has no cluster. This is what the 3D view highlights, rather than re-deriving it."""
    if not estimate.found or estimate.cluster_uv is None or len(estimate.cluster_uv) == 0:
        return None
    i = int(estimate.frame_index or 0)
    points_C = deproject_pixels(estimate.cluster_uv, capture.depth_m(i), capture.intrinsics)
    return transform_points(capture.camera_pose(i), points_C).astype(np.float32)


def detect_in_capture(capture: Capture, door: DoorSpec | None, detector, config: DetectConfig,
                      frame_index: int | None = None) -> CaptureDetection:
    """``detect_handle`` on the whole capture, or on its frame ``frame_index`` alone. Bad input raises
    ValueError naming the field (``frame_index`` out of range among them)."""
    if frame_index is not None:
        if not 0 <= frame_index < capture.n_frames:
            raise ValueError(f"frame_index: the capture has {capture.n_frames} frame(s)")
        capture = capture.frame(frame_index)
    estimate = detect_handle(capture, door, detector, config)
    est_json = estimate.to_json()
    if frame_index is not None and est_json.get("frame_index") is not None:
        est_json["frame_index"] = frame_index  # index into the stored capture, not the one-frame slice
    return CaptureDetection(estimate, est_json, cluster_points_W(capture, estimate))


@dataclass(frozen=True)
class CaptureTask:
    """One capture of a batch, as shipped to a worker. ``capture_npz`` is the stored bundle's bytes."""

    capture_id: int
    capture_npz: bytes
    door: DoorSpec | None
    detector_name: str
    config: DetectConfig
    frame_index: int | None = None


@dataclass(frozen=True)
class CaptureTaskResult:
    """``detection`` None when the capture could not be detected on: ``error`` says why (the ValueError
    the single endpoint answers 422 with)."""

    capture_id: int
    detection: CaptureDetection | None
    error: str = ""


# how np.load fails on damaged bytes besides ValueError (as app.services.captures.load_capture_bytes lists them)
_UNREADABLE = (zipfile.BadZipFile, zlib.error, KeyError, IndexError, TypeError, OverflowError, EOFError)


def run_capture_task(task: CaptureTask, detector) -> CaptureTaskResult:
    """Decode the bundle and detect in it with ``detector`` (the object ``task.detector_name`` names)."""
    try:
        capture = load_capture(task.capture_npz)
    except ValueError as exc:  # the contract's check, naming the field
        return CaptureTaskResult(task.capture_id, None, str(exc))
    except _UNREADABLE as exc:  # a blob damaged on disk: this capture's result, not the batch's end
        return CaptureTaskResult(task.capture_id, None,
                                 f"capture: not a readable .npz file ({type(exc).__name__}: {exc})")
    try:
        detection = detect_in_capture(capture, task.door, detector, task.config, task.frame_index)
    except ValueError as exc:
        return CaptureTaskResult(task.capture_id, None, str(exc))
    return CaptureTaskResult(task.capture_id, detection)


# per worker process: the detectors loaded so far, by name (a learned one takes seconds to load)
_DETECTORS: dict[str, object] = {}
_DETECTORS_LOCK = threading.Lock()


def _worker_detector(name: str):
    with _DETECTORS_LOCK:
        if name not in _DETECTORS:
            if name == "prior":
                _DETECTORS[name] = None  # detect_handle's own projection of the mapped handle
            elif name == "torch":
                from pipeline.perception.detectors.shipped import load_default_detector

                _DETECTORS[name] = load_default_detector()
            else:
                raise ValueError(f"detector: unknown detector {name!r}; expected one of {DETECTOR_NAMES}")
        return _DETECTORS[name]


def init_capture_worker(detector_name: str) -> None:
    """A batch worker process's initializer: load the detector before the first capture."""
    _worker_detector(detector_name)


def capture_task_on_worker(task: CaptureTask) -> CaptureTaskResult:
    """A batch worker's function (``pipeline.eval.pool.imap_tasks`` / ``imap_on_ray``): the task with this
    process's detector."""
    return run_capture_task(task, _worker_detector(task.detector_name))
