"""Run a function over tasks on Ray: a local Ray started in this process, or a cluster by address.

The same contract as :func:`pipeline.eval.pool.imap_in_processes`: ``worker(task)`` for every task,
yielded as each finishes, every worker process initialised once with ``initializer(*initargs)``
before its first task. Tasks go out in chunks of ``chunksize``; a chunk's results come back together,
so a worker that dies mid-chunk (killed, out of memory, its node lost) has the whole chunk run again
elsewhere by Ray (``max_retries``) and none of its results is yielded twice or lost.

What is shipped to the workers: the worker and initializer as references to their modules (they are
imported there, so the doorkit code must be installed on every node, or shipped with
``ship_code=True``, which uploads the ``pipeline`` package through Ray's ``runtime_env``), the
initializer's arguments once per run (through the object store), and each chunk of tasks. Results
come back as the worker returns them. Nothing else travels: data sets, weights and third-party
packages are read from each node's own installation.
"""

from __future__ import annotations

import itertools
import os
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

__all__ = ["imap_on_ray", "ray_session", "RAY_ADDRESS_ENV", "LOCAL"]

# the environment variable a Ray cluster's address is read from when none is given (Ray's own)
RAY_ADDRESS_ENV = "RAY_ADDRESS"
LOCAL = "local"  # the address that means: start a Ray in this process, whatever $RAY_ADDRESS says
# tasks per CPU kept in flight: enough that a worker never waits for the driver, few enough that a
# 10,000-door sweep does not sit in the object store at once
_IN_FLIGHT_PER_CPU = 2
_MAX_RETRIES = 3

_NO_TASK = object()

# per-worker-process state: which run this process was initialised for
_INITIALISED: dict[str, Any] = {}


def _import_ray():
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - ray is a dependency of doorkit
        raise ValueError(f"backend: 'ray' needs the ray package ({exc})") from None
    return ray


class ray_session:
    """``with ray_session(address, num_cpus):`` — connect to Ray for the block.

    An already initialised Ray (a test's, a caller's) is used as it is and left running. Otherwise
    ``address`` (or ``$RAY_ADDRESS``) joins that cluster; with neither, a local Ray of ``num_cpus``
    CPUs is started in this process and shut down at the end of the block.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, ship_code: bool = False):
        # "local": a Ray of this process's own even where $RAY_ADDRESS names a cluster
        self.address = None if address == LOCAL else (address or os.environ.get(RAY_ADDRESS_ENV) or None)
        self.num_cpus, self.ship_code = num_cpus, ship_code
        self._started = False

    def __enter__(self):
        ray = _import_ray()
        if ray.is_initialized():
            return ray
        runtime_env = None
        if self.ship_code:
            import pipeline

            runtime_env = {"py_modules": [str(Path(pipeline.__file__).parent)]}
        if self.address:
            try:
                ray.init(address=self.address, runtime_env=runtime_env, log_to_driver=False)
            except ConnectionError as exc:
                raise ValueError(f"address: no Ray cluster reachable at {self.address!r} ({exc})") from None
        else:
            # address="local": start one, never attach to a cluster `ray start` left on this machine
            ray.init(address="local", num_cpus=self.num_cpus, include_dashboard=False, log_to_driver=False,
                     runtime_env=runtime_env, object_store_memory=256 * 2**20)
        self._started = True
        return ray

    def __exit__(self, *exc) -> None:
        if self._started:
            _import_ray().shutdown()


def _chunks(tasks: Iterator, size: int) -> Iterator[list]:
    """Lists of ``size`` tasks (the last one shorter), taken from ``tasks`` only as each is asked for."""
    while chunk := list(itertools.islice(tasks, size)):
        yield chunk


def _run_chunk(run_key: str, setup: tuple, worker: Callable[[Any], Any], chunk: list) -> list:
    """In a Ray worker: initialise this process for the run once, then ``worker`` over the chunk."""
    if _INITIALISED.get("run") != run_key:
        initializer, initargs = setup
        initializer(*initargs)
        _INITIALISED["run"] = run_key
    return [worker(task) for task in chunk]


def imap_on_ray(worker: Callable[[Any], Any], tasks: Iterable, initializer: Callable[..., None],
                initargs: tuple = (), chunksize: int = 1, address: str | None = None, workers: int | None = None,
                ship_code: bool = False, max_retries: int = _MAX_RETRIES) -> Iterator:
    """``worker(task)`` for every task on Ray, yielded as each chunk finishes (in any order).

    ``workers``: CPUs of the local Ray this starts (ignored on a cluster, which has its own);
    ``address``: a cluster (``ray start --head`` prints it; default ``$RAY_ADDRESS``, else local).
    ``tasks`` is read a chunk at a time, as a chunk can be sent: a task may be large (the service's
    batch detection ships each capture's bytes), so only the chunks in flight are held at once.
    No tasks: Ray is not started.
    """
    pending = iter(tasks)
    first = next(pending, _NO_TASK)
    if first is _NO_TASK:
        return
    if chunksize < 1:
        raise ValueError(f"chunksize: must be >= 1, got {chunksize}")
    with ray_session(address, workers, ship_code) as ray:
        remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_run_chunk)
        setup = ray.put((initializer, initargs))
        run_key = uuid.uuid4().hex
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        waiting = _chunks(itertools.chain([first], pending), chunksize)  # first chunks first
        in_flight: list = []
        try:
            while True:
                while len(in_flight) < _IN_FLIGHT_PER_CPU * cpus and (chunk := next(waiting, None)) is not None:
                    in_flight.append(remote.remote(run_key, setup, worker, chunk))
                if not in_flight:
                    return
                done, in_flight = ray.wait(in_flight, num_returns=1)
                yield from ray.get(done[0])
        finally:  # the caller stopped early (a cancelled job) or failed: nobody will read the chunks in flight
            for ref in in_flight:
                ray.cancel(ref, recursive=False)
