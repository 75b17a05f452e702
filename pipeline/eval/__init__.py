"""Evaluation: the simulated-door sweep (``doorkit eval``), stage benchmark against a
paper-faithful baseline (``doorkit bench``) and the demo (``doorkit demo``). See docs/evaluation.md."""

from pipeline.eval.report import error_stats, markdown_report, plot_histogram, summarise, write_report
from pipeline.eval.sweep import DoorResult, EvalConfig, Variant, evaluate_door, evaluate_sample, parse_variants, run_sweep

__all__ = ["EvalConfig", "Variant", "DoorResult", "run_sweep", "evaluate_door", "evaluate_sample", "parse_variants",
           "summarise", "write_report", "markdown_report", "plot_histogram", "error_stats"]
