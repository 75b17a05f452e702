"""The Ray backend of the sweeps on a real local Ray: the same per-door results as the process pool,
streamed as they finish, resumable, and a Ray worker killed mid-task (SIGKILL) loses nothing and
counts nothing twice."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import ray

from pipeline.cli import main
from pipeline.eval.pool import imap_tasks
from pipeline.eval.sweep import EvalConfig, Variant, run_sweep
from pipeline.sim.config import SimConfig

SIM = SimConfig(image_width=320, image_height=180, render_color="flat", raycast_threads=1)
CONFIG = EvalConfig(n_doors=8, seed=11, variants=(Variant("refined"), Variant("paper", "kmeans")), detector="prior",
                    workers=2, sim=SIM)
# what may differ between two runs of the same door: how long it took
TIMING_KEYS = ("render_ms", "cpu_ms")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (two CPUs, as the machine has): every sweep here joins it."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=256 * 2**20)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def pool_results():
    return run_sweep(CONFIG, chunksize=2)


def per_door_bytes(result) -> bytes:
    """A door's result as JSON without its timing fields: what must be byte-identical."""
    d = {k: v for k, v in result.to_json().items() if k not in TIMING_KEYS}
    d["outcomes"] = {name: {k: v for k, v in o.items() if k != "timing_ms"} for name, o in d["outcomes"].items()}
    return json.dumps(d, sort_keys=True).encode()


def _ray_worker_pids() -> list[int]:
    """Ray worker processes busy with a chunk (Ray titles them after the task they run)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            title = (entry / "cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if title.startswith(b"ray::_run_chunk"):
            pids.append(int(entry.name))
    return pids


def test_ray_gives_byte_identical_per_door_results_and_streams_them(local_ray, pool_results):
    arrivals = []
    results = run_sweep(CONFIG, chunksize=2, backend="ray", progress=arrivals.append)
    assert [r.index for r in results] == list(range(CONFIG.n_doors))
    assert [per_door_bytes(r) for r in results] == [per_door_bytes(r) for r in pool_results]
    assert arrivals == list(range(1, CONFIG.n_doors + 1))  # one progress step per door, as each arrives


def test_a_killed_ray_worker_has_its_chunk_retried_without_loss_or_double_counting(local_ray, pool_results):
    killed: list[int] = []
    seen: list[int] = []

    def kill_one_busy_worker(result) -> None:
        seen.append(result.index)
        if killed:
            return
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # a chunk still running once the first door is back
            pids = _ray_worker_pids()
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.05)

    results = run_sweep(CONFIG, chunksize=2, backend="ray", on_result=kill_one_busy_worker)
    assert killed, "no busy Ray worker was found to kill"
    assert sorted(seen) == list(range(CONFIG.n_doors))  # every door exactly once
    assert [per_door_bytes(r) for r in results] == [per_door_bytes(r) for r in pool_results]


def _slow_on_first_attempt(marks_and_task: tuple[str, int]) -> tuple[int, int]:
    """Task 2 writes its pid and waits to be killed the first time; a retry finds the mark and goes on."""
    marks, task = marks_and_task
    mark = Path(marks) / f"task{task}"
    if task == 2 and not mark.exists():
        mark.write_text(str(os.getpid()))
        time.sleep(60)
    return task, task * task


def _no_setup() -> None:
    pass


def test_the_generic_helper_retries_a_task_whose_worker_was_killed(local_ray, tmp_path):
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import a test module
    mark = tmp_path / "task2"

    def killer() -> None:
        deadline = time.monotonic() + 60
        while not mark.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        os.kill(int(mark.read_text()), signal.SIGKILL)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        results = list(imap_tasks(_slow_on_first_attempt, [(str(tmp_path), i) for i in range(5)], 2, _no_setup,
                                  backend="ray"))
    finally:
        thread.join()
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert sorted(results) == [(i, i * i) for i in range(5)]


def _slow_unless_first(marks_and_task: tuple[str, int]) -> int:
    """Task 0 answers at once; the others take 20 s in short steps."""
    _, task = marks_and_task
    if task:
        for _ in range(200):
            time.sleep(0.1)
    return task


def test_stopping_early_cancels_the_tasks_in_flight(local_ray, monkeypatch):
    """A consumer that stops after the first result (a cancelled batch job) has every chunk still in
    flight cancelled (Ray's own ray.cancel, watched as it is called), none left for nobody to read."""
    from ray import cloudpickle

    from pipeline.eval.ray_backend import imap_on_ray

    cancelled = []
    real_cancel = ray.cancel
    monkeypatch.setattr(ray, "cancel", lambda ref, **kw: (cancelled.append(ref), real_cancel(ref, **kw))[1])
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        results = imap_on_ray(_slow_unless_first, [("", i) for i in range(6)], _no_setup)
        assert next(results) == 0
        results.close()
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    # 2 CPUs, 2 chunks in flight per CPU: the 4 sent first, less the answered task 0 (that Ray then
    # interrupts the running ones is Ray's part: a running task gets KeyboardInterrupt at its next bytecode)
    assert len(cancelled) == 3 and len(set(cancelled)) == 3


def test_local_means_a_ray_of_our_own_whatever_ray_address_says(monkeypatch):
    from pipeline.eval.ray_backend import ray_session

    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.5:6379")
    assert ray_session().address == "10.0.0.5:6379"  # unset: the environment's cluster, as Ray does
    assert ray_session("local").address is None  # local: started here
    assert ray_session("head:6379").address == "head:6379"


def test_eval_command_on_ray_resumes_a_killed_sweep_without_redoing_doors(local_ray, tmp_path, pool_results):
    common = ["--seed", "11", "--workers", "2", "--width", "320", "--height", "180", "--no-progress", "--detector",
              "prior", "--methods", "refined", "paper", "--clusterers", "dbscan", "--backend", "ray",
              "--chunksize", "2"]
    out = tmp_path / "sweep"
    assert main(["eval", "--n", "4", "--out", str(out), *common]) == 0
    partial = out / "doors.partial.jsonl"
    lines = partial.read_text().splitlines()
    partial.write_text("\n".join(lines[:3]) + "\n" + lines[3][:40])  # as a run killed mid-write leaves it
    assert main(["eval", "--n", "6", "--out", str(out), "--resume", *common]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["meta"]["resumed_doors"] == 3 and report["meta"]["backend"] == "ray"
    indices = []
    for line in partial.read_text().splitlines():
        try:
            indices.append(json.loads(line)["index"])
        except json.JSONDecodeError:
            assert line == lines[3][:40]  # only the torn line is not whole; the next one starts after it
    assert sorted(indices) == list(range(6))  # the 3 kept and the 3 run now: none twice


def test_pool_backend_refuses_an_address():
    with pytest.raises(ValueError, match="address"):
        list(imap_tasks(abs, [1], 1, _no_setup, backend="pool", address="127.0.0.1:6379"))
    with pytest.raises(ValueError, match="backend"):
        list(imap_tasks(abs, [1], 1, _no_setup, backend="dask"))
