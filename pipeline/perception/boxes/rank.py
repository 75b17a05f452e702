"""Ranking without a map: every box source scored together, geometry able to overrule colour.

Without a map nothing but the detector's colour score says which box holds the handle, and on
real frames a confident box on a perforated mesh door or a strip of wall beats the right one. So
every source - the detector's first pass, its other input scales, native tiles of its door boxes,
and the depth proposals (``proposals.py``) - hands its handle boxes to one ranking. Each box is
described by what the depth inside and around it says (``box_features``, vectorised over the
box's pixels): the plane fitted on a ring one box-size wide around it; whether something stands
off that plane or is recessed into it inside the box, with a grip's or a recess's physical size
(metres, from depth); whether the ring is a planar, unbroken surface (a leaf) rather than a mesh
(pixels seen through it behind the plane, holes, depth steps between neighbours) or an edge
(things standing proud of the ring: a jamb, a frame). A logistic model over those features and the
colour score's logit gives each box a probability of holding the handle (``box_score``); its
coefficients were fitted on simulated no-map frames where the truth is known
(``scripts/fit_box_ranking.py``, see ``RankConfig``), so the score is also the estimate's
``confidence``.

The cheap sources (first pass, depth proposals) are ranked first; the other scales (3 more
network passes) join the ranking only when no box reached ``enough_score``, the native tiles (up
to 8) only when none reached ``tile_score`` - so a confident colour box the geometry does not back
no longer keeps the other sources from running, and a frame the cheap sources settle costs no
more passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics

from ..context import box_int, oriented_to_camera
from ..detectors.base import Detection
from ..detectors.boxes import nms
from ..detectors.multiscale import DOOR_CLASSES, MultiScaleConfig, door_tiles
from ..plane.ransac import RansacConfig, fit_plane_ransac
from .proposals import ProposalConfig, depth_proposals, score_proposals

__all__ = ["FEATURES", "RankConfig", "BoxCandidate", "RankedBox", "box_features", "rank_boxes", "collect_and_rank",
           "explain"]

# the ranking's features, in the order of RankConfig.coefficients
FEATURES = ("colour_logit", "proud_support", "proud_grip", "recess_support", "recess_grip", "box_behind", "ring_proud",
            "ring_behind", "ring_planar", "ring_holes", "ring_edges", "no_plane", "depth_proposal",
            "proposal_ring_proud", "spans_image", "proud_and_recess")


@dataclass(frozen=True)
class RankConfig:
    """ring_scale: the plane ring reaches this many box sizes (longest side, >= 40 px) beyond the
    box [1]; max_window_samples: depth samples read per box and ring (integer stride) [1];
    ring_min_points: fewer valid ring samples means no plane [1]; ransac_threshold_m: the ring
    plane's inlier band [m]; depth_rms_at_1m_m: depth noise at 1 m, grows with z^2 [m];
    proud_m (lo, hi): a grip stands this far off the plane [m]; recess_m (lo, hi): a recess lies
    this far behind it [m] (a 3x3 mean, and beyond one pixel's noise sigma); behind_m: a pixel
    farther behind than this (and 3 sigma) is seen through the surface, deeper than any recess [m];
    jump_m: a step between neighbouring samples larger than this is a depth edge [m];
    grip_length_m / grip_width_m (lo, hi): a proud region's extent along / across its principal
    axis on the plane [m]; recess_length_m (lo, hi) / recess_width_max_m: the same for a recess
    [m]; support_px: the full-resolution pixel count at which support saturates [px];
    image_edge_px: a box within this of two opposite image edges spans the image [px];
    max_candidates: boxes ranked per frame after merging the sources (highest colour score first)
    [1]; nms_iou: boxes of several sources overlapping this much are one [1]; enough_score: the
    other scales run only while no box scores this [0-1]; tile_score: the native tiles (up to 8
    more passes) only while none scores this [0-1]; min_score: boxes below this are not tried (0.05: the fit's 0-0.2 band held a handle 0.8 % of the time, and at 0.02 a bare box's spurious 3-mm "recess" under the leaf normal was reported)
    [0-1]; max_tries: the best this many boxes are tried in turn until one yields a supported
    estimate; coefficients / intercept: the logistic model over FEATURES, fitted by
    ``.venv/bin/python scripts/fit_box_ranking.py --n 60 --seed 7000 --n-check 30`` (732 boxes of
    60 simulated no-map frames, 1280x720, d435i-realistic, all five handle types, 0.3-1.5 m, half
    with a perforated panel beside the handle, confident distractor boxes on it and on the wall; a
    box is the handle's when it holds the true box's centre and overlaps it by IoU >= 0.1;
    L2-regularised, C = 1; docs/perception.md "Without a map"); multiscale: the scales and tiles;
    proposals: the depth proposals' settings; seed: RANSAC seed."""

    ring_scale: float = 1.0
    max_window_samples: int = 4000
    ring_min_points: int = 40
    ransac_threshold_m: float = 0.01
    depth_rms_at_1m_m: float = 0.0024
    proud_m: tuple[float, float] = (0.012, 0.15)
    recess_m: tuple[float, float] = (0.004, 0.06)
    behind_m: float = 0.05
    jump_m: float = 0.02
    grip_length_m: tuple[float, float] = (0.02, 0.70)
    grip_width_m: tuple[float, float] = (0.008, 0.12)
    recess_length_m: tuple[float, float] = (0.03, 0.45)
    recess_width_max_m: float = 0.12
    support_px: int = 600
    image_edge_px: float = 8.0
    max_candidates: int = 12
    nms_iou: float = 0.5
    enough_score: float = 0.8
    tile_score: float = 0.5
    min_score: float = 0.05
    max_tries: int = 3
    coefficients: tuple[float, ...] = (0.206, 2.718, 2.895, 3.347, 1.526, -0.327, 1.903, -0.19, -0.425, -1.324, -1.526,
                                       0.0, -0.629, 0.387, -1.212, -1.414)
    intercept: float = -3.837
    multiscale: MultiScaleConfig = field(default_factory=MultiScaleConfig)
    proposals: ProposalConfig = field(default_factory=ProposalConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.coefficients) != len(FEATURES):
            raise ValueError(f"coefficients: need {len(FEATURES)} values ({', '.join(FEATURES)}), "
                             f"got {len(self.coefficients)}")
        if self.ring_scale <= 0 or self.max_window_samples < 100 or self.ring_min_points < 3:
            raise ValueError("ring_scale > 0, max_window_samples >= 100 and ring_min_points >= 3 required")
        if self.max_candidates < 1 or self.max_tries < 1 or self.support_px < 1:
            raise ValueError("max_candidates, max_tries and support_px must be >= 1")
        for name in ("proud_m", "recess_m", "grip_length_m", "grip_width_m", "recess_length_m"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi:
                raise ValueError(f"{name}: need 0 <= lo < hi [m], got {(lo, hi)}")
        if not (0.0 <= self.min_score <= 1.0 and 0.0 <= self.enough_score and 0.0 <= self.tile_score):
            raise ValueError("min_score in [0, 1], enough_score >= 0 and tile_score >= 0 required")


@dataclass(frozen=True)
class BoxCandidate:
    """A handle box (4,) xyxy px from one source ("detector", "scale:320", "tile",
    "depth-proposal"), with that source's colour score in [0, 1]."""

    box_xyxy: np.ndarray
    colour_score: float
    source: str


@dataclass(frozen=True)
class RankedBox:
    """A candidate with its features (FEATURES order) and the ranking's score in [0, 1]."""

    candidate: BoxCandidate
    features: np.ndarray
    score: float

    @property
    def box_xyxy(self) -> np.ndarray:
        return self.candidate.box_xyxy

    @property
    def source(self) -> str:
        return self.candidate.source


def _extent(q: np.ndarray) -> tuple[float, float]:
    """Extent (long, short) [m] of points q (N, 2) on the plane along their principal axes (2-98 %)."""
    if len(q) < 5:
        return 0.0, 0.0
    c = q - q.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    a, b = c @ vecs[:, 1], c @ vecs[:, 0]
    lo_a, hi_a = np.percentile(a, [2, 98])
    lo_b, hi_b = np.percentile(b, [2, 98])
    return float(hi_a - lo_a), float(hi_b - lo_b)


def box_features(box: np.ndarray, colour_score: float, source: str, depth: np.ndarray, depth_scale: float,
                 intr: CameraIntrinsics, config: RankConfig = RankConfig()) -> np.ndarray:
    """The ranking's features (FEATURES order) of ``box`` (4,) xyxy px on ``depth`` (H, W) raw
    units: the box and a ring around it read at one integer stride, the ring's plane by seeded
    RANSAC, every pixel's height over it compared at once."""
    import cv2

    f = dict.fromkeys(FEATURES, 0.0)
    c = float(np.clip(colour_score, 1e-3, 1.0 - 1e-3))
    f["colour_logit"] = float(np.clip(math.log(c / (1.0 - c)), -4.0, 4.0))
    f["depth_proposal"] = 1.0 if source == "depth-proposal" else 0.0
    box = np.asarray(box, dtype=float)
    # cut by the image at both ends: something longer than the view (a jamb, a door's edge), no grip
    edge = config.image_edge_px
    f["spans_image"] = float((box[1] <= edge and box[3] >= intr.height - edge)
                             or (box[0] <= edge and box[2] >= intr.width - edge))
    grow = config.ring_scale * max(box[2] - box[0], box[3] - box[1], 40.0)
    x0, y0, x1, y1 = box_int(box + np.array([-grow, -grow, grow, grow]), intr.width, intr.height)
    s = max(1, int(math.ceil(math.sqrt(max((x1 - x0) * (y1 - y0), 1) / config.max_window_samples))))
    z = depth[y0:y1:s, x0:x1:s].astype(np.float64) * depth_scale
    vv, uu = np.mgrid[y0:y1:s, x0:x1:s].astype(np.float64)
    rays = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)], axis=-1)
    valid = z > 0
    inside = (uu >= box[0]) & (uu < box[2]) & (vv >= box[1]) & (vv < box[3])
    ring = ~inside
    ring_valid = valid & ring
    f["ring_holes"] = 1.0 - float(ring_valid.sum()) / max(int(ring.sum()), 1)
    if ring_valid.sum() < config.ring_min_points:
        f["no_plane"] = 1.0
        return np.array([f[k] for k in FEATURES])
    pts = rays[ring_valid] * z[ring_valid][:, None]
    rng = np.random.default_rng(config.seed)
    if len(pts) > 1500:
        pts = pts[rng.choice(len(pts), 1500, replace=False)]
    fit = fit_plane_ransac(pts, RansacConfig(distance_threshold_m=config.ransac_threshold_m, seed=config.seed,
                                             min_inliers=min(50, config.ring_min_points)))
    if fit is None:
        f["no_plane"] = 1.0
        return np.array([f[k] for k in FEATURES])
    plane = oriented_to_camera(fit.plane)
    h = np.where(valid, z * (rays @ plane.normal) + plane.offset, 0.0)
    sigma = config.depth_rms_at_1m_m * z * z
    n_ring = max(int(ring_valid.sum()), 1)
    proud = valid & (h > config.proud_m[0]) & (h < config.proud_m[1])
    f["ring_planar"] = float(np.count_nonzero(ring_valid & (np.abs(h) < np.maximum(config.ransac_threshold_m,
                                                                                     3.0 * sigma)))) / n_ring
    through_ring = ring_valid & (h < -np.maximum(config.behind_m, 3.0 * sigma))
    f["ring_behind"] = float(np.count_nonzero(through_ring)) / n_ring
    f["ring_proud"] = float(np.count_nonzero(ring_valid & proud)) / n_ring
    # a depth proposal's box holds its whole region: what stands proud around it is other structure
    f["proposal_ring_proud"] = f["ring_proud"] * f["depth_proposal"]
    # depth edges between neighbouring samples (a mesh alternates between its face and what lies behind)
    jump_x = valid[:, 1:] & valid[:, :-1] & (np.abs(z[:, 1:] - z[:, :-1]) > config.jump_m)
    jump_y = valid[1:, :] & valid[:-1, :] & (np.abs(z[1:, :] - z[:-1, :]) > config.jump_m)
    pairs = np.count_nonzero(ring_valid[:, 1:] & ring_valid[:, :-1]) + np.count_nonzero(ring_valid[1:] & ring_valid[:-1])
    f["ring_edges"] = float(np.count_nonzero(jump_x & ring[:, 1:]) + np.count_nonzero(jump_y & ring[1:])) / max(pairs, 1)
    # on the plane's 2D basis: physical extents of what stands off / lies behind inside the box
    n = plane.normal
    e1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    full_px = s * s
    in_proud = proud & inside
    n_proud = int(np.count_nonzero(in_proud))
    saturate = math.log1p(config.support_px / 30.0)
    if n_proud:
        f["proud_support"] = min(1.0, math.log1p(n_proud * full_px / 30.0) / saturate)
        p = rays[in_proud] * z[in_proud][:, None]
        long_m, short_m = _extent(np.stack([p @ e1, p @ e2], axis=1))
        lo, hi = config.grip_length_m
        f["proud_grip"] = float(lo <= long_m <= hi and config.grip_width_m[0] <= short_m <= config.grip_width_m[1])
    through = valid & (h < -np.maximum(config.behind_m, 3.0 * sigma))
    f["box_behind"] = float(np.count_nonzero(through & inside)) / max(int(np.count_nonzero(valid & inside)), 1)
    # a recess: 3x3 means of the height (noise halves, the recess does not) well behind the plane;
    # pixels seen through the surface (a mesh's holes) are no recess and left out of the means
    shallow = valid & ~through
    num = cv2.blur(np.where(shallow, h, 0.0).astype(np.float32), (3, 3), borderType=cv2.BORDER_REPLICATE)
    den = cv2.blur(shallow.astype(np.float32), (3, 3), borderType=cv2.BORDER_REPLICATE)
    smooth = np.where(den > 0.3, num / np.maximum(den, 1e-6), 0.0)
    in_recess = inside & shallow & (smooth < -np.maximum(config.recess_m[0], sigma)) & (smooth > -config.recess_m[1])
    n_recess = int(np.count_nonzero(in_recess))
    if n_recess:
        f["recess_support"] = min(1.0, math.log1p(n_recess * full_px / 30.0) / saturate)
        p = rays[in_recess] * z[in_recess][:, None]
        long_m, short_m = _extent(np.stack([p @ e1, p @ e2], axis=1))
        lo, hi = config.recess_length_m
        f["recess_grip"] = float(lo <= long_m <= hi and short_m <= config.recess_width_max_m)
    # both at once: a jamb or frame edge proud of the leaf beside the gap behind it, not one grip
    f["proud_and_recess"] = min(f["proud_support"], f["recess_support"])
    return np.array([f[k] for k in FEATURES])


def _score(features: np.ndarray, config: RankConfig) -> float:
    logit = float(config.intercept + np.dot(config.coefficients, features))
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, logit))))


def rank_boxes(candidates: list[BoxCandidate], depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics,
               config: RankConfig = RankConfig(), known: dict[int, RankedBox] | None = None) -> list[RankedBox]:
    """The candidates merged (boxes of several sources overlapping by ``nms_iou`` are one, the
    higher colour score's kept; at most ``max_candidates``), scored, best first (stable).
    ``known``: boxes already scored, by ``id`` of their candidate (filled in; a re-ranking with
    more sources reads each box's depth once)."""
    if not candidates:
        return []
    boxes = np.array([c.box_xyxy for c in candidates], dtype=float).reshape(-1, 4)
    colour = np.array([c.colour_score for c in candidates], dtype=float)
    keep = nms(boxes, colour, config.nms_iou)[:config.max_candidates]
    ranked = []
    known = {} if known is None else known
    for k in keep:
        cand = candidates[int(k)]
        if id(cand) not in known:
            feats = box_features(cand.box_xyxy, cand.colour_score, cand.source, depth, depth_scale, intr, config)
            known[id(cand)] = RankedBox(cand, feats, _score(feats, config))
        ranked.append(known[id(cand)])
    ranked.sort(key=lambda r: -r.score)
    return ranked


def _handle_candidates(boxes: np.ndarray, scores: np.ndarray, ids: np.ndarray, handle: int, source: str,
                       offset: np.ndarray | None = None) -> list[BoxCandidate]:
    keep = np.asarray(ids) == handle
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)[keep]
    if offset is not None:
        b = b + offset
    return [BoxCandidate(bb, float(sc), source) for bb, sc in zip(b, np.asarray(scores, dtype=float)[keep])]


def _proposal_candidates(detector, color: np.ndarray, depth: np.ndarray, depth_scale: float,
                         intr: CameraIntrinsics, first: list[Detection], config: RankConfig) -> list[BoxCandidate]:
    boxes, strength = depth_proposals(depth, depth_scale, intr, first, config.proposals)
    if len(boxes) == 0:
        return []
    if getattr(detector, "refiner", None) is not None:
        dets = score_proposals(detector, color, boxes, strength, config.proposals)
        return [BoxCandidate(np.asarray(d.box_xyxy, dtype=float), float(d.score), "depth-proposal") for d in dets]
    # no refiner to look at the colour: the geometry's own strength, weighted as score_proposals does
    w = config.proposals.geometry_weight
    return [BoxCandidate(b, float(w * g), "depth-proposal") for b, g in zip(boxes, strength)
            if w * g >= config.proposals.min_score]


def _scale_candidates(detector, color: np.ndarray, config: RankConfig) -> list[BoxCandidate]:
    """The other input scales (a network that takes any input size only)."""
    handle = detector.class_names.index("handle")
    out: list[BoxCandidate] = []
    for size in config.multiscale.input_sizes_px if getattr(detector, "any_input_size", False) else ():
        out += _handle_candidates(*detector.predict(color, input_size=size), handle, f"scale:{size}")
    return out


def _tile_candidates(detector, color: np.ndarray, first: list[Detection], config: RankConfig) -> list[BoxCandidate]:
    """Native-resolution tiles of the first pass's door boxes (one image px per network px)."""
    handle = detector.class_names.index("handle")
    ms = config.multiscale
    out: list[BoxCandidate] = []
    if ms.max_tiles:
        doors = np.array([d.box_xyxy for d in first if d.class_name in DOOR_CLASSES and d.score >= ms.door_score])
        height, width = color.shape[:2]
        for x0, y0, x1, y1 in door_tiles(doors, width, height, int(detector.input_size), ms):
            b, sc, ids = detector.predict(np.ascontiguousarray(color[y0:y1, x0:x1]))
            out += _handle_candidates(b, sc, ids, handle, "tile", np.array([x0, y0, x0, y0], dtype=float))
    return out


def _costly_candidates(detector, color: np.ndarray, first: list[Detection], config: RankConfig) -> list[BoxCandidate]:
    """The other input scales and the native tiles of the first pass's door boxes."""
    if not hasattr(detector, "predict") or "handle" not in getattr(detector, "class_names", ()):
        return []
    return _scale_candidates(detector, color, config) + _tile_candidates(detector, color, first, config)


def collect_and_rank(detector, first: list[Detection], color: np.ndarray, depth: np.ndarray, depth_scale: float,
                     intr: CameraIntrinsics, config: RankConfig = RankConfig(), multiscale: bool = True,
                     proposals: bool = True) -> tuple[list[RankedBox], list[str]]:
    """Every source's handle boxes ranked together, best first, and the sources that ran. The
    first pass (``first``: the detector's detections on ``color``) and the depth proposals are
    ranked first; the other scales join when no box reaches ``enough_score``, then the tiles
    when none reaches ``tile_score`` (each joins the ranking of all boxes so far)."""
    cands = [BoxCandidate(np.asarray(d.box_xyxy, dtype=float), float(d.score), "detector")
             for d in first if d.class_name == "handle"]
    ran = ["detector"]
    if proposals:
        cands += _proposal_candidates(detector, color, depth, depth_scale, intr, first, config)
        ran.append("depth-proposal")
    known: dict[int, RankedBox] = {}
    ranked = rank_boxes(cands, depth, depth_scale, intr, config, known)
    learned = hasattr(detector, "predict") and "handle" in getattr(detector, "class_names", ())
    if not (multiscale and learned):
        return ranked, ran
    for name, enough, more_of in (("scales", config.enough_score, lambda: _scale_candidates(detector, color, config)),
                                  ("tiles", config.tile_score, lambda: _tile_candidates(detector, color, first, config))):
        if ranked and ranked[0].score >= enough:
            break
        more = more_of()
        ran.append(name)
        if more:
            cands = cands + more
            ranked = rank_boxes(cands, depth, depth_scale, intr, config, known)
    return ranked, ran


_GOOD = {"proud_support": "something stands off the plane", "proud_grip": "a grip's size",
         "recess_support": "a recess behind the plane", "recess_grip": "a recess's size",
         "ring_proud": "proud parts around it (a neck, the jamb by the latch)", "colour_logit": "the colour score"}
_BAD = {"box_behind": "seen through inside the box (a mesh's holes)",
        "ring_behind": "the ring is seen through (a mesh or a gap)", "ring_edges": "depth steps all around (a mesh)",
        "ring_holes": "holes in the depth around it", "no_plane": "no plane around it",
        "colour_logit": "a weak colour score", "depth_proposal": "a depth proposal",
        "proposal_ring_proud": "more proud structure around it", "spans_image": "longer than the view (a jamb or edge)",
        "proud_and_recess": "proud beside a gap (a jamb or frame edge)"}


def _describe(r: RankedBox, config: RankConfig, good: bool) -> str:
    """The box's strongest cues for (``good``) or against it, in words."""
    contrib = np.asarray(config.coefficients) * r.features
    supported = r.features[FEATURES.index("proud_support")] > 0 or r.features[FEATURES.index("recess_support")] > 0
    if good:
        order = np.argsort(-contrib, kind="stable")
        words = [_GOOD[FEATURES[k]] for k in order if FEATURES[k] in _GOOD and contrib[k] > 0.05][:3]
        if not supported:
            words.append("but nothing stands off or is recessed")
    else:
        order = np.argsort(contrib, kind="stable")
        words = [] if supported else ["nothing stands off or is recessed"]
        words += [_BAD[FEATURES[k]] for k in order if FEATURES[k] in _BAD and contrib[k] < -0.05][:2]
    return ", ".join(words) if words else "no strong cue"


def explain(ranked: list[RankedBox], chosen: int, config: RankConfig = RankConfig()) -> str:
    """Why ``ranked[chosen]`` won, in words (for the estimate's ``reason``)."""
    r = ranked[chosen]
    text = (f"box from {r.source} (colour {r.candidate.colour_score:.2f}) ranked {r.score:.2f} of "
            f"{len(ranked)}: {_describe(r, config, True)}")
    beaten = [o for k, o in enumerate(ranked) if k != chosen and o.candidate.colour_score > r.candidate.colour_score]
    if beaten:
        o = max(beaten, key=lambda x: x.candidate.colour_score)
        text += (f"; over a more colourful box from {o.source} (colour {o.candidate.colour_score:.2f}, "
                 f"ranked {o.score:.2f}: {_describe(o, config, False)})")
    return text
