"""Torch-free inference of HandleNet and its handle-box refiner from their ONNX sidecars.

``doorkit detect`` starts cold in every call, and importing torch (plus exporting the refiner to
ONNX at load) cost 4-6 s of it. The shipped weights carry ONNX sidecars
(``weights/handlenet.onnx``, ``weights/handle_refiner.onnx``) tagged with the SHA-256 of the
``.pt`` file they were exported from and with the network's JSON config; this module runs them
with onnxruntime and numpy/OpenCV alone. ``load_runtime_detector`` returns None when a sidecar
is missing or stale, and ``shipped.load_default_detector`` falls back to ``TorchHandleDetector``,
which runs the same selection code (``select_boxes``) and the same refiner logic
(:class:`RefinerRuntime`).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .base import Detection, detections_from_arrays
from .boxes import letterbox, nms, select_detections
from .configs import RefinerConfig
from .crops import candidate_windows, denormalise_boxes, extract_crops, normalise_boxes

__all__ = ["RefinerRuntime", "OnnxRefiner", "RuntimeHandleDetector", "select_boxes", "load_runtime_detector",
           "file_sha256", "input_is_dynamic", "run_letterboxed", "RECT_STRIDE", "SHA_KEY", "CONFIG_KEY", "DETECTOR_SHA_KEY", "WEIGHTS_DIR",
           "SHIPPED_NETWORKS", "DEFAULT_NETWORK", "shipped_network_files"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# The shipped networks: name -> (HandleNet weights, the refiner trained on that network's boxes).
# "lite0": EfficientNet-Lite0 from ImageNet (docs/detector.md); "residual": the earlier network
# trained from scratch, kept selectable.
SHIPPED_NETWORKS: dict[str, tuple[str, str]] = {
    "lite0": ("handlenet_lite0.pt", "handle_refiner_lite0.pt"),
    "residual": ("handlenet.pt", "handle_refiner.pt"),
}
DEFAULT_NETWORK = "residual"


def shipped_network_files(network: str | None = None) -> tuple[Path, Path]:
    """(weights, refiner) paths of a shipped network (default: ``$DOORKIT_DETECTOR_NETWORK``, else
    ``DEFAULT_NETWORK``); ValueError names an unknown one."""
    if network is None:
        network = os.environ.get("DOORKIT_DETECTOR_NETWORK") or DEFAULT_NETWORK
    name = str(network).strip().lower()
    if name not in SHIPPED_NETWORKS:
        raise ValueError(f"network: no shipped detector network named {network!r}; expected one of "
                         f"{', '.join(sorted(SHIPPED_NETWORKS))}")
    weights, refiner = SHIPPED_NETWORKS[name]
    return WEIGHTS_DIR / weights, WEIGHTS_DIR / refiner
SHA_KEY = "doorkit_weights_sha256"  # ONNX metadata: SHA-256 of the .pt it was exported from
CONFIG_KEY = "doorkit_config"  # ONNX metadata: the network's JSON config
DETECTOR_SHA_KEY = "doorkit_detector_sha256"  # refiner sidecar: the HandleNet weights it was trained on


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def ort_session(model, num_threads: int, spinning: bool = True):
    """An onnxruntime CPU session of ``model`` (a path or serialized bytes)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(num_threads)
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    if not spinning:
        # Two sessions take turns on the same cores: spinning idle threads would slow the other.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(model) if isinstance(model, Path) else model, options,
                                providers=["CPUExecutionProvider"])


class RefinerRuntime:
    """The refiner's inference around any forward pass: handle candidates in, corrected boxes and
    re-ranked scores out. Subclasses implement ``_forward(batch (K, 3, S, S) float32, candidate
    (K, 4) float32) -> (refined (K, 4) normalised, IoU logit (K,))``."""

    config: RefinerConfig

    def _forward(self, batch: np.ndarray, candidate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def run(self, image: np.ndarray, boxes_xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Refine boxes (K, 4) original px on image (H, W, 3) uint8 -> (boxes (K, 4) px,
        predicted IoU (K,) in [0, 1])."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        if len(boxes) == 0:
            return boxes, np.zeros(0)
        cfg = self.config
        windows = candidate_windows(boxes, cfg.context, cfg.min_window_px)
        crops = extract_crops(image, windows, cfg.crop_size)
        batch = np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) / np.float32(255.0)
        candidate = normalise_boxes(boxes, windows).astype(np.float32)
        refined, logit = self._forward(batch, candidate)
        out = denormalise_boxes(refined, windows)
        height, width = image.shape[:2]
        out[:, [0, 2]] = out[:, [0, 2]].clip(0.0, width)  # like stage 1's boxes: inside the image
        out[:, [1, 3]] = out[:, [1, 3]].clip(0.0, height)
        out[:, 2:] = np.maximum(out[:, 2:], out[:, :2])  # x1 >= x0, y1 >= y0
        return out, 1.0 / (1.0 + np.exp(-np.asarray(logit, dtype=np.float64)))

    def min_candidate_score(self, score_threshold: float) -> float:
        """Lowest stage-1 score worth refining: ``candidate_threshold``, or higher where even a
        predicted IoU of 1 could not lift the fused score to ``score_threshold``."""
        w = self.config.score_weight
        reachable = score_threshold ** (1.0 / (1.0 - w)) if w < 1.0 else 0.0
        return max(self.config.candidate_threshold, reachable)

    def refine(self, image: np.ndarray, boxes_xyxy: np.ndarray, scores: np.ndarray,
               score_threshold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Handle candidates (K, 4) px with stage-1 scores (K,) -> refined, re-scored, NMS-ed
        boxes (M, 4) px and scores (M,) >= score_threshold, best first. The best
        ``max_candidates`` candidates above ``min_candidate_score`` are refined; others dropped."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(boxes):
            raise ValueError(f"scores: expected {len(boxes)} values, got {len(scores)}")
        cfg = self.config
        keep = np.flatnonzero(scores >= self.min_candidate_score(score_threshold))
        keep = keep[np.argsort(-scores[keep], kind="stable")][:cfg.max_candidates]
        if len(keep) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        refined, quality = self.run(image, boxes[keep])
        fused = scores[keep] ** (1.0 - cfg.score_weight) * quality ** cfg.score_weight
        order = nms(refined, fused, cfg.nms_iou)
        order = order[fused[order] >= score_threshold]
        return refined[order], fused[order]


class OnnxRefiner(RefinerRuntime):
    """The refiner from its ONNX sidecar (inputs "crops", "candidate")."""

    def __init__(self, session, config: RefinerConfig, metadata: dict | None = None, source: str = "") -> None:
        self._session = session
        self.config = config
        self.metadata = dict(metadata or {})
        self.source = source

    def _forward(self, batch: np.ndarray, candidate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        refined, logit = self._session.run(None, {"crops": batch, "candidate": candidate})
        return refined, logit


def select_boxes(color: np.ndarray, boxes: np.ndarray, scores: np.ndarray, box, threshold: float,
                 class_names: tuple[str, ...], iou_threshold: float, max_detections: int,
                 refiner: RefinerRuntime | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense outputs (boxes (N, 4) input px, scores (N, C)) of a letterboxed image -> final boxes
    (K, 4) in original pixels, scores (K,), class ids (K,), best first; handle boxes through the
    refiner when there is one."""
    if refiner is None or "handle" not in class_names:
        kept_boxes, kept_scores, kept_ids = select_detections(boxes, scores, threshold, iou_threshold, max_detections)
        return box.to_original(kept_boxes), kept_scores, kept_ids
    handle = class_names.index("handle")
    others = scores.copy()
    others[:, handle] = 0.0
    kept_boxes, kept_scores, kept_ids = select_detections(boxes, others, max(threshold, 1e-9), iou_threshold,
                                                          max_detections)
    # Handle candidates on their own (many cabinet doors must not crowd them out), below the
    # operating threshold too: the refiner's score may lift them over it.
    handles_only = np.zeros_like(scores)
    handles_only[:, handle] = scores[:, handle]
    cap = refiner.config.max_candidates
    lowest = max(refiner.min_candidate_score(threshold), 1e-9)  # > 0: zeroed columns never pass
    cand_boxes, cand_scores, _ = select_detections(boxes, handles_only, lowest, iou_threshold, cap,
                                                   max_candidates=8 * cap)
    handle_boxes, handle_scores = refiner.refine(color, box.to_original(cand_boxes), cand_scores,
                                                 score_threshold=threshold)
    all_boxes = np.concatenate([box.to_original(kept_boxes), handle_boxes])
    all_scores = np.concatenate([kept_scores, handle_scores])
    all_ids = np.concatenate([kept_ids, np.full(len(handle_scores), handle, dtype=kept_ids.dtype)])
    order = np.argsort(-all_scores, kind="stable")[:max_detections]
    return all_boxes[order], all_scores[order], all_ids[order]


def check_color(color: np.ndarray) -> None:
    if not isinstance(color, np.ndarray) or color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"color: expected an (H, W, 3) uint8 RGB image, got {getattr(color, 'shape', type(color))}")
    if color.dtype != np.uint8:
        raise ValueError(f"color: expected dtype uint8, got {color.dtype}")


# HandleNet's coarsest stride [px]: a rectangular input's sides must be multiples of it
RECT_STRIDE = 32


def input_is_dynamic(session) -> bool:
    """Whether an ONNX session takes any input height and width (a sidecar exported with dynamic
    axes) rather than only the square it was exported at."""
    return not all(isinstance(d, int) for d in session.get_inputs()[0].shape[2:])


def run_letterboxed(session, color: np.ndarray, input_size: int):
    """HandleNet's ONNX session on the letterboxed image: (boxes (N, 4) input px, scores (N, C), letterbox).
    A session with dynamic axes gets the rectangular letterbox (longer side ``input_size``, a
    positive multiple of RECT_STRIDE; the shorter padded to a multiple of it); one exported at a
    fixed square gets the square, and runs only at its side (ValueError otherwise)."""
    check_color(color)
    dynamic = input_is_dynamic(session)
    if not dynamic and input_size != session.get_inputs()[0].shape[-1]:
        raise ValueError(f"input_size: this ONNX session runs only at {session.get_inputs()[0].shape[-1]} px, "
                         f"not {input_size}")
    if dynamic and (input_size <= 0 or input_size % RECT_STRIDE):
        raise ValueError(f"input_size: must be a positive multiple of {RECT_STRIDE}, got {input_size}")
    image, box = letterbox(color, input_size, stride=RECT_STRIDE if dynamic else None)
    batch = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
    out = session.run(None, {"images": batch})[0][0]  # (N, 5 + C) cx cy w h obj cls
    cxcy, wh = out[:, :2], out[:, 2:4]
    return np.concatenate([cxcy - wh / 2, cxcy + wh / 2], axis=1), out[:, 5:], box


class RuntimeHandleDetector:
    """HandleDetector over the ONNX sidecars (same boxes as ``TorchHandleDetector`` with the
    onnxruntime backend on the same weights). ``name`` is "torch": the network is the same."""

    name = "torch"

    def __init__(self, session, class_names: tuple[str, ...], input_size: int, refiner: RefinerRuntime | None,
                 score_threshold: float = 0.3, iou_threshold: float = 0.5, max_detections: int = 100,
                 source: str = "") -> None:
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be in [0, 1], got {score_threshold}")
        if not 0.0 < iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold: must be in (0, 1], got {iou_threshold}")
        if max_detections < 1:
            raise ValueError(f"max_detections: must be >= 1, got {max_detections}")
        self._session = session
        self.class_names = tuple(class_names)
        self.input_size = int(input_size)
        self.refiner = refiner
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        self.onnx_source = source

    @property
    def any_input_size(self) -> bool:
        """Whether ``predict`` takes another ``input_size`` (a sidecar with dynamic axes)."""
        return input_is_dynamic(self._session)

    def predict(self, color: np.ndarray, score_threshold: float | None = None, input_size: int | None = None):
        """color (H, W, 3) uint8 RGB -> (boxes (K, 4) original px, scores (K,), class_ids (K,)).
        ``input_size``: the letterbox's longer side [px, a multiple of 32] (default: the network's)."""
        size = self.input_size if input_size is None else int(input_size)
        boxes, scores, box = run_letterboxed(self._session, color, size)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        return select_boxes(color, boxes, scores, box, threshold, self.class_names, self.iou_threshold,
                            self.max_detections, self.refiner)

    def detect(self, color: np.ndarray) -> list[Detection]:
        """Boxes of all classes scoring >= score_threshold, best first."""
        boxes, scores, ids = self.predict(color)
        return detections_from_arrays(boxes, scores, ids, self.class_names)


def _sidecar(onnx_path: Path, weights_path: Path, num_threads: int, spinning: bool):
    """(session, metadata map) of an ONNX sidecar tagged with ``weights_path``'s SHA-256, else None."""
    if not onnx_path.exists() or not weights_path.exists():
        return None
    session = ort_session(onnx_path, num_threads, spinning)
    meta = session.get_modelmeta().custom_metadata_map
    if meta.get(SHA_KEY) != file_sha256(weights_path) or CONFIG_KEY not in meta:
        return None
    return session, meta


def load_runtime_detector(weights_path: str | Path | None = None, refiner_path: str | Path | None = None,
                          score_threshold: float = 0.3, num_threads: int = 2) -> RuntimeHandleDetector | None:
    """The shipped HandleNet (+ refiner) from their ONNX sidecars, or None when the HandleNet
    sidecar is missing or stale (then use ``TorchHandleDetector``). A missing or stale refiner
    sidecar, or one trained on other HandleNet weights, runs HandleNet alone only if the refiner's
    ``.pt`` is absent too (else None: the torch path would refine)."""
    default_weights, default_refiner = shipped_network_files()
    weights = Path(weights_path) if weights_path is not None else default_weights
    refiner_pt = Path(refiner_path) if refiner_path is not None else default_refiner
    found = _sidecar(weights.with_suffix(".onnx"), weights, num_threads, spinning=False)
    if found is None:
        return None
    session, meta = found
    config = json.loads(meta[CONFIG_KEY])
    refiner = None
    if refiner_pt.exists():
        found_r = _sidecar(refiner_pt.with_suffix(".onnx"), refiner_pt, num_threads, spinning=False)
        if found_r is None:
            return None
        r_session, r_meta = found_r
        if r_meta.get(DETECTOR_SHA_KEY) != meta[SHA_KEY]:
            return None  # trained on another HandleNet: the torch path would not use it either
        refiner = OnnxRefiner(r_session, RefinerConfig.from_dict(json.loads(r_meta[CONFIG_KEY])),
                              source=str(refiner_pt.with_suffix(".onnx")))
    if not input_is_dynamic(session) and int(session.get_inputs()[0].shape[-1]) != int(config["input_size"]):
        return None
    return RuntimeHandleDetector(session, tuple(config["class_names"]), int(config["input_size"]), refiner,
                                 score_threshold=score_threshold, source=str(weights.with_suffix(".onnx")))
