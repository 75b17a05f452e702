"""Report statistics on hand-made results, and the sweep's reproducibility across workers."""

from __future__ import annotations

import json

import pytest

from pipeline.eval.report import error_stats, markdown_report, summarise, write_report
from pipeline.eval.sweep import DoorResult, EvalConfig, Variant, parse_variants, run_sweep
from pipeline.sim.config import SimConfig


def _result(i: int, err: float | None, handle_type: str = "lever", dist: float = 0.5) -> DoorResult:
    out = {"found": err is not None, "reason": "ok" if err is not None else "no handle points: 3", "error_mm": err,
           "normal_error_deg": 0.1 if err is not None else None, "sigma_mm": 1.0, "n_points": 10,
           "timing_ms": {"total": float(i), "plane": 1.0}}
    return DoorResult(index=i, seed=i, handle_type=handle_type, face="+y", camera_distance_m=dist,
                      prior_error_mm=20.0, render_ms=50.0, outcomes={"refined-dbscan": out})


def test_error_stats_known_values():
    s = error_stats([1.0, 2.0, 3.0, None], 4)
    assert s["found_rate"] == 0.75 and s["mean_mm"] == 2.0 and s["median_mm"] == 2.0 and s["max_mm"] == 3.0
    assert s["p95_mm"] == pytest.approx(2.9)
    assert error_stats([None], 1)["mean_mm"] is None


def test_summarise_breakdowns_and_reasons(tmp_path):
    results = [_result(0, 1.0, "lever", 0.45), _result(1, 3.0, "knob", 0.95), _result(2, None, "knob", 1.1)]
    rep = summarise(results, {"n": 3})
    v = rep["variants"]["refined-dbscan"]
    assert v["found_rate"] == pytest.approx(2 / 3)
    assert v["by_handle_type"]["knob"]["n"] == 2 and v["by_handle_type"]["knob"]["mean_mm"] == 3.0
    assert set(v["by_distance_m"]) == {"0.4-0.6", "0.8-1.0", "1.0-1.2"}
    assert v["not_found_reasons"] == {"no handle points": 1}
    assert v["timing_ms"]["total"]["median"] == 1.0
    assert "refined-dbscan" in markdown_report(rep)
    write_report(results, tmp_path, {"n": 3})
    assert json.loads((tmp_path / "report.json").read_text())["n_doors"] == 3
    assert (tmp_path / "error_histogram.png").stat().st_size > 1000
    assert len((tmp_path / "doors.jsonl").read_text().splitlines()) == 3


def test_summarise_rates_and_statistics_known_answers():
    """Ten hand-made doors: the in-box rate counts a found estimate outside the box and a miss as
    misses, ≤ 3 mm includes 3.0 exactly, p95 interpolates linearly between order statistics."""
    errors = [0.5, 1.0, 1.5, 2.0, 3.0, 3.5, 8.0, 20.0, None, None]  # 8 found
    in_box = [True, True, True, True, True, False, True, False, None, None]
    types = ["lever"] * 5 + ["knob"] * 5
    results = []
    for i, (e, b, t) in enumerate(zip(errors, in_box, types)):
        r = _result(i, e, t, 0.45 if i < 6 else 1.05)
        r.outcomes["refined-dbscan"]["in_box"] = b
        results.append(r)
    v = summarise(results)["variants"]["refined-dbscan"]
    found = [0.5, 1.0, 1.5, 2.0, 3.0, 3.5, 8.0, 20.0]
    assert v["n"] == 10 and v["n_found"] == 8 and v["found_rate"] == 0.8
    assert v["mean_mm"] == pytest.approx(sum(found) / 8) == pytest.approx(4.9375)
    assert v["median_mm"] == pytest.approx(2.5)  # between 2.0 and 3.0
    # p95 of 8 values: rank 0.95 * 7 = 6.65 -> 8.0 + 0.65 * (20.0 - 8.0)
    assert v["p95_mm"] == pytest.approx(15.8) and v["max_mm"] == 20.0
    assert v["within_3mm"] == pytest.approx(5 / 8)  # of the found: 0.5, 1, 1.5, 2 and 3.0 itself
    assert v["in_box_rate"] == pytest.approx(6 / 10)  # of all doors: not found is not in the box
    assert v["in_box_by_handle_type"] == pytest.approx({"lever": 5 / 5, "knob": 1 / 5})
    assert v["in_box_by_distance_m"] == pytest.approx({"0.4-0.6": 5 / 6, "1.0-1.2": 1 / 4})
    assert v["by_handle_type"]["knob"]["found_rate"] == pytest.approx(3 / 5)
    assert v["by_handle_type"]["knob"]["within_3mm"] == 0.0
    assert v["by_handle_type"]["lever"]["p95_mm"] == pytest.approx(2.0 + 0.8 * 1.0)  # rank 3.8 of 5
    assert [w["error_mm"] for w in v["worst"][:3]] == [20.0, 8.0, 3.5]
    # sweeps recorded before in_box was kept: no rate rather than a wrong one
    for r in results:
        del r.outcomes["refined-dbscan"]["in_box"]
    assert summarise(results)["variants"]["refined-dbscan"]["in_box_rate"] is None


def test_error_stats_of_a_single_door_and_of_none_found():
    one = error_stats([2.5], 1)
    assert one["mean_mm"] == one["median_mm"] == one["p95_mm"] == one["max_mm"] == 2.5 and one["within_3mm"] == 1.0
    none = error_stats([None, None], 2)
    assert none["found_rate"] == 0.0 and none["within_3mm"] is None and none["p95_mm"] is None
    assert error_stats([], 0)["found_rate"] == 0.0


def test_parse_variants_rejects_unknown_names():
    assert [v.name for v in parse_variants(["refined", "paper"], ["dbscan", "em"])] == \
        ["refined-dbscan", "refined-em", "paper-dbscan", "paper-em"]
    with pytest.raises(ValueError, match="methods"):
        parse_variants(["best"], ["dbscan"])
    with pytest.raises(ValueError, match="clusterers"):
        parse_variants(["paper"], ["hdbscan"])


def test_sweep_is_reproducible_and_independent_of_worker_count():
    sim = SimConfig(image_width=320, image_height=180, render_color="flat", raycast_threads=1)
    base = dict(n_doors=4, seed=5, variants=(Variant("refined"), Variant("paper")), sim=sim)
    one = run_sweep(EvalConfig(**base, workers=1))
    two = run_sweep(EvalConfig(**base, workers=2), chunksize=1)
    assert [r.seed for r in one] == [r.seed for r in two]
    for a, b in zip(one, two):
        assert a.handle_type == b.handle_type
        for name in a.outcomes:
            assert a.outcomes[name]["found"] == b.outcomes[name]["found"]
            assert a.outcomes[name]["error_mm"] == b.outcomes[name]["error_mm"]


def test_learned_detector_sweep_reports_whose_box_was_used():
    from pipeline.eval.sweep import load_detector

    assert load_detector("prior") is None
    assert hasattr(load_detector("learned"), "detect")  # shipped weights load
    with pytest.raises(ValueError, match="detector"):
        EvalConfig(n_doors=1, detector="yolo")
    sim = SimConfig(image_width=640, image_height=360, render_color="full", raycast_threads=1)
    results = run_sweep(EvalConfig(n_doors=3, seed=2, variants=(Variant("refined"),), sim=sim,
                                   detector="learned", workers=1))
    report = summarise(results)
    sources = report["variants"]["refined-dbscan"]["box_source"]
    assert sum(sources.values()) == 3 and set(sources) <= {"torch", "prior"}
    assert "Box source" in markdown_report(report)


def test_normal_stats_known_answers():
    """The normal's error summary: mean, p95, the share within 3° (3.0 itself included), the
    calibration RMS error / RMS sigma_n over the doors that report a sigma, the sources counted."""
    errors = [0.5, 1.0, 2.0, 3.0, 4.0, None]
    sigmas = [1.0, 1.0, 2.0, 3.0, None, None]
    results = []
    for i, (e, s) in enumerate(zip(errors, sigmas)):
        r = _result(i, None if e is None else 1.0)
        r.outcomes["refined-dbscan"].update(normal_error_deg=e, sigma_n_deg=s,
                                            normal_source=None if e is None else ("leaf" if i < 4 else "local"))
        results.append(r)
    rep = summarise(results)
    ne = rep["variants"]["refined-dbscan"]["normal_error_deg"]
    assert ne["n"] == 5 and ne["mean"] == pytest.approx(2.1) and ne["median"] == 2.0 and ne["max"] == 4.0
    assert ne["p95"] == pytest.approx(3.0 + 0.8 * 1.0)  # rank 0.95 * 4 = 3.8
    assert ne["within_3deg"] == pytest.approx(4 / 5)
    rms_e = (sum(x * x for x in [0.5, 1.0, 2.0, 3.0]) / 4) ** 0.5
    rms_s = (sum(x * x for x in [1.0, 1.0, 2.0, 3.0]) / 4) ** 0.5
    assert ne["sigma_calibration"] == pytest.approx(rms_e / rms_s)
    assert ne["sources"] == {"leaf": 4, "local": 1}
    md = markdown_report(rep)
    assert "normal ≤3°" in md and "80.0 %" in md and "RMS error / RMS σ_n" in md
    # none found: no normal summary, and the page still renders
    for r in results:
        r.outcomes["refined-dbscan"]["normal_error_deg"] = None
    assert summarise(results)["variants"]["refined-dbscan"]["normal_error_deg"] is None
    assert "| refined-dbscan | 0 |" in markdown_report(summarise(results))


def test_a_tiny_sweep_reports_the_normal_error_with_its_sigma_and_source():
    """Two realistic-sensor doors with the map: each outcome holds the angle between the estimated
    z axis and the true door normal (small on simulated flat leaves), its own sigma and source, and
    the report summarises exactly those."""
    import numpy as np

    sim = SimConfig(image_width=640, image_height=360, render_color="flat", raycast_threads=1,
                    sensor="d435i-realistic")
    results = run_sweep(EvalConfig(n_doors=2, seed=11, variants=(Variant("refined"),), sim=sim, workers=1))
    outs = [r.outcomes["refined-dbscan"] for r in results]
    for o in outs:
        assert o["found"], o["reason"]
        assert 0.0 <= o["normal_error_deg"] < 0.5
        assert o["sigma_n_deg"] > 0.0 and o["normal_source"] == "leaf"
    ne = summarise(results)["variants"]["refined-dbscan"]["normal_error_deg"]
    e = np.array([o["normal_error_deg"] for o in outs])
    s = np.array([o["sigma_n_deg"] for o in outs])
    assert ne["mean"] == pytest.approx(e.mean()) and ne["within_3deg"] == 1.0
    assert ne["sigma_calibration"] == pytest.approx(np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(s**2)))


def test_the_outcome_normal_error_is_the_angle_to_the_true_normal():
    import numpy as np

    from pipeline.eval.sweep import evaluate_sample
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle
    from pipeline.sim.sample import simulate

    sample = simulate(4, SimConfig(image_width=640, image_height=360, render_color="flat", sensor="d435i-realistic"))
    out = evaluate_sample(sample, (Variant("refined"),), None, seed=7)["refined-dbscan"]
    est = detect_handle(sample.capture, sample.prior, None, DetectConfig(seed=7))
    angle = np.degrees(np.arccos(np.clip(est.X_WH[:3, 2] @ sample.truth.n_W, -1, 1)))
    assert out["normal_error_deg"] == pytest.approx(angle, abs=1e-9)
    assert out["sigma_n_deg"] == pytest.approx(np.degrees(est.sigma_n_rad))
    assert out["normal_source"] == est.normal_source == "leaf"
