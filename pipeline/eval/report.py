"""Summaries of a sweep: error statistics per variant, breakdowns, timings; JSON, Markdown, PNG."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.eval.sweep import DoorResult

__all__ = ["error_stats", "normal_stats", "summarise", "write_report", "markdown_report", "plot_histogram", "DISTANCE_BINS_M"]

DISTANCE_BINS_M = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.6)  # a bin only shows when a door falls in it


def error_stats(errors_mm: np.ndarray, n_total: int) -> dict:
    """{"n", "n_found", "found_rate", "mean_mm", "median_mm", "p95_mm", "max_mm"} of found errors."""
    e = np.asarray([x for x in errors_mm if x is not None], dtype=float)
    out = {"n": int(n_total), "n_found": int(len(e)), "found_rate": float(len(e) / n_total) if n_total else 0.0}
    if len(e):
        out.update(mean_mm=float(e.mean()), median_mm=float(np.median(e)), p95_mm=float(np.percentile(e, 95)),
                   max_mm=float(e.max()), within_3mm=float(np.mean(e <= 3.0)))
    else:
        out.update(mean_mm=None, median_mm=None, p95_mm=None, max_mm=None, within_3mm=None)
    return out


def normal_stats(outcomes: list[dict]) -> dict | None:
    """The normal's error over found doors: {"n", "mean", "median", "p95", "max", "within_3deg",
    "sigma_calibration", "sources"} [deg]; sigma_calibration = RMS error / RMS sigma_n_deg over the
    doors that report one (1: calibrated; None without), sources counts normal_source. None when
    no door has a normal error."""
    e = np.array([o["normal_error_deg"] for o in outcomes if o.get("normal_error_deg") is not None], float)
    if not len(e):
        return None
    pairs = np.array([[o["normal_error_deg"], o["sigma_n_deg"]] for o in outcomes
                      if o.get("normal_error_deg") is not None and o.get("sigma_n_deg")], float)
    sources: dict[str, int] = {}
    for o in outcomes:
        if o.get("normal_error_deg") is not None:
            key = str(o.get("normal_source") or "unknown")
            sources[key] = sources.get(key, 0) + 1
    calib = (float(np.sqrt(np.mean(pairs[:, 0] ** 2)) / np.sqrt(np.mean(pairs[:, 1] ** 2))) if len(pairs) else None)
    return {"n": int(len(e)), "mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.percentile(e, 95)),
            "max": float(e.max()), "within_3deg": float(np.mean(e <= 3.0)), "sigma_calibration": calib,
            "median_sigma_deg": float(np.median(pairs[:, 1])) if len(pairs) else None, "sources": sources}


def _timing_stats(results: list[DoorResult], name: str) -> dict:
    stages = sorted({k for r in results for k in r.outcomes[name]["timing_ms"]})
    out = {}
    for s in stages:
        v = np.array([r.outcomes[name]["timing_ms"].get(s, 0.0) for r in results])
        out[s] = {"mean": float(v.mean()), "median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
    return out


def _distance_label(d: float) -> str:
    edges = DISTANCE_BINS_M
    for lo, hi in zip(edges[:-1], edges[1:]):
        if d < hi:
            return f"{lo:.1f}-{hi:.1f}"
    return f"{edges[-2]:.1f}-{edges[-1]:.1f}"


def summarise(results: list[DoorResult], meta: dict | None = None) -> dict:
    """The report: per variant overall stats, by handle type, by camera distance, stage timings,
    failure reasons and the worst doors; plus the prior's error and render timing."""
    if not results:
        raise ValueError("results: empty sweep")
    names = list(results[0].outcomes)
    n = len(results)
    report = {"meta": dict(meta or {}), "n_doors": n, "variants": {}}
    types = sorted({r.handle_type for r in results})
    dists = sorted({_distance_label(r.camera_distance_m) for r in results})
    for name in names:
        errs = [r.outcomes[name]["error_mm"] for r in results]
        entry = error_stats(errs, n)
        entry["normal_error_deg"] = normal_stats([r.outcomes[name] for r in results])
        entry["by_handle_type"] = {t: error_stats([r.outcomes[name]["error_mm"] for r in results if r.handle_type == t],
                                                  sum(r.handle_type == t for r in results)) for t in types}
        entry["by_distance_m"] = {d: error_stats([r.outcomes[name]["error_mm"] for r in results
                                                  if _distance_label(r.camera_distance_m) == d],
                                                 sum(_distance_label(r.camera_distance_m) == d for r in results))
                                  for d in dists}
        # found, and the grasp point inside the true handle's image box (None for sweeps from before it was kept)
        if all("in_box" in r.outcomes[name] for r in results):
            in_box = [bool(r.outcomes[name]["in_box"]) for r in results]
            entry["in_box_rate"] = float(np.mean(in_box))
            entry["in_box_by_handle_type"] = {t: float(np.mean([b for b, r in zip(in_box, results) if r.handle_type == t]))
                                              for t in types}
            entry["in_box_by_distance_m"] = {d: float(np.mean([b for b, r in zip(in_box, results)
                                                               if _distance_label(r.camera_distance_m) == d]))
                                             for d in dists}
        else:
            entry["in_box_rate"] = entry["in_box_by_handle_type"] = entry["in_box_by_distance_m"] = None
        entry["timing_ms"] = _timing_stats(results, name)
        reasons: dict[str, int] = {}
        for r in results:
            o = r.outcomes[name]
            if not o["found"]:
                key = o["reason"].split(":")[0]
                reasons[key] = reasons.get(key, 0) + 1
        entry["not_found_reasons"] = reasons
        # Which detector's box each estimate used ("prior" here under a learned detector = fallback).
        sources: dict[str, int] = {}
        for r in results:
            source = str(r.outcomes[name].get("box_source") or "unknown")
            sources[source] = sources.get(source, 0) + 1
        entry["box_source"] = sources
        entry["exceptions"] = [{"index": r.index, "seed": r.seed, "reason": r.outcomes[name]["reason"]}
                               for r in results if r.outcomes[name].get("exception")][:20]
        worst = sorted((r for r in results if r.outcomes[name]["error_mm"] is not None),
                       key=lambda r: -r.outcomes[name]["error_mm"])[:10]
        entry["worst"] = [{"index": r.index, "seed": r.seed, "handle_type": r.handle_type,
                           "camera_distance_m": round(r.camera_distance_m, 3),
                           "error_mm": round(r.outcomes[name]["error_mm"], 3)} for r in worst]
        sig = np.array([[r.outcomes[name]["error_mm"], r.outcomes[name]["sigma_mm"]] for r in results
                        if r.outcomes[name]["error_mm"] is not None and r.outcomes[name]["sigma_mm"]], dtype=float)
        if len(sig):  # calibration: a 3-D Gaussian error with per-axis sigma has |e| <= 2.8 sigma 95 % of the time
            entry["sigma_calibration"] = {"median_sigma_mm": float(np.median(sig[:, 1])),
                                          "frac_error_le_2p8_sigma": float(np.mean(sig[:, 0] <= 2.8 * sig[:, 1]))}
        report["variants"][name] = entry
    report["prior"] = error_stats([r.prior_error_mm for r in results], n)
    render = np.array([r.render_ms for r in results])
    report["render_ms"] = {"median": float(np.median(render)), "p95": float(np.percentile(render, 95))}
    cpu = np.array([r.cpu_ms for r in results])
    # CPU time is what the sweep costs on idle cores; wall time also counts other users of the CPU
    report["cpu_ms_per_door"] = {"mean": float(cpu.mean()), "median": float(np.median(cpu))}
    report["cpu_s_total"] = float(cpu.sum() / 1e3)
    report["doors_by_handle_type"] = {t: sum(r.handle_type == t for r in results) for t in types}
    return report


def _fmt(x, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def markdown_report(report: dict) -> str:
    """A Markdown page: the main table, breakdowns by handle type and distance, timings."""
    lines = [f"# Handle localisation on {report['n_doors']} simulated doors", ""]
    meta = report.get("meta", {})
    if meta:
        lines += ["`" + " ".join(f"{k}={v}" for k, v in meta.items() if not isinstance(v, (dict, list))) + "`", ""]
    lines += ["| variant | found | grasp point in the handle's box | mean [mm] | median [mm] | p95 [mm] | max [mm] | ≤3 mm "
              "| normal mean / p95 [°] | normal ≤3° | total ms (median) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in report["variants"].items():
        t = v["timing_ms"].get("total", {}).get("median")
        ne = v["normal_error_deg"] or {}
        box = v.get("in_box_rate")
        within = ne.get("within_3deg")
        lines.append(f"| {name} | {100 * v['found_rate']:.2f} % | {_fmt(None if box is None else 100 * box)} % | "
                     f"{_fmt(v['mean_mm'])} | {_fmt(v['median_mm'])} | "
                     f"{_fmt(v['p95_mm'])} | {_fmt(v['max_mm'])} | "
                     f"{_fmt(None if v['within_3mm'] is None else 100 * v['within_3mm'], 1)} % | "
                     f"{_fmt(ne.get('mean'), 3)} / {_fmt(ne.get('p95'), 3)} | "
                     f"{_fmt(None if within is None else 100 * within, 1)} % | {_fmt(t, 1)} |")
    p = report["prior"]
    lines.append(f"| a-priori map only | 100 % | — | {_fmt(p['mean_mm'])} | {_fmt(p['median_mm'])} | {_fmt(p['p95_mm'])} | "
                 f"{_fmt(p['max_mm'])} | — | — | — | — |")
    lines += ["", "## The normal (the handle frame's z axis against the true door normal)", "",
              "| variant | doors | mean [°] | median [°] | p95 [°] | max [°] | ≤ 3° | median σ_n [°] | RMS error / RMS σ_n | source |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in report["variants"].items():
        ne = v["normal_error_deg"]
        if not ne:
            lines.append(f"| {name} | 0 | — | — | — | — | — | — | — | — |")
            continue
        src = ", ".join(f"{k} {c}" for k, c in sorted(ne.get("sources", {}).items()))
        lines.append(f"| {name} | {ne['n']} | {_fmt(ne['mean'], 3)} | {_fmt(ne['median'], 3)} | {_fmt(ne['p95'], 3)} | "
                     f"{_fmt(ne['max'], 3)} | {100 * ne['within_3deg']:.1f} % | {_fmt(ne.get('median_sigma_deg'), 3)} | "
                     f"{_fmt(ne.get('sigma_calibration'))} | {src} |")
    for key, title in (("by_handle_type", "handle type"), ("by_distance_m", "camera distance [m]")):
        groups = list(next(iter(report["variants"].values()))[key])
        lines += ["", f"## Mean / p95 error [mm] and found rate by {title}", "",
                  "| variant | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
        for name, v in report["variants"].items():
            cells = [f"{_fmt(v[key][g]['mean_mm'])} / {_fmt(v[key][g]['p95_mm'])} ({100 * v[key][g]['found_rate']:.1f} %, n={v[key][g]['n']})"
                     for g in groups]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    first = next(iter(report["variants"].values()))
    if first.get("in_box_by_handle_type"):
        for key, title in (("in_box_by_handle_type", "handle type"), ("in_box_by_distance_m", "camera distance [m]")):
            groups = list(first[key])
            lines += ["", f"## Grasp point inside the true handle's image box, by {title}", "",
                      "| variant | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
            for name, v in report["variants"].items():
                lines.append(f"| {name} | " + " | ".join(f"{100 * v[key][g]:.1f} %" for g in groups) + " |")
    stages = ["select", "plane", "box", "points", "cluster", "refine", "fuse", "total"]
    lines += ["", "## Stage timings, median / p95 [ms]", "", "| variant | " + " | ".join(stages) + " |",
              "|---|" + "---|" * len(stages)]
    for name, v in report["variants"].items():
        cells = [f"{_fmt(v['timing_ms'][s]['median'], 1)} / {_fmt(v['timing_ms'][s]['p95'], 1)}" if s in v["timing_ms"] else "—"
                 for s in stages]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    sources = sorted({s for v in report["variants"].values() for s in v.get("box_source", {})})
    lines += ["", "## Box source (whose box each estimate used)", "", "| variant | " + " | ".join(sources) + " |"]
    lines.append("|---|" + "---|" * len(sources))
    for name, v in report["variants"].items():
        counts = v.get("box_source", {})
        lines.append(f"| {name} | " + " | ".join(f"{counts.get(s, 0)} ({100 * counts.get(s, 0) / report['n_doors']:.1f} %)"
                                                  for s in sources) + " |")
    lines += ["", f"Rendering: median {report['render_ms']['median']:.0f} ms, p95 {report['render_ms']['p95']:.0f} ms per door "
              f"(wall). CPU per door (render + all variants): mean {report['cpu_ms_per_door']['mean']:.0f} ms; "
              f"total {report['cpu_s_total']:.0f} CPU-s, i.e. {report['cpu_s_total'] / 2 / 60:.1f} min on 2 idle cores.", ""]
    return "\n".join(lines)


def plot_histogram(results: list[DoorResult], path: str | Path, title: str = "") -> None:
    """Error histograms (like the paper's Fig. 9): one panel per variant, counts over
    ||p_est - p_true|| [mm], each panel up to its own 99.5th percentile (the rest counted in the legend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results[0].outcomes)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.8 * len(names) + 0.6), dpi=120, squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        e = np.array([r.outcomes[name]["error_mm"] for r in results if r.outcomes[name]["error_mm"] is not None])
        if len(e) == 0:
            ax.set_title(f"{name}: no handle found")
            continue
        hi = max(float(np.percentile(e, 99.5)), 0.5)
        over = int(np.sum(e > hi))
        ax.hist(e[e <= hi], bins=60, range=(0.0, hi), color="tab:blue" if name.startswith("refined") else "tab:orange")
        ax.axvline(e.mean(), color="k", linestyle="--", linewidth=1)
        found = len(e) / len(results)
        ax.set_title(f"{name}: mean {e.mean():.2f} mm, median {np.median(e):.2f} mm, p95 {np.percentile(e, 95):.2f} mm, "
                     f"found {100 * found:.1f} %" + (f" ({over} > {hi:.1f} mm not shown)" if over else ""), fontsize=8)
        ax.set_ylabel("doors")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("handle position error ‖p_est − p_true‖ [mm]")
    fig.suptitle(title or f"Handle position error over {len(results)} simulated doors", fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(results: list[DoorResult], out_dir: str | Path, meta: dict | None = None) -> dict:
    """Write report.json, report.md, error_histogram.png and doors.jsonl to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = summarise(results, meta)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(markdown_report(report))
    with (out / "doors.jsonl").open("w") as f:
        for r in results:
            f.write(json.dumps(r.to_json()) + "\n")
    plot_histogram(results, out / "error_histogram.png")
    return report
