"""The physics sweep behind ``doorkit trials``: every door of the sweep in every variant (mode ×
compliance × prior-error scale), paired by seed, in a process pool, resumable from a JSONL file.

Door ``i`` is trial ``i`` of :func:`pipeline.execution.trial.run_trial` with seed
``trial_seed(seed, i)`` in every variant, so the variants see the same door, dynamics and error
draws (only the prior's size changes with ``prior_scale``) and their outcomes can be compared
door by door. Outcomes depend on the seed, the door index and the variant only, never on the
worker count or the order the pool finishes in.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.eval.pool import imap_tasks
from pipeline.execution.record import TrialRecord, save_record
from pipeline.execution.trial import MODES, SEEING_MODES, TrialConfig, TrialResult, make_trial_case, run_trial, trial_seed

__all__ = ["TrialVariant", "SweepConfig", "TrialEntry", "parse_trial_variants", "run_variant_trial", "run_trials",
           "read_trials_jsonl", "sample_record_stem", "SAMPLE_RECORD_DIR", "DETECTORS"]

DETECTORS = ("learned", "prior")
# where the sweep keeps the time series of its sample trial (door 0 of the first variant)
SAMPLE_RECORD_DIR = "sample_trial"


@dataclass(frozen=True)
class TrialVariant:
    """One way of running a door. mode: perception | prior | oracle; compliance: compliant contact
    (False: the stiff ablation); prior_scale: the map prior's error bounds times this [1] (0: an
    exact prior)."""

    mode: str
    compliance: bool = True
    prior_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {MODES}, got {self.mode!r}")
        if not np.isfinite(self.prior_scale) or self.prior_scale < 0:
            raise ValueError(f"prior_scale: must be a finite number >= 0, got {self.prior_scale}")

    @property
    def name(self) -> str:
        """e.g. ``perception``, ``perception/stiff``, ``prior@x2`` (the scale only when not 1)."""
        name = self.mode + ("" if self.compliance else "/stiff")
        return name if self.prior_scale == 1.0 else f"{name}@x{self.prior_scale:g}"

    def trial_config(self, base: TrialConfig) -> TrialConfig:
        # prior=False rather than bounds of 0: the prior's draw is then still taken, so the other
        # error sources of the door stay those of the other variants (a zero rotation bound would
        # skip a draw in random_small_transform and shift every later one)
        errors = base.errors.scaled(self.prior_scale) if self.prior_scale > 0 else replace(base.errors, prior=False)
        return replace(base, mode=self.mode, compliance=self.compliance, errors=errors)


def parse_trial_variants(modes: list[str], no_compliance: bool = False,
                         prior_scales: list[float] | None = None) -> tuple[TrialVariant, ...]:
    """Every mode (in the given order), each at every prior scale (oracle, which plans on the true
    door, and nomap, which has none, at scale 1 only), and with ``no_compliance`` a stiff run of each of those beside it."""
    if not modes:
        raise ValueError("modes: need at least one of " + ", ".join(MODES))
    for m in modes:
        if m not in MODES:
            raise ValueError(f"modes: unknown mode {m!r} (choose from {', '.join(MODES)})")
    if len(set(modes)) != len(modes):
        raise ValueError(f"modes: listed twice in {modes}")
    scales = [1.0] if not prior_scales else [float(s) for s in prior_scales]
    if len(set(scales)) != len(scales):
        raise ValueError(f"prior-scale: listed twice in {scales}")
    variants = []
    for m in modes:
        for s in ([1.0] if m in ("oracle", "nomap") else scales):  # (neither plans on the map's door)
            variants.append(TrialVariant(m, True, s))
            if no_compliance:
                variants.append(TrialVariant(m, False, s))
    return tuple(variants)


@dataclass(frozen=True)
class SweepConfig:
    """n_trials: doors 0..n-1; seed: base seed (door i uses trial_seed(seed, i)); variants;
    detector: learned (the shipped network, as the console runs it) | prior (the map's projected
    box) for perception mode; workers: processes; trial: the settings every variant starts from."""

    n_trials: int = 200
    seed: int = 0
    variants: tuple[TrialVariant, ...] = (TrialVariant("perception"), TrialVariant("prior"))
    detector: str = "learned"
    workers: int = 1
    # one ray-casting thread per render: the workers are the parallelism (and a trial's outcome
    # must not depend on how many cores it got)
    trial: TrialConfig = field(default_factory=lambda: TrialConfig(
        perception=replace(TrialConfig().perception, sim=replace(TrialConfig().perception.sim, raycast_threads=1))))

    def __post_init__(self) -> None:
        if self.n_trials < 1:
            raise ValueError(f"n: must be >= 1, got {self.n_trials}")
        if self.workers < 1:
            raise ValueError(f"workers: must be >= 1, got {self.workers}")
        if self.detector not in DETECTORS:
            raise ValueError(f"detector: must be one of {DETECTORS}, got {self.detector!r}")
        if not self.variants:
            raise ValueError("variants: need at least one")
        if self.detector == "prior" and any(v.mode == "nomap" for v in self.variants):
            raise ValueError("detector: prior boxes the map's handle; nomap has no map (use the learned detector)")
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise ValueError(f"variants: listed twice in {names}")

    @property
    def needs_detector(self) -> bool:
        return any(v.mode in SEEING_MODES for v in self.variants)


@dataclass(frozen=True)
class TrialEntry:
    """One line of ``trials.jsonl``: the variant's name and prior scale, the CPU time the trial
    took in its worker [s], and the trial's result (its fields side by side with these)."""

    variant: str
    prior_scale: float
    result: TrialResult

    @property
    def key(self) -> tuple[int, str]:
        return self.result.index, self.variant

    @property
    def cpu_time_s(self) -> float:
        return self.result.cpu_time_s

    def to_json(self) -> dict:
        return {"variant": self.variant, "prior_scale": self.prior_scale, **self.result.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> "TrialEntry":
        return cls(variant=str(d["variant"]), prior_scale=float(d["prior_scale"]), result=TrialResult.from_json(d))


def _exception_result(index: int, seed: int, variant: TrialVariant, exc: Exception, wall_s: float) -> TrialResult:
    """A trial that raised: a failure with the exception as its cause (the sweep goes on); what
    it never got to measure is None or 0."""
    try:
        case = make_trial_case(index, seed)
        handle = case.door.handle_on(case.face)
        label, htype = case.label, handle.type
        push = (case.face == "+y") != (case.door.swing == "ccw")
    except Exception:  # noqa: BLE001 - the case itself may be what raised
        label, htype, push = "", "", False
    return TrialResult(index=index, seed=seed, mode=variant.mode, compliance=variant.compliance, label=label,
                       handle_type=htype, push=push, success=False,
                       cause=f"exception: {type(exc).__name__}: {exc}", after_open="", stopped_phase="exception",
                       time_to_open_s=None, plan_duration_s=0.0, peak_force_n=0.0, peak_force_after_open_n=0.0,
                       peak_force_phase="", max_leaf_angle_deg=0.0, success_angle_deg=0.0, sim_time_s=0.0,
                       wall_time_s=wall_s, retries=[], replans=0, prior_error_mm=None,
                       estimate_error_mm=None, estimate_found=None, dynamics={}, errors={})


def run_variant_trial(index: int, variant: TrialVariant, config: SweepConfig, detector=None, robot=None,
                      record: bool = False) -> tuple[TrialEntry, TrialRecord | None]:
    """Door ``index`` of the sweep in ``variant``; an exception becomes a failed entry whose cause
    names it. ``record``: also return the time series."""
    seed = trial_seed(config.seed, index)
    trial_config = replace(variant.trial_config(config.trial), record=record)
    cpu0, t0 = time.process_time(), time.perf_counter()
    try:
        result, rec = run_trial(index, seed, trial_config, detector=detector, robot=robot)
    except Exception as exc:  # noqa: BLE001 - a crash on one door is a result to report, not a reason to stop
        result, rec = _exception_result(index, seed, variant, exc, time.perf_counter() - t0), None
    # the worker's CPU time for the whole trial, exceptions included
    result = replace(result, cpu_time_s=time.process_time() - cpu0)
    entry = TrialEntry(variant=variant.name, prior_scale=variant.prior_scale, result=result)
    return entry, rec


# per-process state of the pool workers
_WORKER: dict = {}


def _init_worker(config: SweepConfig, sample_dir: str | None) -> None:
    try:  # one BLAS/OpenMP thread per process: the workers are the parallelism
        from threadpoolctl import threadpool_limits

        _WORKER["limits"] = threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        pass
    from pipeline.eval.sweep import load_detector
    from pipeline.robot.model import load_default_robot

    _WORKER["config"] = config
    _WORKER["sample_dir"] = sample_dir
    _WORKER["robot"] = load_default_robot()
    _WORKER["detector"] = load_detector("learned") if config.needs_detector and config.detector == "learned" else None


def _is_sample(index: int, variant: TrialVariant, config: SweepConfig) -> bool:
    return index == 0 and variant == config.variants[0]


def sample_record_stem(variant: TrialVariant) -> str:
    """File stem of the sample trial's record (door 0 of ``variant``), e.g. ``door0_perception-stiff``."""
    return "door0_" + variant.name.replace("/", "-").replace("@", "-")


def _worker_trial(task: tuple[int, int]) -> TrialEntry:
    index, k = task
    config: SweepConfig = _WORKER["config"]
    variant = config.variants[k]
    sample = _is_sample(index, variant, config) and _WORKER["sample_dir"] is not None
    entry, rec = run_variant_trial(index, variant, config, _WORKER["detector"], _WORKER["robot"], record=sample)
    if sample and rec is not None:
        # the record is built either way; keeping it does not change the trial
        save_record(rec, _WORKER["sample_dir"], stem=sample_record_stem(variant))
    return entry


def run_trials(config: SweepConfig, done: dict[tuple[int, str], TrialEntry] | None = None,
               on_result: Callable[[TrialEntry], None] | None = None,
               progress: Callable[[int], None] | None = None,
               sample_dir: str | Path | None = None, backend: str = "pool", address: str | None = None,
               ship_code: bool = False) -> list[TrialEntry]:
    """Run every (door, variant) of ``config`` not in ``done``; returns all entries of the sweep,
    sorted by door then variant order. ``backend``: "pool" (``config.workers`` processes here) or
    "ray" (a local Ray of that many CPUs, or the cluster at ``address``); the entries are the same.

    ``on_result(entry)`` is called as each trial finishes (e.g. to append it to a file),
    ``progress(k)`` after it with the number done (``done`` included). ``sample_dir``: where door
    0 of the first variant saves its time series (save_record), when it runs.
    """
    names = [v.name for v in config.variants]
    results = {key: e for key, e in (done or {}).items() if key[0] < config.n_trials and key[1] in names}
    todo = [(i, k) for i in range(config.n_trials) for k, name in enumerate(names) if (i, name) not in results]
    sample = None if sample_dir is None else str(sample_dir)

    def take(entry: TrialEntry) -> None:
        results[entry.key] = entry
        if on_result:
            on_result(entry)
        if progress:
            progress(len(results))

    try:
        # one trial per task: a trial takes seconds, so balance beats the dispatch overhead
        for entry in imap_tasks(_worker_trial, todo, config.workers, _init_worker, (config, sample),
                                backend=backend, address=address, ship_code=ship_code):
            take(entry)
    finally:  # a run in this process set its BLAS threads: give them back to the caller
        limits = _WORKER.pop("limits", None)
        if limits is not None:
            limits.restore_original_limits()
    order = {name: k for k, name in enumerate(names)}
    return [results[key] for key in sorted(results, key=lambda key: (key[0], order[key[1]]))]


def read_trials_jsonl(path: str | Path) -> dict[tuple[int, str], TrialEntry]:
    """The entries of a ``trials.jsonl`` by (door index, variant name); a line cut off by an
    interrupted run is skipped, and of a key written twice the first line counts."""
    path = Path(path)
    entries: dict[tuple[int, str], TrialEntry] = {}
    if not path.is_file():
        return entries
    for line in path.read_text().splitlines():
        try:
            entry = TrialEntry.from_json(json.loads(line))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        entries.setdefault(entry.key, entry)
    return entries
