"""A seeded 50-door sweep: the refined estimator stays under an error bound (measured, see
docs/evaluation.md), and the commands run end to end."""

from __future__ import annotations

import json

import numpy as np

from pipeline.cli import main
from pipeline.eval.sweep import EvalConfig, Variant, run_sweep
from pipeline.sim.config import SimConfig


def test_refined_error_bound_on_50_seeded_doors():
    sim = SimConfig(image_width=640, image_height=360, render_color="flat", raycast_threads=1)
    results = run_sweep(EvalConfig(n_doors=50, seed=2024, variants=(Variant("refined"),), sim=sim, workers=2))
    errors = np.array([r.outcomes["refined-dbscan"]["error_mm"] for r in results if r.outcomes["refined-dbscan"]["found"]])
    found_rate = len(errors) / len(results)
    assert found_rate >= 0.96
    assert np.median(errors) < 1.5 and errors.mean() < 2.0
    assert np.percentile(errors, 90) < 4.0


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
    assert report["ratio_baseline_over_ours"]["refined"]["total"] > 0
    assert report["detector"] == "prior" and report["target_median_ms"] == 20.0


def test_bench_command_times_the_learned_network_in_the_box_stage(capsys):
    """--detector learned: the shipped network boxes the handle (its time in the box stage, against the
    33 ms target), found on a simulated 1280×720 door; no baseline ratio beside a network's time."""
    assert main(["bench", "--n", "2", "--detector", "learned", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["detector"] == "learned" and report["target_median_ms"] == 33.0
    assert set(report["stages_ms"]) == {"refined", "paper"} and "ratio_baseline_over_ours" not in report
    assert report["found"]["refined"] == 1.0
    assert main(["bench", "--n", "2", "--no-baseline", "--json"]) == 0
    prior = json.loads(capsys.readouterr().out)
    # the network's few ms are in the box stage, which the map's projection does in well under one
    assert report["stages_ms"]["refined"]["box"]["median"] > prior["stages_ms"]["refined"]["box"]["median"] + 1.0


def test_demo_command_writes_overlay(tmp_path, capsys):
    assert main(["demo", "--seed", "2", "--out", str(tmp_path), "--width", "640", "--height", "360", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (tmp_path / "demo_overlay.png").stat().st_size > 10000
    assert result["estimate"]["found"] and result["error_mm"] < 20.0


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
