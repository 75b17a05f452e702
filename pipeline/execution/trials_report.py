"""The report of a ``doorkit trials`` sweep: per variant the success rate with a Wilson 95 %
interval, passed through beside opened and the verdicts of :mod:`pipeline.execution.trials_verdicts`
(outcomes, locked doors, targets, closer sizes, mechanical effects, hand force), breakdowns
(handle type, push/pull, prior error), failure causes grouped by their text, what happened after
the door was open, time to open against the plan, hand force, real-time factor and CPU, the
perception estimate's error, and paired comparisons (McNemar's exact test) on the doors both
variants ran. JSON, Markdown and PNG (:mod:`pipeline.execution.trials_plots`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline.execution.map_errors import NO_MAP_ENTRY
from pipeline.execution.trial import SEEING_MODES
from pipeline.execution.trials import TrialEntry
from pipeline.execution.trials_stats import Z_95, cause_group, cause_table, mcnemar_exact_p, wilson_interval
from pipeline.execution.trials_verdicts import verdict_markdown, verdict_summary

__all__ = ["wilson_interval", "mcnemar_exact_p", "cause_group", "summarise_trials", "markdown_trials_report",
           "write_trials_report", "PRIOR_ERROR_BINS_MM", "Z_95"]

# bins of the prior's grasp-point error [mm]: at scale 1 the map is off by up to ~65 mm (docs/evaluation.md)
PRIOR_ERROR_BINS_MM = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, 90.0, 150.0, math.inf)
# stops that are not a run of the executor (no physics ran)
_NOT_EXECUTED = ("plan", "exception")


def _stats(values) -> dict | None:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if not len(v):
        return None
    return {"n": int(len(v)), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "mean": float(v.mean()), "max": float(v.max())}


def _rate(entries: list[TrialEntry]) -> dict:
    k, n = sum(e.result.success for e in entries), len(entries)
    lo, hi = wilson_interval(k, n)
    return {"n": n, "successes": int(k), "success_rate": k / n if n else None, "wilson95": [lo, hi]}


def _groups(entries: list[TrialEntry], key) -> dict:
    labels = sorted({key(e) for e in entries})
    return {label: _rate([e for e in entries if key(e) == label]) for label in labels}


def map_error_kind(e: TrialEntry) -> str:
    """The kind of the trial's gross map error (pipeline.execution.map_errors): "none" when it had
    none, "no map entry" when it had no entry at all (nomap)."""
    if e.result.map_error == NO_MAP_ENTRY:
        return NO_MAP_ENTRY
    text = (e.result.map_error or "none").split()
    return text[0] if text else "none"


def _by_map_error(entries: list[TrialEntry]) -> dict:
    """Per gross map-error kind: doors, success, opened and passed counts (a passed of None: not
    asked), a few examples of the error and the three commonest causes of its failures."""
    out = {}
    for kind in sorted({map_error_kind(e) for e in entries}):
        es = [e for e in entries if map_error_kind(e) == kind]
        row = _rate(es)
        row["opened"] = int(sum(bool(e.result.opened) for e in es))
        row["passed"] = None if not any(e.result.pass_through for e in es) else int(sum(bool(e.result.passed)
                                                                                        for e in es))
        row["examples"] = sorted({e.result.map_error for e in es})[:3]
        failures = [(e.result.cause or e.result.after_open, e.result.index) for e in es if not e.result.success]
        row["top_causes"] = cause_table(failures, len(es))[:3]
        out[kind] = row
    return out


def _swing_by_touch(entries: list[TrialEntry]) -> dict:
    """The swing probe's findings (pipeline.execution.phases.probe) on the doors it ran on:
    probed, right, wrong, neither; the swing the map had wrong (a replan followed) and how many of
    those opened; the largest force against a push on a pull door and the largest hand force in a
    probe [N] (0 without one)."""
    rs = [e.result for e in entries if e.result.swing_by_touch]
    pushed_pulls = [x[2] for r in rs if not r.push for x in r.probe_readings if x[0] == "push"]
    other = [r for r in rs if r.swing_by_touch in ("push", "pull") and r.map_error == "swing"]
    return {"probed": len(rs), "right": sum(r.swing_by_touch_right is True for r in rs),
            "wrong": sum(r.swing_by_touch_right is False for r in rs),
            "neither": sum(r.swing_by_touch == "neither" for r in rs),
            "found_against_the_map": len(other), "opened_after": sum(bool(r.opened) for r in other),
            "push_on_pull_peak_n": float(max(pushed_pulls, default=0.0)),
            "probe_peak_force_n": float(max((r.probe_peak_force_n for r in rs), default=0.0))}


def _prior_bin(error_mm: float | None) -> str | None:
    if error_mm is None or not np.isfinite(error_mm):
        return None
    edges = PRIOR_ERROR_BINS_MM
    for lo, hi in zip(edges[:-1], edges[1:]):
        if error_mm < hi:
            return f"{lo:g}-{hi:g}" if np.isfinite(hi) else f">={lo:g}"
    return None


def _scene_items(e: TrialEntry) -> set[str]:
    """The dressing items of the trial's scene (pipeline.physics.dressing); none for plain scenes."""
    scene = e.result.scene or "plain"
    return set() if scene in ("plain", "none") else set(scene.split(","))


def _closer_group(e: TrialEntry) -> str:
    """The door's mechanics as a group: locked, its EN 1154 closer size, or no closer."""
    if e.result.locked:
        return "locked"
    size = int(e.result.dynamics.get("closer_size", 0) or 0)
    return f"size {size}" if size else ("gentle closer" if e.result.dynamics.get("closer_preload_nm") else "no closer")


def _variant_summary(entries: list[TrialEntry]) -> dict:
    results = [e.result for e in entries]
    ran = [r for r in results if r.stopped_phase not in _NOT_EXECUTED]
    wins = [r for r in results if r.success]
    s = _rate(entries)
    s["mode"] = results[0].mode
    s["compliance"] = bool(results[0].compliance)
    s["prior_scale"] = entries[0].prior_scale
    s["by_handle_type"] = _groups(entries, lambda e: e.result.handle_type)
    s["by_direction"] = _groups(entries, lambda e: "push" if e.result.push else "pull")
    s["by_combination"] = _groups(entries, lambda e: e.result.label)
    if any(map_error_kind(e) != "none" for e in entries):  # gross map errors (--map-errors gross)
        s["by_map_error"] = _by_map_error(entries)
    if any(e.result.swing_by_touch for e in entries):  # the swing probe ran (--swing-probe)
        s["swing_by_touch"] = _swing_by_touch(entries)
    items = sorted({k for e in entries for k in _scene_items(e)})
    if items:  # dressed scenes: success among the doors that had each item (a door has several)
        s["by_scene_item"] = {k: _rate([e for e in entries if k in _scene_items(e)]) for k in items}
    binned = [e for e in entries if _prior_bin(e.result.prior_error_mm) is not None]
    bins = {}
    for label in dict.fromkeys(_prior_bin(b + 1e-9) for b in PRIOR_ERROR_BINS_MM[:-1]):
        members = [e for e in binned if _prior_bin(e.result.prior_error_mm) == label]
        if members:
            bins[label] = _rate(members) | {"median_prior_error_mm": float(np.median([e.result.prior_error_mm
                                                                                     for e in members]))}
    s["by_prior_error_mm"] = bins
    s["prior_error_mm"] = _stats(r.prior_error_mm for r in results)
    failures = [(r.cause, r.index) for r in results if not r.success]
    s["failure_causes"] = cause_table(failures, len(results))
    s["stopped_phase"] = {p: sum(r.stopped_phase == p for r in results if not r.success)
                          for p in sorted({r.stopped_phase for r in results if not r.success})}
    after = [(r.after_open, r.index) for r in results if r.after_open]
    s["after_open"] = {"count": len(after), "among_successes": sum(bool(r.after_open) for r in wins),
                       "causes": cause_table(after, len(results))}
    s["time_to_open_s"] = _stats(r.time_to_open_s for r in wins)
    # against the plan's own time to the success angle where the line has it (older lines: the
    # whole plan, release and retreat included, which flatters the ratio)
    ratios = [r.time_to_open_s / (r.plan_time_to_open_s or r.plan_duration_s) for r in wins
              if (r.plan_time_to_open_s or r.plan_duration_s) > 0]
    s["time_to_open_over_plan"] = _stats(ratios)
    if ratios:
        s["time_to_open_over_plan"]["within_1p3"] = float(np.mean(np.asarray(ratios) <= 1.3))
    s["plan_duration_s"] = _stats(r.plan_duration_s for r in ran)
    s["peak_force_n"] = _stats(r.peak_force_n for r in ran)
    s["peak_force_n_successes"] = _stats(r.peak_force_n for r in wins)
    s["real_time_factor"] = _stats(r.real_time_factor for r in ran if r.wall_time_s > 0)
    # against the trial's own CPU time: what one idle core gives, whatever else shares the machine
    s["real_time_factor_cpu"] = _stats(e.result.sim_time_s / e.cpu_time_s for e in entries
                                       if e.result.stopped_phase not in _NOT_EXECUTED and e.cpu_time_s > 0)
    s["sim_time_s_total"] = float(sum(r.sim_time_s for r in results))
    s["wall_time_s_total"] = float(sum(r.wall_time_s for r in results))
    s["cpu_s_total"] = float(sum(e.cpu_time_s for e in entries))
    s["cpu_s_per_trial"] = _stats(e.cpu_time_s for e in entries)
    s["retried"] = sum(bool(r.retries) for r in results)
    s["replanned"] = sum(r.replans > 0 for r in results)
    if s["mode"] == "nomap":
        s["door_seen"] = _door_seen(results)
    if s["mode"] in SEEING_MODES:
        looked = [r for r in results if r.estimate_found is not None]
        s["estimate"] = {"looked": len(looked), "found": sum(bool(r.estimate_found) for r in looked),
                         "error_mm": _stats(r.estimate_error_mm for r in looked)}
    standard = any(r.mechanics == "standard" for r in results)
    if standard:  # gentle reports keep their tables
        s["by_closer_size"] = _groups(entries, _closer_group)
        s["force_to_open_n"] = _stats(r.force_to_open_n for r in results if r.force_to_open_n is not None)
    # passed beside opened, the outcomes, the locked doors, the targets, per closer size and effect
    s.update(verdict_summary(results, standard))
    s["worst"] = [{"index": r.index, "seed": r.seed, "label": r.label, "scene": r.scene or "plain", "cause": r.cause}
                  for r in results if not r.success][:10]
    return s


def _door_seen(results: list) -> dict:
    """What the no-map survey made of the doors (TrialResult.door_seen): doors surveyed, a door
    built, its hinge side, handle type and guessed swing right, and its width error [mm]."""
    seen = [r.door_seen for r in results if r.door_seen]
    made = [d for d in seen if d.get("made")]
    return {"surveyed": len(seen), "made": len(made), "hinge_right": sum(bool(d["hinge_right"]) for d in made),
            "handle_type_right": sum(bool(d["handle_type_right"]) for d in made),
            "swing_guess_right": sum(bool(d["swing_guess_right"]) for d in made),
            "width_error_mm": _stats(abs(d["width_error_mm"]) for d in made),
            "within_2cm": sum(abs(d["width_error_mm"]) <= 20.0 for d in made)}


def _paired(a: list[TrialEntry], b: list[TrialEntry]) -> dict:
    sa = {e.result.index: e.result.success for e in a}
    sb = {e.result.index: e.result.success for e in b}
    common = sorted(set(sa) & set(sb))
    both = sum(sa[i] and sb[i] for i in common)
    only_a = sum(sa[i] and not sb[i] for i in common)
    only_b = sum(sb[i] and not sa[i] for i in common)
    return {"n_pairs": len(common), "both": both, "only_a": only_a, "only_b": only_b,
            "neither": len(common) - both - only_a - only_b, "mcnemar_p": mcnemar_exact_p(only_a, only_b)}


def _pairs_to_compare(by_variant: dict[str, list[TrialEntry]]) -> list[tuple[str, str]]:
    """perception vs prior (same compliance and scale), oracle and nomap vs perception, X vs X/stiff."""
    def key(name: str) -> tuple[str, bool, float]:
        e = by_variant[name][0]
        return e.result.mode, bool(e.result.compliance), e.prior_scale

    index = {key(n): n for n in by_variant}
    pairs = []
    for name in by_variant:
        mode, compliant, scale = key(name)
        if mode == "perception" and ("prior", compliant, scale) in index:
            pairs.append((name, index[("prior", compliant, scale)]))
        if mode in ("oracle", "nomap") and ("perception", compliant, 1.0) in index:
            pairs.append((name, index[("perception", compliant, 1.0)]))
        if compliant and (mode, False, scale) in index:
            pairs.append((name, index[(mode, False, scale)]))
    return pairs


def summarise_trials(entries: list[TrialEntry], meta: dict | None = None,
                     variant_order: list[str] | None = None) -> dict:
    """The report as a dict (see docs/trials.md): ``variants`` by name, ``paired`` comparisons,
    totals. ``variant_order``: the order of the variants (default: as they first appear)."""
    if not entries:
        raise ValueError("entries: no trials to report")
    names = list(variant_order or dict.fromkeys(e.variant for e in entries))
    by_variant = {n: [e for e in entries if e.variant == n] for n in names}
    by_variant = {n: es for n, es in by_variant.items() if es}
    report = {"meta": dict(meta or {}), "n_trials": len(entries),
              "n_doors": len({e.result.index for e in entries}),
              "variants": {n: _variant_summary(es) for n, es in by_variant.items()}, "paired": []}
    for a, b in _pairs_to_compare(by_variant):
        report["paired"].append({"a": a, "b": b, **_paired(by_variant[a], by_variant[b])})
    report["cpu_s_total"] = float(sum(e.cpu_time_s for e in entries))
    report["wall_time_s_total"] = float(sum(e.result.wall_time_s for e in entries))
    return report


def _pct(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{100 * x:.{digits}f} %"


def _num(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _stat(s: dict | None, key: str, digits: int = 1) -> str:
    return "—" if not s else _num(s[key], digits)


def _rate_cell(g: dict) -> str:
    lo, hi = g["wilson95"]
    return f"{g['successes']}/{g['n']} ({_pct(g['success_rate'], 0)}, {100 * lo:.0f}–{100 * hi:.0f})"


def _group_table(variants: dict, key: str, title: str) -> list[str]:
    groups = sorted({g for v in variants.values() for g in v[key]})
    lines = ["", f"## Success by {title} (successes/n, rate, Wilson 95 %)", "",
             "| variant | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for name, v in variants.items():
        lines.append(f"| {name} | " + " | ".join(_rate_cell(v[key][g]) if g in v[key] else "—" for g in groups) + " |")
    return lines


def _map_error_table(variants: dict) -> list[str]:
    kinds = sorted({k for v in variants.values() for k in v.get("by_map_error", {})})
    lines = ["", "## By gross map error (--map-errors gross: docs/trials.md)", "",
             "| map error | variant | doors | success | opened | passed | commonest causes of failure |",
             "|---|---|---|---|---|---|---|"]
    for kind in kinds:
        for name, v in variants.items():
            g = v.get("by_map_error", {}).get(kind)
            if g is None:
                continue
            passed = "—" if g["passed"] is None else f"{g['passed']}/{g['n']}"
            causes = "; ".join(f"{c['cause'] or '(none given)'} ×{c['count']}" for c in g.get("top_causes", [])) or "—"
            lines.append(f"| {kind} | {name} | {g['n']} | {_rate_cell(g)} | {g['opened']}/{g['n']} | {passed} | "
                         f"{causes} |")
    return lines


def _cause_rows(variants: dict, key, title: str, note: str) -> list[str]:
    """A table cause × variant of counts, with one full example text per cause."""
    tables = {name: key(v) for name, v in variants.items()}
    causes: dict[str, str] = {}
    for rows in tables.values():
        for r in rows:
            causes.setdefault(r["cause"], f"{r['example']} (door {r['example_index']})")
    lines = ["", f"## {title}", "", note, ""]
    if not causes:
        return lines + ["none", ""]
    lines += ["| cause | " + " | ".join(tables) + " | example |", "|---|" + "---|" * (len(tables) + 1)]
    for cause, example in causes.items():
        counts = [next((str(r["count"]) for r in rows if r["cause"] == cause), "0") for rows in tables.values()]
        lines.append(f"| {cause or '(none given)'} | " + " | ".join(counts) + f" | {example} |")
    return lines


def markdown_trials_report(report: dict) -> str:
    """A Markdown page of the tables a robotics reader looks for."""
    v = report["variants"]
    lines = [f"# Door opening in physics: {report['n_doors']} doors, {report['n_trials']} trials", ""]
    meta = report.get("meta", {})
    if meta:
        lines += ["`" + " ".join(f"{k}={val}" for k, val in meta.items() if not isinstance(val, (dict, list))) + "`", ""]
    lines += ["Success: passed through where the trial asked for it (the robot's whole footprint beyond the "
              "doorway, no stop in any phase), else opened: the leaf reaches its success angle (80°, or less "
              "where the gap already lets the base through) within the time limit, with no robot–wall contact, "
              "no arm link on the door, no joint or torque limit stop and the hand force under its limit until "
              "the hand lets go.", "",
              "| variant | success | Wilson 95 % | time to open median / p95 [s] | ÷ plan median / p95 | "
              "≤ plan + 30 % | peak force median / p95 [N] | real-time factor, wall / CPU (median) | CPU [s] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, s in v.items():
        lo, hi = s["wilson95"]
        ratio = s["time_to_open_over_plan"]
        lines.append(
            f"| {name} | {s['successes']}/{s['n']} ({_pct(s['success_rate'])}) | {100 * lo:.1f}–{100 * hi:.1f} % | "
            f"{_stat(s['time_to_open_s'], 'median')} / {_stat(s['time_to_open_s'], 'p95')} | "
            f"{_stat(ratio, 'median', 2)} / {_stat(ratio, 'p95', 2)} | {_pct(ratio['within_1p3'] if ratio else None, 0)} | "
            f"{_stat(s['peak_force_n'], 'median')} / {_stat(s['peak_force_n'], 'p95')} | "
            f"{_stat(s['real_time_factor'], 'median')} / {_stat(s['real_time_factor_cpu'], 'median')} | "
            f"{s['cpu_s_total']:.0f} |")
    lines += verdict_markdown(v)
    lines += _group_table(v, "by_handle_type", "handle type")
    lines += _group_table(v, "by_direction", "direction (push or pull from the robot's side)")
    lines += _group_table(v, "by_prior_error_mm", "a-priori grasp-point error [mm]")
    if any("by_map_error" in s for s in v.values()):
        lines += _map_error_table(v)
    if any("swing_by_touch" in s for s in v.values()):
        lines += ["", "## The swing found by touch (--swing-probe: docs/trials.md)", "",
                  "| variant | probed | right | wrong | neither | found against the map (opened after) | "
                  "push on a pull door, peak [N] | hand force in the probe, peak [N] |", "|---|---|---|---|---|---|---|---|"]
        for name, s in v.items():
            g = s.get("swing_by_touch")
            if g is not None:
                lines.append(f"| {name} | {g['probed']} | {g['right']} | {g['wrong']} | {g['neither']} | "
                             f"{g['found_against_the_map']} ({g['opened_after']}) | {g['push_on_pull_peak_n']:.0f} | "
                             f"{g['probe_peak_force_n']:.0f} |")
    if all("by_scene_item" in s for s in v.values()):
        lines += _group_table(v, "by_scene_item", "what was around the door (doors with that item; dressed scenes)")
    if all("by_closer_size" in s for s in v.values()):
        lines += _group_table(v, "by_closer_size", "door mechanics (EN 1154 closer size, locked; standard profile)")
        lines += ["", "Force at the handle to swing the leaf open (docs/physics.md), median / p95 [N]: " + ", ".join(
            f"{name} {_stat(s['force_to_open_n'], 'median')} / {_stat(s['force_to_open_n'], 'p95')} "
            f"({s['locked']['locked_doors']} locked)" for name, s in v.items())]
    lines += _cause_rows(v, lambda s: s["failure_causes"], "Failure causes (trials)",
                         "Grouped by their text with numbers and parenthesised details left out.")
    lines += _cause_rows(v, lambda s: s["after_open"]["causes"], "After the door was open (trials)",
                         "Stops while letting go or retreating; a success stays a success. Successes with "
                         "such a stop: " + ", ".join(f"{n} {s['after_open']['among_successes']}/{s['successes']}"
                                                     for n, s in v.items()) + ".")
    est = {n: s["estimate"] for n, s in v.items() if "estimate" in s}
    if est:
        lines += ["", "## Perception estimate (error of the handle estimate against the truth, as the robot "
                      "sees it)", "", "| variant | looked | found | median [mm] | p95 [mm] | max [mm] |",
                  "|---|---|---|---|---|---|"]
        for n, e in est.items():
            err = e["error_mm"]
            lines.append(f"| {n} | {e['looked']} | {e['found']} | {_stat(err, 'median', 2)} | {_stat(err, 'p95', 2)} | "
                         f"{_stat(err, 'max', 2)} |")
    seen = {n: s["door_seen"] for n, s in v.items() if "door_seen" in s}
    if seen:
        lines += ["", "## The door as the no-map survey built it (nomap; docs/trials.md)", "",
                  "| variant | surveyed | door built | hinge side right | handle type right | swing guess right | "
                  "width error median / p95 [mm] | width within 2 cm |", "|---|---|---|---|---|---|---|---|"]
        for n, d in seen.items():
            lines.append(f"| {n} | {d['surveyed']} | {d['made']} | {d['hinge_right']} | {d['handle_type_right']} | "
                         f"{d['swing_guess_right']} | {_stat(d['width_error_mm'], 'median')} / "
                         f"{_stat(d['width_error_mm'], 'p95')} | {d['within_2cm']} |")
    if report["paired"]:
        lines += ["", "## Paired comparisons (same doors, same seeds)", "",
                  "| a | b | doors | both succeed | only a | only b | neither | McNemar exact p |",
                  "|---|---|---|---|---|---|---|---|"]
        for p in report["paired"]:
            lines.append(f"| {p['a']} | {p['b']} | {p['n_pairs']} | {p['both']} | {p['only_a']} | {p['only_b']} | "
                         f"{p['neither']} | {p['mcnemar_p']:.3g} |")
    lines += ["", "## Cost", "", "| variant | trials | sim time [s] | wall [s] | CPU [s] | CPU per trial median [s] | "
              "retried | replanned |", "|---|---|---|---|---|---|---|---|"]
    for n, s in v.items():
        lines.append(f"| {n} | {s['n']} | {s['sim_time_s_total']:.0f} | {s['wall_time_s_total']:.0f} | "
                     f"{s['cpu_s_total']:.0f} | {_stat(s['cpu_s_per_trial'], 'median')} | {s['retried']} | "
                     f"{s['replanned']} |")
    lines += ["", f"Total CPU {report['cpu_s_total']:.0f} s ({report['cpu_s_total'] / 2 / 60:.1f} min on 2 idle cores).", ""]
    sample = report.get("sample_trial")
    if sample:
        outcome = "success" if sample["success"] else f"failed ({sample['cause']})"
        plots = f"Plots: {', '.join(sample['plots'])}." if sample["plots"] else "Nothing was executed: no plots."
        lines += ["## Sample trial", "", f"Door {sample['index']} in {sample['variant']}: {outcome}. {plots}", ""]
    return "\n".join(lines)


def write_trials_report(entries: list[TrialEntry], out_dir: str | Path, meta: dict | None = None,
                        variant_order: list[str] | None = None, sample_record=None,
                        sample_variant: str | None = None) -> dict:
    """Write report.json, report.md, success_vs_prior_error.png and, given the sample trial's
    record, sample_force.png and sample_leaf_angle.png to ``out_dir``; returns the report."""
    from pipeline.execution.trials_plots import plot_record, plot_success_vs_prior_error

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = summarise_trials(entries, meta, variant_order)
    plot_success_vs_prior_error(report, out / "success_vs_prior_error.png")
    if sample_record is not None:
        result = sample_record.meta.get("result", {})
        plots = plot_record(sample_record, out, prefix="sample_",
                            title=f"door {result.get('index', 0)}, {sample_variant or result.get('mode', '')}")
        report["sample_trial"] = {"variant": sample_variant, "index": result.get("index", 0),
                                  "success": bool(result.get("success")), "cause": result.get("cause", ""),
                                  "plots": [p.name for p in plots]}
    elif sample_variant is not None:  # door 0 had no record (no plan): say so rather than show nothing
        first = next((e.result for e in entries if e.key == (0, sample_variant)), None)
        if first is not None:
            report["sample_trial"] = {"variant": sample_variant, "index": 0, "success": first.success,
                                      "cause": first.cause, "plots": []}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(markdown_trials_report(report))
    return report
