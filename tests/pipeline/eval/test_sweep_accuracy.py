"""Seeded sweeps on the default path (learned detector, 1280×720) under both sensor models and without a
map, bounded near the measured figures (docs/evaluation.md); grasp_point_in_box on known answers; the
commands end to end."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.eval.report import error_stats as report_error_stats
from pipeline.eval.sweep import EvalConfig, Variant, run_sweep
from pipeline.sim.config import SimConfig


GROSS_MM = 5.0  # above this an estimate is a wrong box or grip, not a biased one (counted on its own)

# The default path (the shipped learned detector boxing the handle with the map's prior, 1280×720,
# full shading), 200 seeded doors per sensor model. Measured on the 10,000 doors of docs/evaluation.md:
# i.i.d. mean 0.20 / median 0.13 / p95 0.50 mm, 8 doors above 5 mm; realistic 1.32 / 1.12 / 2.68 mm,
# 32 above 5 mm. A mean over 200 doors moves by 0.5 mm per 100-mm outlier, so the mean bounded here is
# that of the doors within GROSS_MM, and the doors beyond it are bounded by count. A bias shows best in
# the signed mean error (the mean of the error vectors, in W and in the true handle's frame H), which
# on unbiased estimates is ≤ 0.06 mm (i.i.d.) and ≤ 0.14 mm (realistic) over 200 doors.
DEFAULT_PATH_BOUNDS = {  # sensor: mean within 5 mm, median, p95, within 3 mm, most over 5 mm, |signed mean|
    "d435i-iid": dict(mean=0.3, median=0.25, p95=0.8, within_3mm=0.98, gross=3, bias=0.25),
    "d435i-realistic": dict(mean=1.5, median=1.4, p95=3.0, within_3mm=0.93, gross=5, bias=0.4),
}


@pytest.mark.parametrize("sensor", list(DEFAULT_PATH_BOUNDS))
def test_default_path_error_bounds_on_200_seeded_doors(sensor):
    """Bounds near the measured figures (docs/evaluation.md, "What the tests bound"); a 1 mm bias in the
    refined estimate, in W or in the handle's frame, puts the signed mean near 1 mm and fails them."""
    bound = DEFAULT_PATH_BOUNDS[sensor]
    config = EvalConfig(n_doors=200, seed=2024, variants=(Variant("refined"),), detector="learned",
                        sim=SimConfig(sensor=sensor, raycast_threads=1), workers=2)
    assert (config.sim.image_width, config.sim.image_height) == (1280, 720)
    results = run_sweep(config)
    outcomes = [r.outcomes["refined-dbscan"] for r in results]
    assert all(o["found"] for o in outcomes), [(r.seed, o["reason"]) for r, o in zip(results, outcomes) if not o["found"]]
    assert sum(o["box_source"] == "torch" for o in outcomes) >= 0.97 * len(outcomes)  # the network's box, mostly
    errors = np.array([o["error_mm"] for o in outcomes])
    stats = report_error_stats(errors, len(errors))
    kept = errors <= GROSS_MM
    signed_W = np.array([o["error_W_mm"] for o in outcomes])[kept].mean(axis=0)
    signed_H = np.array([o["error_H_mm"] for o in outcomes])[kept].mean(axis=0)
    summary = (f"{sensor}: mean within {GROSS_MM} mm {errors[kept].mean():.3f}, median {stats['median_mm']:.3f}, "
               f"p95 {stats['p95_mm']:.3f}, within 3 mm {stats['within_3mm']:.3f}, over {GROSS_MM} mm "
               f"{int(np.sum(~kept))} (largest {np.sort(errors)[-3:].round(1)}), signed mean W {signed_W.round(3)} "
               f"H {signed_H.round(3)}")
    print(summary)
    assert errors[kept].mean() < bound["mean"], summary
    assert stats["median_mm"] < bound["median"] and stats["p95_mm"] < bound["p95"], summary
    assert stats["within_3mm"] >= bound["within_3mm"], summary
    assert np.sum(~kept) <= bound["gross"], summary
    assert np.linalg.norm(signed_W) < bound["bias"] and np.linalg.norm(signed_H) < bound["bias"], summary


def test_eval_command_writes_report(tmp_path):
    assert main(["eval", "--n", "3", "--seed", "1", "--workers", "1", "--out", str(tmp_path), "--width", "320",
                 "--height", "180", "--no-progress", "--methods", "refined", "paper", "--clusterers", "dbscan", "kmeans"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report["variants"]) == {"refined-dbscan", "refined-kmeans", "paper-dbscan", "paper-kmeans"}
    assert report["meta"]["seed"] == 1 and (tmp_path / "report.md").exists()


def test_bench_command_json(capsys):
    assert main(["bench", "--n", "1", "--width", "320", "--height", "180", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["stages_ms"]) == {"refined", "paper", "baseline"}
    stages = report["stages_ms"]
    for ours in ("refined", "paper"):  # the ratio is the baseline's median over ours, stage by stage
        for stage, ratio in report["ratio_baseline_over_ours"][ours].items():
            assert ratio == pytest.approx(stages["baseline"][stage]["median"] / max(stages[ours][stage]["median"], 1e-6))
    assert report["found"] == {"refined": 1.0, "paper": 1.0, "baseline": 1.0}
    assert report["detector"] == "prior" and report["target_median_ms"] == 20.0


def test_bench_command_times_the_learned_network_in_the_box_stage(capsys, monkeypatch):
    """--detector learned: the shipped network boxes the handle (its time in the box stage, against the
    33 ms target), found on a simulated 1280×720 door; no baseline ratio beside a network's time."""
    from pipeline.eval import sweep

    load = sweep.load_detector
    calls = {"n": 0}

    def load_slowed(kind):
        # the shipped network, each pass made 80 ms longer: whatever the machine's load, that time must
        # show in the box stage (and only there: it is the only stage that runs the network). With a map
        # the network runs on the window around the prior (predict); detect() goes through predict too.
        detector = load(kind)
        predict = detector.predict

        def slowed(image, *args, **kwargs):
            calls["n"] += 1
            time.sleep(0.08)
            return predict(image, *args, **kwargs)

        detector.predict = slowed
        return detector

    monkeypatch.setattr(sweep, "load_detector", load_slowed)
    assert main(["bench", "--n", "2", "--detector", "learned", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["detector"] == "learned" and report["target_median_ms"] == 33.0
    assert set(report["stages_ms"]) == {"refined", "paper"} and "ratio_baseline_over_ours" not in report
    assert report["found"] == {"refined": 1.0, "paper": 1.0}
    assert calls["n"] >= 5  # the warm-up, then each door once per method
    for method in ("refined", "paper"):
        assert report["stages_ms"][method]["box"]["median"] >= 80.0, report["stages_ms"][method]


def test_demo_command_writes_overlay(tmp_path, capsys):
    assert main(["demo", "--seed", "2", "--out", str(tmp_path), "--width", "640", "--height", "360", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (tmp_path / "demo_overlay.png").stat().st_size > 10000
    # the error is the distance from the estimate to the truth of that door, re-made here from its seed
    from pipeline.sim.sample import simulate

    truth = simulate(2, SimConfig(image_width=640, image_height=360)).truth
    np.testing.assert_allclose(result["truth"]["p_WH"], truth.p_WH, atol=1e-12)
    assert result["estimate"]["found"] and result["handle_type"] == truth.handle_type
    assert result["error_mm"] == pytest.approx(np.linalg.norm(np.asarray(result["estimate"]["p_WH"]) - truth.p_WH) * 1e3)
    assert result["error_mm"] < 5.0  # 4.30 mm measured on this door at 640×360 (its accuracy: the sweeps above)


def test_eval_resume_runs_only_missing_doors_and_matches_a_fresh_run(tmp_path):
    common = ["--seed", "3", "--workers", "1", "--width", "320", "--height", "180", "--no-progress", "--methods", "refined"]
    assert main(["eval", "--n", "2", "--out", str(tmp_path / "a"), *common]) == 0
    assert main(["eval", "--n", "3", "--out", str(tmp_path / "a"), "--resume", *common]) == 0
    assert main(["eval", "--n", "3", "--out", str(tmp_path / "b"), *common]) == 0
    a = json.loads((tmp_path / "a" / "report.json").read_text())
    b = json.loads((tmp_path / "b" / "report.json").read_text())
    assert a["meta"]["resumed_doors"] == 2 and a["n_doors"] == 3
    assert a["variants"]["refined-dbscan"]["mean_mm"] == b["variants"]["refined-dbscan"]["mean_mm"]
    assert main(["eval", "--n", "3", "--out", str(tmp_path / "a"), "--resume", "--report-only", *common]) == 0


def test_the_true_grasp_point_lies_in_the_true_box_and_a_far_one_does_not():
    from pipeline.eval.sweep import grasp_point_in_box
    from pipeline.sim.sample import door_seed, simulate

    sample = simulate(door_seed(3, 0), SimConfig(image_width=640, image_height=360, render_color="flat"))
    assert grasp_point_in_box(sample, sample.truth.p_WH, 0)
    assert not grasp_point_in_box(sample, sample.truth.p_WH + np.array([0.0, 0.0, 0.3]), 0)  # 30 cm above


def _sample_with_box(box_xyxy) -> tuple:
    """A real simulated door's spec and truth on a hand-made two-frame capture: K with fx = fy = 512 and
    a half-integer centre (pixels land exactly where asked), frame 0 at W's origin, frame 1 moved 1 m along
    x; the truth's handle box replaced by ``box_xyxy`` (2, 4)."""
    from dataclasses import replace

    from pipeline.io.capture import capture_from_arrays
    from pipeline.sim.sample import SimSample, simulate

    sample = simulate(3, SimConfig(image_width=320, image_height=180, render_color="flat"))
    X_WC = np.stack([np.eye(4), np.eye(4)])
    X_WC[1, 0, 3] = 1.0
    K = np.array([[512.0, 0.0, 160.0], [0.0, 512.0, 90.0], [0.0, 0.0, 1.0]])
    capture = capture_from_arrays({"color": np.zeros((2, 180, 320, 3), np.uint8), "depth": np.full((2, 180, 320), 1000, np.uint16),
                                   "K": K, "X_WC": X_WC})
    truth = replace(sample.truth, box_xyxy=np.asarray(box_xyxy, dtype=float))
    return SimSample(capture, sample.prior, truth)


def _at_pixel(u: float, v: float, z: float = 1.0, frame: int = 0) -> np.ndarray:
    """The point of W that frame ``frame`` of _sample_with_box sees at pixel (u, v), depth z [m]."""
    return np.array([(u - 160.0) * z / 512.0 + frame * 1.0, (v - 90.0) * z / 512.0, z])


def test_grasp_point_in_box_known_answers_at_the_pixel_edges():
    """box_xyxy holds pixel indices [x0, x1) with pixel centres at integers, so box (10, 20, 30, 40)
    covers u in [9.5, 29.5] and v in [19.5, 39.5]: the edges themselves are inside, 1/1024 px beyond
    them is not; a point behind the camera is never inside; frame_index picks the frame's pose and box."""
    from pipeline.eval.sweep import grasp_point_in_box

    sample = _sample_with_box([[10, 20, 30, 40], [100, 50, 120, 60]])
    eps = 1.0 / 1024  # exact in binary: the projections below are exact
    inside = [(20.0, 30.0), (9.5, 30.0), (29.5, 30.0), (20.0, 19.5), (20.0, 39.5), (9.5, 19.5), (29.5, 39.5)]
    outside = [(9.5 - eps, 30.0), (29.5 + eps, 30.0), (20.0, 19.5 - eps), (20.0, 39.5 + eps), (30.0, 30.0),
               (9.0, 19.0), (160.0, 90.0)]
    for u, v in inside:
        assert grasp_point_in_box(sample, _at_pixel(u, v), 0), (u, v)
        assert grasp_point_in_box(sample, _at_pixel(u, v, z=3.7), None), (u, v)  # None: frame 0; any depth
    for u, v in outside:
        assert not grasp_point_in_box(sample, _at_pixel(u, v), 0), (u, v)
    # behind the camera: (-x, -y, -z) projects to the same pixel as (x, y, z), and is not in the box
    assert not grasp_point_in_box(sample, -_at_pixel(20.0, 30.0), 0)
    assert not grasp_point_in_box(sample, _at_pixel(20.0, 30.0) * np.array([1.0, 1.0, 0.0]), 0)  # on the camera plane
    # frame 1: its own pose (1 m along x) and its own box
    assert grasp_point_in_box(sample, _at_pixel(110.0, 55.0, frame=1), 1)
    assert not grasp_point_in_box(sample, _at_pixel(110.0, 55.0, frame=0), 1)  # frame 0's view of that pixel
    assert not grasp_point_in_box(sample, _at_pixel(20.0, 30.0, frame=1), 1)  # frame 0's box, seen from frame 1
    # a frame where the handle is not seen (NaN box): nothing is inside
    unseen = _sample_with_box([[np.nan] * 4, [100, 50, 120, 60]])
    assert not grasp_point_in_box(unseen, _at_pixel(20.0, 30.0), 0)


def test_no_map_in_box_rate_on_40_seeded_doors():
    """Without a map (the learned detector alone), realistic sensor, 0.3-1.5 m, all five handle types as
    `make eval-nomap`: the grasp point lands in the true handle's box on >= 85 % of 40 doors, at most one
    miss that is not a flush pull (flush pulls are the known weak case), and the doors in the box are
    located to a few mm. (Until the no-map ranking, issue 26, these doors gave 37 / 40, but 3 of those were
    a flush box's centre on the plane with no supporting point, which is no longer reported as a find:
    35 / 40 now, every one of them supported by depth.)"""
    sim = SimConfig(sensor="d435i-realistic", raycast_threads=1, camera_distance_m=(0.3, 1.5),
                    handle_types=("lever", "knob", "pull_bar", "push_bar", "flush"))
    results = run_sweep(EvalConfig(n_doors=40, seed=30000, variants=(Variant("refined"),), detector="learned",
                                   no_map=True, sim=sim, workers=2))
    outcomes = [r.outcomes["refined-dbscan"] for r in results]
    in_box = np.array([bool(o["in_box"]) for o in outcomes])
    misses = [(r.seed, r.handle_type, round(r.camera_distance_m, 2), o["reason"][:60]) for r, o in zip(results, outcomes)
              if not o["in_box"]]
    errors = np.array([o["error_mm"] for o in outcomes if o["in_box"]])
    print(f"no map: in the box {in_box.sum()} / {len(in_box)}, median error in the box {np.median(errors):.2f} mm, "
          f"misses {misses}")
    assert all(o["box_source"] == "torch" for o in outcomes if o["found"])
    assert in_box.mean() >= 0.85, misses
    assert all(o["n_points"] > 0 for o in outcomes if o["found"])  # a guess is not a find
    assert sum(t != "flush" for _, t, _, _ in misses) <= 1, misses
    assert np.median(errors) < 3.0, np.median(errors)
    assert report_error_stats([o["error_mm"] for o in outcomes], len(outcomes))["found_rate"] >= in_box.mean()


def test_no_map_eval_detects_without_the_door_and_reports_the_in_box_rate(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="no_map"):
        EvalConfig(no_map=True, detector="prior")
    assert main(["eval", "--n", "3", "--seed", "5", "--workers", "1", "--out", str(tmp_path), "--no-progress",
                 "--methods", "refined", "--no-map", "--distance", "0.5", "0.9", "--handle-types", "lever", "knob"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    v = report["variants"]["refined-dbscan"]
    assert report["meta"]["no_map"] is True and report["meta"]["camera_distance_m"] == [0.5, 0.9]
    assert v["in_box_rate"] >= 2 / 3 and v["in_box_rate"] <= v["found_rate"]
    assert set(v["in_box_by_handle_type"]) <= {"lever", "knob"}
    doors = [json.loads(line) for line in (tmp_path / "doors.jsonl").read_text().splitlines()]
    assert all(0.5 <= d["camera_distance_m"] <= 0.9 + 0.1 for d in doors)
    assert all(d["outcomes"]["refined-dbscan"]["box_source"] == "torch" for d in doors)  # no prior box to fall back on


def test_bench_without_a_map_times_the_learned_detector_alone(capsys):
    assert main(["bench", "--n", "1", "--detector", "learned", "--no-map", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["no_map"] is True and report["found"]["refined"] == 1.0
    assert main(["bench", "--n", "1", "--no-map"]) == 2  # the map's box is the only other box source
