"""The simulated-door sweep: render each door once, run every (method, clusterer) variant on the
same capture, record errors and stage timings. Reproducible from the base seed; door i uses
``door_seed(seed, i)`` whatever the worker count or scheduling.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from pipeline.eval.pool import imap_tasks
from pipeline.geometry.camera import project_points
from pipeline.geometry.se3 import invert, transform_points
from pipeline.sim.config import SimConfig
from pipeline.sim.sample import SimSample, door_seed, simulate

__all__ = ["Variant", "EvalConfig", "DoorResult", "evaluate_sample", "evaluate_door", "run_sweep", "load_detector",
           "parse_variants", "door_result_from_json", "grasp_point_in_box"]

DETECTORS = ("prior", "learned")


@dataclass(frozen=True)
class Variant:
    """One estimator setting: method "refined" | "paper", clusterer "dbscan" | "kmeans" | "optics" | "em"."""

    method: str
    clusterer: str = "dbscan"

    @property
    def name(self) -> str:
        return f"{self.method}-{self.clusterer}"


def parse_variants(methods: list[str], clusterers: list[str]) -> tuple[Variant, ...]:
    """Every method with every clusterer, in the given order (ValueError on unknown names)."""
    from pipeline.perception.cluster.clustering import CLUSTERERS
    from pipeline.perception.config import METHODS

    for m in methods:
        if m not in METHODS:
            raise ValueError(f"methods: unknown method {m!r} (choose from {METHODS})")
    for c in clusterers:
        if c not in CLUSTERERS:
            raise ValueError(f"clusterers: unknown clusterer {c!r} (choose from {CLUSTERERS})")
    if not methods or not clusterers:
        raise ValueError("methods / clusterers: need at least one of each")
    return tuple(Variant(m, c) for m in methods for c in clusterers)


@dataclass(frozen=True)
class EvalConfig:
    """Sweep settings. n_doors; seed (base seed); variants; detector "prior" (projection of the
    a-priori handle) or "learned" (DET's torch detector, needs full colour); n_frames per capture;
    workers (processes); sim: the simulator config (image size, ranges, noise); no_map: detect
    without the a-priori door (``detect_handle(capture, None, ...)``, the learned detector alone),
    as on a robot that has no map of the door yet; detect_overrides: (field, value) pairs set on
    every variant's DetectConfig (ablations, e.g. ``(("multiscale", False),)``)."""

    n_doors: int = 100
    seed: int = 0
    variants: tuple[Variant, ...] = (Variant("refined"), Variant("paper"))
    detector: str = "prior"
    n_frames: int = 1
    workers: int = 1
    sim: SimConfig = field(default_factory=lambda: SimConfig(render_color="flat", raycast_threads=1))
    no_map: bool = False
    detect_overrides: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        if self.no_map and self.detector != "learned":
            raise ValueError("no_map: needs the learned detector (without a map there is no prior box)")
        if self.n_doors < 1:
            raise ValueError(f"n_doors: must be >= 1, got {self.n_doors}")
        if self.detector not in DETECTORS:
            raise ValueError(f"detector: must be one of {DETECTORS}, got {self.detector!r}")
        if self.workers < 1:
            raise ValueError(f"workers: must be >= 1, got {self.workers}")
        if self.n_frames < 1:
            raise ValueError(f"n_frames: must be >= 1, got {self.n_frames}")
        if not self.variants:
            raise ValueError("variants: need at least one")


@dataclass(frozen=True)
class DoorResult:
    """One door: its truth summary, the prior's error and, per variant name, the outcome.

    outcomes[name] = {"found", "reason", "error_mm", "error_W_mm", "error_H_mm", "normal_error_deg",
    "sigma_n_deg", "normal_source", "sigma_mm", "n_points", "in_box", "timing_ms"}; error_mm =
    ||p_WH_est - p_WH_truth|| [mm] (None when not found); normal_error_deg the angle between the
    estimate's z axis (n_W) and the true door normal [deg], sigma_n_deg the estimate's own 1-sigma
    for it and normal_source where it came from (None when not found); error_W_mm / error_H_mm: that error as a vector (3,) [mm] in W and in the true
    handle's frame H (a bias shows in their mean over doors, which the norm hides);
    in_box: the estimate's grasp point projects inside the true handle's image box in the frame
    it came from (issue 16's "found" on real frames; None when not found).
    """

    index: int
    seed: int
    handle_type: str
    face: str
    camera_distance_m: float
    prior_error_mm: float
    render_ms: float
    outcomes: dict
    cpu_ms: float = 0.0  # CPU time of this door in its worker (render + all variants)

    def to_json(self) -> dict:
        return dict(self.__dict__)


def load_detector(kind: str):
    """None for "prior" (detect_handle projects the mapped handle); DET's default learned detector
    for "learned", imported lazily (ValueError with the reason when it is not available)."""
    if kind == "prior":
        return None
    try:
        from pipeline.perception.detectors.shipped import load_default_detector
    except ImportError as exc:
        raise ValueError(f"detector: 'learned' needs pipeline.perception.detectors.runtime ({exc})") from None
    try:
        return load_default_detector()
    except (OSError, FileNotFoundError, RuntimeError, ValueError) as exc:
        raise ValueError(f"detector: the learned detector could not be loaded ({exc})") from None


def grasp_point_in_box(sample: SimSample, p_WH: np.ndarray, frame_index: int | None) -> bool:
    """Whether p_WH (3,) [m] projects inside the true handle's image box of frame ``frame_index``."""
    i = int(frame_index or 0)
    box = sample.truth.box_xyxy[i]
    if not np.all(np.isfinite(box)):
        return False
    p_C = transform_points(invert(sample.capture.camera_pose(i)), np.asarray(p_WH, dtype=float)[None])
    uv, in_front = project_points(p_C, sample.capture.intrinsics)
    if not in_front[0]:
        return False
    u, v = uv[0]
    # box_xyxy holds pixel indices [x0, x1) with centres at integers: its area spans x0 - 0.5 .. x1 - 0.5
    return bool(box[0] - 0.5 <= u <= box[2] - 0.5 and box[1] - 0.5 <= v <= box[3] - 0.5)


def evaluate_sample(sample: SimSample, variants: tuple[Variant, ...], detector=None, seed: int = 0,
                    no_map: bool = False, overrides: tuple[tuple[str, object], ...] = ()) -> dict:
    """Run every variant on one sample (with its a-priori door, or ``no_map``: without; with the
    DetectConfig ``overrides``); returns {variant name: outcome dict} (see DoorResult)."""
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle

    truth = sample.truth
    door = None if no_map else sample.prior
    outcomes = {}
    for v in variants:
        config = DetectConfig(method=v.method, clusterer=v.clusterer, seed=seed, **dict(overrides))
        t0 = time.perf_counter()
        try:
            est = detect_handle(sample.capture, door, detector, config)
        except Exception as exc:  # noqa: BLE001 - an estimator crash is a result to report, not a reason to stop
            outcomes[v.name] = {"found": False, "reason": f"exception: {type(exc).__name__}: {exc}", "error_mm": None,
                                "error_W_mm": None, "error_H_mm": None, "normal_error_deg": None, "sigma_mm": None, "n_points": 0, "in_box": None,
                                "timing_ms": {"wall": (time.perf_counter() - t0) * 1e3}, "exception": True}
            continue
        wall_ms = (time.perf_counter() - t0) * 1e3
        out = {"found": bool(est.found), "reason": est.reason, "error_mm": None, "error_W_mm": None,
               "error_H_mm": None, "normal_error_deg": None,
               "sigma_mm": None, "n_points": int(est.n_points), "box_source": est.detector, "in_box": None,
               "timing_ms": {**{k: float(x) for k, x in est.timing_ms.items()}, "wall": wall_ms}}
        if est.found:
            e_W = (np.asarray(est.p_WH, dtype=float) - truth.p_WH) * 1e3
            out["error_mm"] = float(np.linalg.norm(e_W))
            out["error_W_mm"] = e_W.tolist()
            out["error_H_mm"] = (truth.X_WH[:3, :3].T @ e_W).tolist()
            out["in_box"] = grasp_point_in_box(sample, est.p_WH, est.frame_index)
            if est.n_W is not None:  # the handle frame's z axis against the true door normal
                c = float(np.clip(np.dot(est.n_W, truth.n_W) / np.linalg.norm(est.n_W), -1.0, 1.0))
                out["normal_error_deg"] = float(np.degrees(np.arccos(c)))
            out["sigma_n_deg"] = None if est.sigma_n_rad is None else float(np.degrees(est.sigma_n_rad))
            out["normal_source"] = est.normal_source
            if est.sigma_p_m is not None:
                out["sigma_mm"] = float(est.sigma_p_m * 1e3)
        outcomes[v.name] = out
    return outcomes


def prior_error_mm(sample: SimSample) -> float:
    """Distance [mm] between the a-priori spec's grasp point and the truth (what the map alone gives)."""
    handle = sample.prior.handle_on(sample.truth.face)
    p = (sample.prior.X_WD @ handle.X_DH)[:3, 3]
    return float(np.linalg.norm(p - sample.truth.p_WH) * 1e3)


# per-process state for the pool workers
_WORKER: dict = {}


def _init_worker(config: EvalConfig) -> None:
    try:  # one BLAS/OpenMP thread per process: the workers are the parallelism
        from threadpoolctl import threadpool_limits

        _WORKER["limits"] = threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        pass
    _WORKER["config"] = config
    _WORKER["detector"] = load_detector(config.detector)


def evaluate_door(index: int, config: EvalConfig, detector=None) -> DoorResult:
    """Render door ``index`` of the sweep once and run every variant on it."""
    seed = door_seed(config.seed, index)
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    sample = simulate(seed, config.sim, n_frames=config.n_frames)
    render_ms = (time.perf_counter() - t0) * 1e3
    outcomes = evaluate_sample(sample, config.variants, detector, seed=seed % (2**31), no_map=config.no_map,
                               overrides=config.detect_overrides)
    t = sample.truth
    return DoorResult(index=index, seed=seed, handle_type=t.handle_type, face=t.face,
                      camera_distance_m=float(t.camera_distance_m[0]), prior_error_mm=prior_error_mm(sample),
                      render_ms=render_ms, outcomes=outcomes, cpu_ms=(time.process_time() - cpu0) * 1e3)


def _worker_door(index: int) -> DoorResult:
    return evaluate_door(index, _WORKER["config"], _WORKER["detector"])


def run_sweep(config: EvalConfig, progress: Callable[[int], None] | None = None, chunksize: int = 8,
              done: dict[int, DoorResult] | None = None,
              on_result: Callable[[DoorResult], None] | None = None, backend: str = "pool",
              address: str | None = None, ship_code: bool = False) -> list[DoorResult]:
    """Evaluate doors 0..n-1 (in ``config.workers`` processes, or on Ray with ``backend="ray"``:
    a local Ray, or the cluster at ``address``); results sorted by index, the same on either backend.

    ``done`` holds results already computed (a resumed sweep): those doors are not re-run.
    ``on_result(r)`` is called for each new result as it arrives (e.g. to append it to a file),
    ``progress(k)`` after each with the count done so far (including ``done``).
    """
    sim = config.sim
    if config.detector == "learned" and sim.render_color != "full":
        config = replace(config, sim=replace(sim, render_color="full"))  # a network needs real images
    results: dict[int, DoorResult] = {i: r for i, r in (done or {}).items() if i < config.n_doors}
    todo = [i for i in range(config.n_doors) if i not in results]

    def take(r: DoorResult) -> None:
        results[r.index] = r
        if on_result:
            on_result(r)
        if progress:
            progress(len(results))

    for r in imap_tasks(_worker_door, todo, config.workers, _init_worker, (config,), chunksize, backend=backend,
                        address=address, ship_code=ship_code):
        take(r)
    return [results[i] for i in sorted(results)]


def door_result_from_json(d: dict) -> DoorResult:
    return DoorResult(**d)
