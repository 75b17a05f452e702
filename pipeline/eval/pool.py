"""Run a function over tasks in worker processes (or in this one), for the sweeps; or on Ray
(:mod:`pipeline.eval.ray_backend`) with ``backend="ray"``.

Never fork: a parent that has loaded torch or onnxruntime (their thread pools) or MuJoCo would
hang or corrupt forked children; forkserver children come from a clean single-threaded server.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from typing import Any, Callable, Iterable, Iterator

__all__ = ["imap_in_processes", "imap_tasks", "add_backend_arguments", "BACKENDS"]

BACKENDS = ("pool", "ray")


def imap_in_processes(worker: Callable[[Any], Any], tasks: Iterable, workers: int,
                      initializer: Callable[..., None], initargs: tuple = (), chunksize: int = 1) -> Iterator:
    """``worker(task)`` for every task, yielded as each finishes (in any order with a pool).

    With one worker or one task it all runs here, after ``initializer(*initargs)``; otherwise in
    ``min(workers, len(tasks))`` forkserver processes (spawn where forkserver does not exist),
    each initialised once. No tasks: nothing is initialised.
    """
    tasks = list(tasks)
    if not tasks:
        return
    if workers == 1 or len(tasks) == 1:
        initializer(*initargs)
        for task in tasks:
            yield worker(task)
        return
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with mp.get_context(method).Pool(min(workers, len(tasks)), initializer=initializer, initargs=initargs) as pool:
        yield from pool.imap_unordered(worker, tasks, chunksize=chunksize)


def imap_tasks(worker: Callable[[Any], Any], tasks: Iterable, workers: int, initializer: Callable[..., None],
               initargs: tuple = (), chunksize: int = 1, backend: str = "pool", address: str | None = None,
               ship_code: bool = False) -> Iterator:
    """``worker(task)`` for every task, yielded as each finishes, on ``backend``: "pool" (this
    machine's processes, :func:`imap_in_processes`) or "ray" (a local Ray of ``workers`` CPUs, or the
    cluster at ``address``: :func:`pipeline.eval.ray_backend.imap_on_ray`). Same results either way:
    a task's outcome may depend only on the task and the initializer's arguments."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
    if backend == "pool":
        if address:
            raise ValueError("address: only the ray backend joins a cluster (add --backend ray)")
        yield from imap_in_processes(worker, tasks, workers, initializer, initargs, chunksize)
        return
    from pipeline.eval.ray_backend import imap_on_ray

    yield from imap_on_ray(worker, tasks, initializer, initargs, chunksize=chunksize, address=address,
                           workers=workers, ship_code=ship_code)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend pool|ray``, ``--address`` and ``--ship-code`` of the sweeps (docs/distributed.md)."""
    parser.add_argument("--backend", choices=BACKENDS, default="pool",
                        help="pool: processes on this machine (default); ray: a local Ray of --workers CPUs, or "
                             "the cluster at --address")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: the cluster to join, e.g. 10.0.0.5:6379 (what `ray start --head` "
                             "prints; default $RAY_ADDRESS, else a local Ray; 'local': a Ray of this process even "
                             "where $RAY_ADDRESS is set)")
    parser.add_argument("--ship-code", action="store_true",
                        help="with --backend ray: upload this checkout's pipeline package to the workers "
                             "(runtime_env py_modules) instead of using the doorkit installed on each node")
