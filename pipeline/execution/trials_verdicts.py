"""The verdicts of a trials report (issue 27): passed through beside opened, the outcome a user
sees, the locked doors and the robot's "locked" reports, the targets on the doors that are not
locked, success per EN 1154 closer size, a failure-cause table per mechanical effect, and the hand
force against its limit. Lines written before these fields existed (no ``opened``) count as
opened = success, passed unknown.
"""

from __future__ import annotations

import numpy as np

from pipeline.execution.executor_config import ExecutorConfig
from pipeline.execution.passage import OUTCOMES, classify_outcome, is_locked_report
from pipeline.execution.trial import TrialResult
from pipeline.execution.trials_stats import cause_group, cause_table, wilson_interval

__all__ = ["TARGETS", "EFFECTS", "CLOSER_SIZES", "opened_of", "passed_of", "outcome_of", "reported_locked_of",
           "latch_bound", "effects_of", "verdict_summary", "verdict_markdown"]

# issue 27's targets, on the doors that are not locked (docs/trials.md)
TARGETS = {"passed_rate": 0.90, "passed_wilson_lo": 0.85, "opened_rate": 0.97, "locked_reported_rate": 1.0,
           "locked_counted": 0, "median_peak_force_n": 45.0, "over_force_limit_unstopped": 0}
CLOSER_SIZES = tuple(range(7))  # EN 1154 sizes 1-6, 0: no such closer
EFFECTS = tuple(f"closer size {k}" for k in CLOSER_SIZES) + ("locked", "latch bound", "seal", "rub")
_FORCE_STOP = "hand force over the limit"


def opened_of(r: TrialResult) -> bool:
    """The paper's "opened" (older lines: their success, which was it)."""
    return bool(r.success) if r.opened is None else bool(r.opened)


def passed_of(r: TrialResult) -> bool | None:
    """Whether the robot passed through (None: no pass asked for, or a line older than the verdict)."""
    return None if r.passed is None else bool(r.passed)


def reported_locked_of(r: TrialResult) -> bool:
    """The robot's own "locked" verdict (older lines: from their cause)."""
    return bool(r.reported_locked) or is_locked_report(r.cause)


def outcome_of(r: TrialResult) -> str:
    """One of :data:`pipeline.execution.passage.OUTCOMES` (older lines: from success, cause, after_open)."""
    if r.outcome:
        return r.outcome
    return classify_outcome(opened_of(r), passed_of(r), r.cause if reported_locked_of(r) else "", r.after_open)


def latch_bound(r: TrialResult) -> bool:
    """A door that is not locked whose failure is its latch: the bolt did not release, or the robot
    called it locked."""
    if r.locked or r.success:
        return False
    return reported_locked_of(r) or cause_group(r.cause).startswith("the latch did not release")


def effects_of(r: TrialResult) -> list[str]:
    """The mechanical effects of :data:`EFFECTS` this trial's door has (standard profile)."""
    d = r.dynamics or {}
    out = [f"closer size {int(d.get('closer_size', 0) or 0)}"]
    if r.locked:
        out.append("locked")
    if latch_bound(r):
        out.append("latch bound")
    if (d.get("seal_moment_nm") or 0.0) > 0.0:
        out.append("seal")
    if (d.get("rub_moment_nm") or 0.0) > 0.0:
        out.append("rub")
    return out


def _rate(flags) -> dict:
    flags = [bool(f) for f in flags]
    k, n = sum(flags), len(flags)
    lo, hi = wilson_interval(k, n)
    return {"n": n, "successes": int(k), "success_rate": k / n if n else None, "wilson95": [lo, hi]}


def _passed_rate(results: list[TrialResult]) -> dict | None:
    """The pass rate over the trials that asked for a pass (None: none did: unknown)."""
    asked = [passed_of(r) for r in results if passed_of(r) is not None]
    return _rate(asked) if asked else None


def _over_limit_unstopped(r: TrialResult, limit_n: float) -> bool:
    """The hand force went over the limit and no force stop recorded it (the stop acts on a 50 ms
    mean, so a peak over the limit can pass unstopped)."""
    peak = max(r.peak_force_n, r.peak_force_after_open_n)
    recorded = r.cause.startswith(_FORCE_STOP) or r.after_open.startswith(_FORCE_STOP)
    return peak > limit_n and not recorded


def verdict_summary(results: list[TrialResult], standard: bool,
                    force_limit_n: float = ExecutorConfig().hand_force_limit_n) -> dict:
    """The variant's verdict fields (docs/trials.md): ``opened``, ``passed``, ``outcomes``,
    ``force``, ``targets`` and, on the standard mechanics (``standard``), ``locked``,
    ``by_en1154_size`` and ``by_effect``."""
    s: dict = {"opened": _rate(opened_of(r) for r in results), "passed": _passed_rate(results),
               "outcomes": {o: sum(outcome_of(r) == o for r in results) for o in OUTCOMES}}
    unstopped = [r.index for r in results if _over_limit_unstopped(r, force_limit_n)]
    peaks = [r.peak_force_n for r in results if r.stopped_phase not in ("plan", "exception")]
    s["force"] = {"limit_n": float(force_limit_n), "median_peak_n": float(np.median(peaks)) if peaks else None,
                  "over_limit_unstopped": len(unstopped), "over_limit_unstopped_doors": unstopped[:20]}
    locked = [r for r in results if r.locked]
    free = [r for r in results if not r.locked]
    reported = sum(reported_locked_of(r) for r in locked)
    counted = [r.index for r in locked if opened_of(r) or passed_of(r)]
    lock_rate = _rate(reported_locked_of(r) for r in locked)
    s["locked"] = {"locked_doors": len(locked), "reported_locked": int(reported),
                   "reported_rate": lock_rate["success_rate"], "wilson95": lock_rate["wilson95"],
                   "reported_on_unlocked": sum(reported_locked_of(r) for r in free),
                   "counted_opened_or_passed": len(counted), "counted_doors": counted[:20]}
    passed, opened = _passed_rate(free), _rate(opened_of(r) for r in free)
    median = s["force"]["median_peak_n"]
    met = {"opened": opened["n"] > 0 and opened["success_rate"] >= TARGETS["opened_rate"],
           "locked_reported": not locked or s["locked"]["reported_rate"] >= TARGETS["locked_reported_rate"],
           "locked_counted": len(counted) == TARGETS["locked_counted"],
           "median_peak_force": median is not None and median <= TARGETS["median_peak_force_n"],
           "over_force_limit": len(unstopped) == TARGETS["over_force_limit_unstopped"]}
    met["passed"] = None if passed is None else bool(passed["success_rate"] >= TARGETS["passed_rate"]
                                                     and passed["wilson95"][0] >= TARGETS["passed_wilson_lo"])
    s["targets"] = {"doors_not_locked": len(free), "passed": passed, "opened": opened, "target": dict(TARGETS),
                    "met": met}
    if not standard:
        return s
    sizes = {}
    for k in CLOSER_SIZES:
        members = [r for r in free if int((r.dynamics or {}).get("closer_size", 0) or 0) == k]
        sizes[str(k)] = {"success": _rate(r.success for r in members), "opened": _rate(opened_of(r) for r in members),
                         "passed": _passed_rate(members)}
    s["by_en1154_size"] = sizes
    rows = []
    for effect in EFFECTS:
        members = [r for r in results if effect in effects_of(r)]
        if not members:
            continue
        failures = [(r.cause, r.index) for r in members if not r.success]
        rows.append({"effect": effect, "n": len(members), "passed": _passed_rate(members),
                     "opened": _rate(opened_of(r) for r in members),
                     "top_causes": cause_table(failures, len(members))[:3]})
    s["by_effect"] = rows
    return s


def _pct(x: float | None, digits: int = 0) -> str:
    return "—" if x is None else f"{100 * x:.{digits}f} %"


def _cell(g: dict | None) -> str:
    if g is None:
        return "unknown"
    if not g["n"]:
        return "—"
    lo, hi = g["wilson95"]
    return f"{g['successes']}/{g['n']} ({_pct(g['success_rate'])}, {100 * lo:.0f}–{100 * hi:.0f})"


def _met(flag: bool | None) -> str:
    return "" if flag is None else (" ✓" if flag else " ✗")


def verdict_markdown(variants: dict) -> list[str]:
    """The report's Markdown sections of :func:`verdict_summary`'s fields (variants by name)."""
    lines = ["", "## Passed through, opened, outcomes", "",
             "Passed: the whole footprint ended beyond the doorway with no stop in any phase (unknown where "
             "no pass was asked for, or on lines older than the verdict). Opened: the leaf reached its "
             "passable angle with no stop before letting go (the paper's measure). Successes/n, rate, Wilson 95 %.",
             "", "| variant | passed | opened | " + " | ".join(f"outcome {o}" for o in OUTCOMES) + " |", "|---|---|---|" + "---|" * len(OUTCOMES)]
    for name, s in variants.items():
        lines.append(f"| {name} | {_cell(s['passed'])} | {_cell(s['opened'])} | "
                     + " | ".join(str(s["outcomes"][o]) for o in OUTCOMES) + " |")
    t0 = next(iter(variants.values()))["targets"]["target"]
    lines += ["", "## Targets, on the doors that are not locked", "",
              f"Passed ≥ {_pct(t0['passed_rate'])} with the Wilson lower bound ≥ {_pct(t0['passed_wilson_lo'])}, "
              f"opened ≥ {_pct(t0['opened_rate'])}; locked doors reported locked in {_pct(t0['locked_reported_rate'])} "
              f"and never counted as opened or passed; median peak hand force ≤ {t0['median_peak_force_n']:.0f} N "
              "and none over the force limit outside a recorded force stop (✓ met, ✗ not).", "",
              "| variant | doors not locked | passed | opened | locked reported | locked counted opened/passed | "
              "median peak force [N] | over the limit, unstopped |", "|---|---|---|---|---|---|---|---|"]
    for name, s in variants.items():
        t, lk, f, met = s["targets"], s["locked"], s["force"], s["targets"]["met"]
        median = "—" if f["median_peak_n"] is None else f"{f['median_peak_n']:.0f}"
        lines.append(f"| {name} | {t['doors_not_locked']} | {_cell(t['passed'])}{_met(met['passed'])} | "
                     f"{_cell(t['opened'])}{_met(met['opened'])} | {lk['reported_locked']}/{lk['locked_doors']}"
                     f"{_met(met['locked_reported'])} | {lk['counted_opened_or_passed']}{_met(met['locked_counted'])} | "
                     f"{median}{_met(met['median_peak_force'])} | {f['over_limit_unstopped']}"
                     f"{_met(met['over_force_limit'])} |")
    if any(s["locked"]["locked_doors"] or s["locked"]["reported_on_unlocked"] for s in variants.values()):
        lines += ["", "## Locked doors", "",
                  "The robot's own verdict: after its bounded try it stops with a cause that starts with "
                  "\"locked\". Target: every locked door reported, none counted as opened or passed.", "",
                  "| variant | locked doors | reported locked | rate (Wilson 95 %) | \"locked\" on unlocked doors | "
                  "locked counted opened/passed |", "|---|---|---|---|---|---|"]
        for name, s in variants.items():
            lk = s["locked"]
            rate = "—" if not lk["locked_doors"] else (f"{_pct(lk['reported_rate'])} "
                                                       f"({100 * lk['wilson95'][0]:.0f}–{100 * lk['wilson95'][1]:.0f})")
            lines.append(f"| {name} | {lk['locked_doors']} | {lk['reported_locked']} | {rate} | "
                         f"{lk['reported_on_unlocked']} | {lk['counted_opened_or_passed']} |")
    standard = {n: s for n, s in variants.items() if "by_en1154_size" in s}
    if standard:
        lines += ["", "## Success by EN 1154 closer size (doors not locked; 0: no such closer)", "",
                  "| variant | " + " | ".join(f"size {k}" for k in CLOSER_SIZES) + " |", "|---|" + "---|" * len(CLOSER_SIZES)]
        for name, s in standard.items():
            lines.append(f"| {name} | " + " | ".join(_cell(s["by_en1154_size"][str(k)]["success"])
                                                  for k in CLOSER_SIZES) + " |")
        lines += ["", "## Failure causes by mechanical effect", "",
                  "A door counts under every effect it has (latch bound: a door not locked whose failure is the "
                  "latch not releasing or a \"locked\" report). Top causes among its failures.", "",
                  "| variant | effect | n | passed | opened | top causes |", "|---|---|---|---|---|---|"]
        for name, s in standard.items():
            for row in s["by_effect"]:
                causes = "; ".join(f"{c['cause'] or '(none given)'} ×{c['count']}" for c in row["top_causes"]) or "—"
                lines.append(f"| {name} | {row['effect']} | {row['n']} | {_cell(row['passed'])} | "
                             f"{_cell(row['opened'])} | {causes} |")
    return lines
