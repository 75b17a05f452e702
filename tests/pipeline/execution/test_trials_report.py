"""The trials report's statistics on hand-made results: Wilson intervals and McNemar's test against
published values, cause grouping on the executor's own texts, and every table of the report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.execution.record import RecordBuilder
from pipeline.execution.trial import TrialResult
from pipeline.execution.trials import TrialEntry
from pipeline.execution.trials_plots import phase_spans, plot_record
from pipeline.execution.trials_report import (cause_group, markdown_trials_report, mcnemar_exact_p, summarise_trials,
                                              wilson_interval, write_trials_report)


def _entry(index: int, variant: str, success: bool, cause: str = "", after_open: str = "", htype: str = "lever",
           push: bool = False, prior_error_mm: float = 20.0, time_to_open_s: float | None = None,
           plan_duration_s: float = 10.0, peak_force_n: float = 30.0, estimate_error_mm: float | None = None,
           stopped_phase: str = "", cpu_time_s: float = 4.0) -> TrialEntry:
    mode, _, rest = variant.partition("/")
    result = TrialResult(
        index=index, seed=1000 + index, mode=mode.split("@")[0], compliance="stiff" not in rest, label=f"ccw/+y/{htype}",
        handle_type=htype, push=push, success=success, cause=cause, after_open=after_open,
        stopped_phase=stopped_phase, time_to_open_s=(time_to_open_s if time_to_open_s is not None else 11.0) if success else None,
        plan_duration_s=plan_duration_s, peak_force_n=peak_force_n, peak_force_after_open_n=0.0,
        peak_force_phase="swing", max_leaf_angle_deg=85.0 if success else 10.0, success_angle_deg=80.0,
        sim_time_s=14.0, wall_time_s=7.0, retries=[], replans=1 if estimate_error_mm is not None else 0,
        prior_error_mm=prior_error_mm, estimate_error_mm=estimate_error_mm,
        estimate_found=(estimate_error_mm is not None) if mode == "perception" else None, dynamics={}, errors={},
        cpu_time_s=cpu_time_s)
    return TrialEntry(variant=variant, prior_scale=1.0, result=result)


def test_wilson_interval_matches_published_values():
    # Newcombe (1998), Stat. Med. 17:857, table I, method 3 (score interval without correction)
    for (k, n), (lo, hi) in {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605), (0, 20): (0.0, 0.1611),
                             (1, 29): (0.0061, 0.1718)}.items():
        assert wilson_interval(k, n) == pytest.approx((lo, hi), abs=5e-5)
    assert wilson_interval(20, 20) == pytest.approx((1 - 0.1611, 1.0), abs=5e-5)  # symmetric to 0/20
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)


def test_mcnemar_exact_p_is_the_two_sided_binomial_test():
    assert mcnemar_exact_p(1, 9) == pytest.approx(2 * 11 / 1024)
    assert mcnemar_exact_p(9, 1) == mcnemar_exact_p(1, 9)
    assert mcnemar_exact_p(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_exact_p(3, 3) == 1.0 and mcnemar_exact_p(0, 0) == 1.0
    with pytest.raises(ValueError):
        mcnemar_exact_p(-1, 2)


@pytest.mark.parametrize("cause, group", [
    ("hand force over the limit (93 N > 80 N)", "hand force over the limit"),
    ("hand force over the limit (113 N > 80 N)", "hand force over the limit"),
    ("robot touched the wall (link3)", "robot touched the wall"),
    ("collision with the door (link5 on the leaf)", "collision with the door"),
    ("stalled: the robot could not move on for 2.0 s (hand force 41 N)", "stalled: the robot could not move on"),
    ("stalled: the leaf does not follow (behind the plan by 17°)", "stalled: the leaf does not follow"),
    ("the leaf reached only 45°", "the leaf reached only"),
    ("no plan: grasp: the hand cannot follow the handle at waypoint 3/40", "no plan: grasp: the hand cannot follow the handle at waypoint"),
    ("torque limit joint3 12.5 N·m", "torque limit joint3"),
    ("exception: ValueError: door 7 broke", "exception: ValueError"),
    ("the handle slipped out of the grip", "the handle slipped out of the grip"),
])
def test_cause_group_strips_numbers_and_details(cause, group):
    assert cause_group(cause) == group


def test_report_on_synthetic_results(tmp_path):
    entries = []
    for i in range(10):  # perception opens 9 of 10 doors, prior 4; door 9 fails in both
        p_ok, q_ok = i < 9, i < 4
        entries.append(_entry(i, "perception", p_ok, "" if p_ok else "hand force over the limit (90 N > 80 N)",
                              after_open="robot touched the wall (link2)" if i == 0 else "",
                              htype="knob" if i % 2 else "lever", push=i < 5, prior_error_mm=5.0 + 5 * i,
                              time_to_open_s=10.0 + i, estimate_error_mm=0.5 + 0.1 * i, peak_force_n=20.0 + i))
        entries.append(_entry(i, "prior", q_ok, "" if q_ok else f"hand force over the limit ({100 + i} N > 80 N)"
                              if i % 2 else "the handle slipped out of the grip",
                              htype="knob" if i % 2 else "lever", push=i < 5, prior_error_mm=5.0 + 5 * i))
    rep = summarise_trials(entries, {"n": 10}, ["perception", "prior"])
    p, q = rep["variants"]["perception"], rep["variants"]["prior"]
    assert (p["successes"], p["n"], q["successes"]) == (9, 10, 4)
    assert p["wilson95"] == pytest.approx(list(wilson_interval(9, 10)))
    assert p["by_handle_type"]["knob"]["successes"] == 4 and p["by_handle_type"]["lever"]["n"] == 5
    assert p["by_direction"]["push"]["successes"] == 5 and p["by_direction"]["pull"]["n"] == 5
    assert {c["cause"]: c["count"] for c in q["failure_causes"]} == {"hand force over the limit": 3,
                                                                     "the handle slipped out of the grip": 3}
    assert p["after_open"]["count"] == 1 and p["after_open"]["among_successes"] == 1
    assert p["after_open"]["causes"][0]["cause"] == "robot touched the wall"
    assert p["time_to_open_s"]["median"] == pytest.approx(14.0)  # 10..18 s over the 9 successes
    assert p["time_to_open_over_plan"]["median"] == pytest.approx(1.4)
    assert p["time_to_open_over_plan"]["within_1p3"] == pytest.approx(4 / 9)
    assert p["peak_force_n"]["median"] == pytest.approx(24.5)
    assert p["real_time_factor"]["median"] == pytest.approx(2.0)
    assert p["real_time_factor_cpu"]["median"] == pytest.approx(14.0 / 4.0)
    assert p["cpu_s_total"] == pytest.approx(40.0) and rep["cpu_s_total"] == pytest.approx(80.0)
    assert p["estimate"]["found"] == 10 and p["estimate"]["error_mm"]["max"] == pytest.approx(1.4)
    assert "estimate" not in q
    # prior-error bins: 5, 10, ..., 50 mm
    assert p["by_prior_error_mm"]["0-10"]["n"] == 1 and p["by_prior_error_mm"]["40-60"]["n"] == 3
    assert sum(b["n"] for b in q["by_prior_error_mm"].values()) == 10
    pair = next(x for x in rep["paired"] if (x["a"], x["b"]) == ("perception", "prior"))
    assert (pair["both"], pair["only_a"], pair["only_b"], pair["neither"]) == (4, 5, 0, 1)
    assert pair["mcnemar_p"] == pytest.approx(mcnemar_exact_p(5, 0))
    md = markdown_trials_report(rep)
    for text in ("| perception | 9/10 (90.0 %)", "hand force over the limit", "McNemar", "robot touched the wall",
                 "knob", "push"):
        assert text in md
    write_trials_report(entries, tmp_path, {"n": 10}, ["perception", "prior"], sample_variant="perception")
    written = json.loads((tmp_path / "report.json").read_text())
    assert written["variants"]["prior"]["successes"] == 4
    assert written["sample_trial"] == {"variant": "perception", "index": 0, "success": True, "cause": "", "plots": []}
    assert (tmp_path / "success_vs_prior_error.png").stat().st_size > 5000
    with pytest.raises(ValueError, match="no trials"):
        summarise_trials([])


def test_stiff_and_oracle_variants_are_paired_with_their_counterparts():
    entries = [_entry(i, v, ok) for i in range(3) for v, ok in (("perception", True), ("perception/stiff", i == 0),
                                                                ("oracle", True))]
    pairs = {(x["a"], x["b"]): x for x in summarise_trials(entries)["paired"]}
    assert set(pairs) == {("perception", "perception/stiff"), ("oracle", "perception")}
    assert pairs[("perception", "perception/stiff")]["only_a"] == 2


def _record(phases: list[tuple[str, int]]):
    b = RecordBuilder()
    k = 0
    for phase, count in phases:
        for _ in range(count):
            t = 0.02 * k
            b.add(phase, t_s=t, base_xytheta=np.zeros(3), base_estimate_xytheta=np.zeros(3), q=np.zeros(7),
                  q_command=np.zeros(7), leaf_angle_rad=min(1.5, 0.05 * k), handle_position=0.0,
                  force_W=np.array([3.0, 4.0, 0.0]) * (k % 5), torque_W=np.zeros(3), gripper_width_m=0.02,
                  plan_time_s=t, latched=0.0)
            k += 1
    return b.build(meta={"result": {"success": True, "success_angle_deg": 80.0, "index": 0}})


def test_phase_spans_and_record_plots(tmp_path):
    rec = _record([("approach", 3), ("grasp", 2), ("swing", 4)])
    spans = phase_spans(rec.t_s, rec.phase)
    assert [s[0] for s in spans] == ["approach", "grasp", "swing"]
    assert [s[1:] for s in spans] == [pytest.approx((0.0, 0.06)), pytest.approx((0.06, 0.10)), pytest.approx((0.10, 0.16))]
    paths = plot_record(rec, tmp_path, prefix="x_")
    assert [p.name for p in paths] == ["x_force.png", "x_leaf_angle.png"]
    assert all(p.stat().st_size > 5000 for p in paths)
    with pytest.raises(ValueError, match="no samples"):
        plot_record(RecordBuilder().build(), tmp_path)


def test_standard_mechanics_reports_success_by_closer_size_and_the_force_to_open():
    from dataclasses import replace as _replace

    def standard(index, success, size, locked=False, force=40.0):
        e = _entry(index, "prior", success, cause="" if success else "still latched")
        r = _replace(e.result, mechanics="standard", locked=locked, force_to_open_n=None if locked else force,
                     dynamics={"closer_size": float(size)})
        return TrialEntry(variant="prior", prior_scale=1.0, result=r)

    entries = [standard(0, True, 3), standard(1, False, 3, force=60.0), standard(2, True, 0, force=5.0),
               standard(3, False, 4, locked=True)]
    s = summarise_trials(entries)["variants"]["prior"]
    assert {k: (g["successes"], g["n"]) for k, g in s["by_closer_size"].items()} == {
        "size 3": (1, 2), "no closer": (1, 1), "locked": (0, 1)}
    assert s["locked"]["locked_doors"] == 1 and s["force_to_open_n"]["n"] == 3 and s["force_to_open_n"]["median"] == 40.0
    assert "door mechanics" in markdown_trials_report(summarise_trials(entries))
    gentle = summarise_trials([_entry(0, "prior", True)])["variants"]["prior"]
    assert "by_closer_size" not in gentle, "a gentle report stays as it was"


def _verdict(index: int, *, opened: bool, passed: bool | None, outcome: str, cause: str = "", after_open: str = "",
             locked: bool = False, reported_locked: bool = False, size: int = 0, seal: float = 0.0, rub: float = 0.0,
             peak: float = 40.0, variant: str = "perception") -> TrialEntry:
    """A standard-mechanics line with the pass verdict beside the opening (as trial.py writes them)."""
    from dataclasses import replace as _replace

    success = opened if passed is None else passed
    e = _entry(index, variant, success, cause=cause, after_open=after_open, peak_force_n=peak)
    r = _replace(e.result, mechanics="standard", locked=locked, pass_through=passed is not None, opened=opened,
                 passed=passed, reported_locked=reported_locked, outcome=outcome,
                 dynamics={"closer_size": float(size), "seal_moment_nm": seal, "rub_moment_nm": rub})
    return TrialEntry(variant=variant, prior_scale=1.0, result=r)


LOCKED_CAUSE = "locked: the handle turned twice and the leaf did not give (peak 52 N)"


def _verdict_entries() -> list[TrialEntry]:
    return [
        _verdict(0, opened=True, passed=True, outcome="passed", size=3, seal=2.0),
        _verdict(1, opened=True, passed=True, outcome="passed", size=3),
        _verdict(2, opened=True, passed=False, outcome="opened_stopped", size=4, after_open="robot touched the wall (link2)",
                 cause="robot touched the wall (link2)", peak=85.0),  # over the limit, no force stop: counted
        _verdict(3, opened=False, passed=False, outcome="not_opened", size=5, rub=3.0,
                 cause="hand force over the limit (91 N mean over 50 ms > 80 N)", peak=120.0),  # recorded: not counted
        _verdict(4, opened=False, passed=False, outcome="locked", size=2, cause=LOCKED_CAUSE,
                 reported_locked=True),  # a "locked" report on a door that is not locked: latch bound
        _verdict(5, opened=False, passed=False, outcome="not_opened", size=2,
                 cause="the latch did not release: the leaf did not open"),  # latch bound too
        _verdict(6, opened=False, passed=False, outcome="locked", locked=True, reported_locked=True, cause=LOCKED_CAUSE),
        _verdict(7, opened=True, passed=False, outcome="opened_stopped", locked=True, cause="stalled: the leaf does not follow"),
    ]


def test_report_puts_passed_beside_opened_with_the_outcomes_and_the_locked_doors():
    s = summarise_trials(_verdict_entries())["variants"]["perception"]
    assert (s["passed"]["successes"], s["passed"]["n"]) == (2, 8) and s["successes"] == 2, "success = passed"
    assert (s["opened"]["successes"], s["opened"]["n"]) == (4, 8)
    assert s["opened"]["wilson95"] == pytest.approx(list(wilson_interval(4, 8)))
    assert s["outcomes"] == {"passed": 2, "opened": 0, "opened_stopped": 2, "not_opened": 2, "locked": 2}
    lk = s["locked"]
    assert (lk["locked_doors"], lk["reported_locked"], lk["reported_rate"]) == (2, 1, 0.5)
    assert lk["reported_on_unlocked"] == 1
    assert lk["counted_opened_or_passed"] == 1 and lk["counted_doors"] == [7], "a locked door counted opened"
    t = s["targets"]
    assert t["doors_not_locked"] == 6 and (t["passed"]["successes"], t["passed"]["n"]) == (2, 6)
    assert (t["opened"]["successes"], t["opened"]["n"]) == (3, 6)
    assert t["met"] == {"passed": False, "opened": False, "locked_reported": False, "locked_counted": False,
                        "median_peak_force": True, "over_force_limit": False}
    assert s["force"]["over_limit_unstopped"] == 1 and s["force"]["over_limit_unstopped_doors"] == [2]
    assert s["force"]["median_peak_n"] == 40.0


def test_report_counts_success_per_closer_size_and_causes_per_mechanical_effect():
    s = summarise_trials(_verdict_entries())["variants"]["perception"]
    sizes = s["by_en1154_size"]
    assert sorted(sizes) == [str(k) for k in range(7)]
    assert {k: (g["success"]["successes"], g["success"]["n"]) for k, g in sizes.items() if g["success"]["n"]} == {
        "2": (0, 2), "3": (2, 2), "4": (0, 1), "5": (0, 1)}, "locked doors (sizes 0 here) are left out"
    assert sizes["4"]["opened"]["successes"] == 1 and sizes["6"]["success"]["success_rate"] is None
    rows = {r["effect"]: r for r in s["by_effect"]}
    assert list(rows) == ["closer size 0", "closer size 2", "closer size 3", "closer size 4", "closer size 5",
                          "locked", "latch bound", "seal", "rub"]
    assert rows["latch bound"]["n"] == 2 and {c["cause"] for c in rows["latch bound"]["top_causes"]} == {
        "locked: the handle turned twice and the leaf did not give", "the latch did not release: the leaf did not open"}
    assert rows["locked"]["n"] == 2 and rows["locked"]["opened"]["successes"] == 1
    assert rows["seal"]["n"] == 1 and rows["seal"]["passed"]["successes"] == 1
    assert rows["rub"]["top_causes"][0]["cause"] == "hand force over the limit"
    md = markdown_trials_report(summarise_trials(_verdict_entries()))
    for heading in ("## Passed through, opened, outcomes", "## Targets, on the doors that are not locked",
                    "## Locked doors", "## Success by EN 1154 closer size", "## Failure causes by mechanical effect"):
        assert heading in md
    assert "| perception | latch bound | 2 | 0/2" in md


def test_lines_written_before_the_pass_verdict_still_report(tmp_path):
    old = _entry(0, "prior", True, after_open="robot touched the wall (link2)").to_json()
    for k in ("pass_through", "opened", "passed", "reported_locked", "outcome", "mechanics", "locked",
              "force_to_open_n", "handle_release_force_n"):
        old.pop(k)
    failed = _entry(1, "prior", False, cause="the latch did not release: still latched").to_json()
    for k in ("opened", "passed", "outcome", "reported_locked", "pass_through"):
        failed.pop(k)
    entries = [TrialEntry.from_json(old), TrialEntry.from_json(failed)]
    s = summarise_trials(entries)["variants"]["prior"]
    assert (s["opened"]["successes"], s["opened"]["n"]) == (1, 2), "opened = success"
    assert s["passed"] is None, "passed unknown"
    assert s["outcomes"]["opened_stopped"] == 1 and s["outcomes"]["not_opened"] == 1
    assert s["locked"]["locked_doors"] == 0 and "by_en1154_size" not in s
    assert "| prior | unknown | 1/2" in markdown_trials_report(summarise_trials(entries))


def test_nomap_reports_the_door_it_built_and_pairs_with_perception():
    from dataclasses import replace

    entries = []
    for i in range(4):
        entries.append(_entry(i, "perception", success=i < 3, estimate_error_mm=2.0))
        seen = {"made": True, "width_error_mm": [3.0, -25.0, 1.0, 5.0][i], "hinge_right": i != 1,
                "handle_type": "lever", "handle_type_right": i != 2, "push_guessed": True, "swing_guess_right": i < 2}
        e = _entry(i, "nomap", success=i < 2, estimate_error_mm=6.0, prior_error_mm=None)
        entries.append(replace(e, result=replace(e.result, door_seen=seen if i < 3 else {"made": False, "reason": "x"},
                                                 map_error="no map entry", estimate_found=True)))
    report = summarise_trials(entries)
    d = report["variants"]["nomap"]["door_seen"]
    assert (d["surveyed"], d["made"], d["hinge_right"], d["handle_type_right"], d["swing_guess_right"]) == (4, 3, 2, 2, 2)
    assert d["within_2cm"] == 2 and d["width_error_mm"]["median"] == pytest.approx(3.0)
    assert report["variants"]["nomap"]["estimate"]["found"] == 4
    pair = next(p for p in report["paired"] if p["a"] == "nomap")
    assert pair["b"] == "perception" and (pair["both"], pair["only_a"], pair["only_b"]) == (2, 0, 1)
    text = markdown_trials_report(report)
    assert "## The door as the no-map survey built it" in text
    assert "| nomap | 4 | 3 | 2 | 2 | 2 |" in text
