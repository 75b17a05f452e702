"""Background jobs: a doorkit sub-command (eval, bench, training, ...) in a subprocess, or an in-process
task (verify-blobs; trial and detect-batch, registered by their services), with progress in the database. Progress is read from the command's output:
tqdm bars (``42%|``), ``progress: 0.42`` lines or ``i/n`` counters."""

from __future__ import annotations

import functools
import importlib.util
import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

from sqlalchemy import select, update

from app.core.config import REPO_ROOT
from app.db.models import JobRow
from app.services.pipeline_bridge import Unavailable
from app.services.storage import referenced_blobs

log = logging.getLogger(__name__)

# job kind -> doorkit sub-command (module checked before the job is accepted)
CLI_KINDS = {"eval": "eval", "bench": "bench", "bench-plan": "bench-plan", "train-detector": "train-detector",
             "eval-detector": "eval-detector"}
_KEY = re.compile(r"^[a-z][a-z0-9_-]{0,40}$")
_TQDM = re.compile(r"(\d{1,3})%\|")
_FRACTION = re.compile(r"progress[\"']?\s*[:=]\s*([0-9]*\.?[0-9]+)")
_COUNTER = re.compile(r"\b(\d+)\s*/\s*(\d+)\b")


def now() -> datetime:
    return datetime.now(timezone.utc)


# Options that name files: a client-chosen path would hand any file of the server to torch.load /
# onnxruntime, or let a checkpoint overwrite one. Read only from the shipped weights or earlier jobs'
# folders; written only in a job's folder.
SHIPPED_WEIGHTS_DIR = REPO_ROOT / "pipeline" / "perception" / "detectors" / "weights"
READ_PATH_PARAMS = {"init", "backbone_weights", "weights", "refiner", "onnx", "darknet_cfg", "darknet_weights"}
WRITE_PATH_PARAMS = {"checkpoint"}
PATH_KEYWORDS = {"refiner": {"default", "none"}}


def _confined_path(key: str, text: str, roots: list[Path]) -> str:
    """``text`` resolved (relative to the repository, the job's working folder) when it lies under one of
    ``roots``; ValueError naming ``params.<key>`` otherwise."""
    resolved = (REPO_ROOT / text).resolve()
    if not any(resolved.is_relative_to((REPO_ROOT / root).resolve()) for root in roots):
        where = " or ".join(str(r) for r in roots)
        raise ValueError(f"params.{key}: a job reads and writes files only under {where}, not {text!r}")
    return str(resolved)


def cli_args(kind: str, params: dict, out_dir: Path, jobs_dir: Path | None = None) -> list[str]:
    """``{"n": 100, "json": True}`` -> ``["eval", "--n", "100", "--json"]``; ``out`` is kept under the data dir;
    file options (``init``, ``weights``, ``checkpoint``, ...) only under the shipped weights folder or
    ``jobs_dir`` (the jobs' folders; a checkpoint only there)."""
    args = [CLI_KINDS[kind]]
    job_roots = [jobs_dir] if jobs_dir is not None else []
    for key, value in params.items():
        if not _KEY.match(key):
            raise ValueError(f"params.{key}: option names are lower-case letters, digits, - and _")
        flag = "--" + key.replace("_", "-")
        if isinstance(value, (list, dict)):
            raise ValueError(f"params.{key}: a command option takes one value, not a list or mapping")
        if key == "out":
            value = str(out_dir)  # never a path the client picks
        if isinstance(value, bool):
            if value:
                args.append(flag)
            continue
        text = str(value)
        if text.startswith("-") and not re.fullmatch(r"-\d+(\.\d+)?", text):
            raise ValueError(f"params.{key}: a value may not start with '-'")
        if key in READ_PATH_PARAMS and text not in PATH_KEYWORDS.get(key, ()):
            text = _confined_path(key, text, [SHIPPED_WEIGHTS_DIR, *job_roots])
        elif key in WRITE_PATH_PARAMS:
            if not job_roots:
                raise ValueError(f"params.{key}: a job writes files only in its own folder")
            text = _confined_path(key, text, job_roots)
        args += [flag, text]
    if kind == "train-detector" and "checkpoint" not in params:
        args += ["--checkpoint", str(Path(out_dir).with_name("checkpoint.ckpt"))]  # not the shared checkpoints/
    return args


# job kinds whose command takes --backend pool|ray [--address]
RAY_KINDS = ("eval",)


def with_ray_backend(kind: str, params: dict, ray_address: str | None) -> dict:
    """The job's params with ``backend=ray`` (and the cluster ``address``) added when the service has a
    Ray address (``DOORKIT_RAY_ADDRESS``; ``local``: a Ray started in the job's own process) and the job
    names no backend itself. Unset: the job runs as it asks (default: the process pool)."""
    if not ray_address or kind not in RAY_KINDS or "backend" in params:
        return params
    params = {**params, "backend": "ray"}
    if "address" not in params:  # "local" too: the job's own Ray even where $RAY_ADDRESS is set
        params["address"] = ray_address
    return params


def check_kind_available(kind: str) -> None:
    if kind in CLI_KINDS:
        from pipeline.cli import COMMANDS

        module = COMMANDS[CLI_KINDS[kind]][0]
        if importlib.util.find_spec(module) is None:
            raise Unavailable(f"job kind {kind!r} needs {module}, which is not available in this build")


def parse_progress(text: str) -> float | None:
    for pattern, fn in ((_TQDM, lambda m: int(m.group(1)) / 100.0), (_FRACTION, lambda m: float(m.group(1))),
                        (_COUNTER, lambda m: int(m.group(1)) / max(int(m.group(2)), 1))):
        matches = list(pattern.finditer(text))
        if matches:
            return max(0.0, min(1.0, fn(matches[-1])))
    return None


class JobRunner:
    """Runs the queued jobs of the database, ``workers`` at once in this process.

    Jobs are claimed from the table, never handed over in memory: a claimer thread takes the oldest
    queued job while a slot is free (``SELECT ... FOR UPDATE SKIP LOCKED`` on PostgreSQL, so two
    service workers never take the same one) and marks it running with this worker's id. It wakes
    when a job is submitted here or announced by another worker over the bus, and every
    ``POLL_S`` regardless. A running job whose worker is gone (``WorkerRegistry.is_alive``) is queued
    again, up to ``MAX_ATTEMPTS`` starts, then failed; a cancel reaches the worker running it through
    the job's ``cancel_requested`` (and the bus, to be quick).
    """

    POLL_S = 2.0
    MAX_ATTEMPTS = 3

    def __init__(self, session_factory, blobs, data_dir: Path, workers: int, registry=None,
                 ray_address: str | None = None):
        self.session_factory, self.blobs, self.registry = session_factory, blobs, registry
        self.worker_id = registry.id if registry is not None else None
        self.jobs_dir = Path(data_dir) / "jobs"
        self.jobs_dir.mkdir(parents=True, exist_ok=True)
        self.slots, self.ray_address = workers, ray_address
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="doorkit-job")
        self.bus = None  # set by the container when the workers share a PostgreSQL
        self._procs: dict[int, subprocess.Popen] = {}
        self._cancelled: set[int] = set()
        self._running: set[int] = set()  # claimed by this worker and not finished
        self._in_process: set[int] = set()  # registered tasks running now (cancelled by flag, not signal)
        self._tasks: dict[str, tuple] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._claimer = threading.Thread(target=self._claim_loop, name="doorkit-job-claim", daemon=True)

    def register(self, kind: str, task, on_abort=None) -> None:
        """An in-process job kind: ``task(job_id, params, progress, cancelled) -> (status, message, result)``
        runs in a worker thread; ``progress(fraction)`` stores progress (at most every 0.5 s),
        ``cancelled()`` says whether to stop. ``on_abort(job_id, params, status, message)`` hears of a job
        that did not run to the task's own end: cancelled before it started, or the task raised."""
        self._tasks[kind] = (task, on_abort)

    def _abort(self, kind: str, job_id: int, params: dict, status: str, message: str) -> None:
        on_abort = self._tasks.get(kind, (None, None))[1]
        if on_abort is not None:
            try:
                on_abort(job_id, params, status, message)
            except Exception:  # noqa: BLE001 — the job's own end is what gets recorded
                log.exception("job %s: telling the %s task it ended failed", job_id, kind)

    def start(self) -> "JobRunner":
        self._claimer.start()
        return self

    def recover(self) -> int:
        """Running jobs whose worker is gone: queued again (or failed after MAX_ATTEMPTS starts, or
        cancelled if that was asked). Returns how many were taken back."""
        with self.session_factory() as s:
            orphans = [(r.id, r.worker_id, r.attempts, r.cancel_requested, r.kind, dict(r.params or {}))
                       for r in s.scalars(select(JobRow).where(JobRow.status == "running"))
                       if r.worker_id != self.worker_id or r.worker_id is None]
        taken = 0
        for job_id, worker_id, attempts, cancel, kind, params in orphans:
            if self.registry is not None and self.registry.is_alive(worker_id):
                continue
            gone = f"worker {worker_id} stopped during the job"
            if cancel or attempts >= self.MAX_ATTEMPTS:
                status = "cancelled" if cancel else "failed"
                message = "cancelled by request" if cancel else f"{gone}, {attempts} times; not retried"
                values = {"status": status, "message": message, "finished_at": now()}
            else:
                status, message = "queued", f"{gone}; queued again (start {attempts + 1} of {self.MAX_ATTEMPTS})"
                values = {"status": status, "message": message, "worker_id": None}
            with self.session_factory() as s:  # conditional: of two workers recovering it, one wins
                res = s.execute(update(JobRow).where(JobRow.id == job_id, JobRow.status == "running",
                                                     JobRow.worker_id.is_(worker_id) if worker_id is None
                                                     else JobRow.worker_id == worker_id).values(**values))
                s.commit()
            if res.rowcount:
                taken += 1
                log.warning("job %s: %s", job_id, message)
                if status != "queued":
                    self._abort(kind, job_id, params, status, message)
        if taken:
            self.wake()
        return taken

    def submit(self, job_id: int) -> None:
        """A job was queued (committed): claim it here or on any worker with a free slot."""
        self.wake()
        if self.bus is not None:
            self.bus.send_control({"op": "jobs", "job_id": job_id})

    def wake(self) -> None:
        self._wake.set()

    def on_control(self, message: dict) -> None:
        """The bus's control messages: a job queued elsewhere, a job to cancel (if it runs here)."""
        if message.get("op") == "jobs":
            self.wake()
        elif message.get("op") == "cancel" and isinstance(message.get("job_id"), int):
            self._cancel_here(message["job_id"])

    def cancel(self, job_id: int) -> None:
        """Cancel a queued job at once, or ask the worker running it (here or elsewhere) to stop it."""
        with self.session_factory() as s:
            s.execute(update(JobRow).where(JobRow.id == job_id).values(cancel_requested=True))
            res = s.execute(update(JobRow).where(JobRow.id == job_id, JobRow.status == "queued")
                            .values(status="cancelled", message="cancelled before it started", finished_at=now()))
            s.commit()
            job = s.get(JobRow, job_id)
            kind, params = job.kind, dict(job.params or {})
        if res.rowcount:
            self._abort(kind, job_id, params, "cancelled", "cancelled before it started")
            return
        self._cancel_here(job_id)
        if self.bus is not None:
            self.bus.send_control({"op": "cancel", "job_id": job_id})

    def _cancel_here(self, job_id: int) -> None:
        with self._lock:
            if job_id not in self._running:
                return
            self._cancelled.add(job_id)
            proc = self._procs.get(job_id)
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)

    def shutdown(self) -> None:
        self._stop.set()
        self._wake.set()
        with self._lock:
            procs = list(self._procs.values())
            self._cancelled.update(self._procs)
            self._cancelled.update(self._in_process)
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        self.pool.shutdown(wait=False, cancel_futures=True)
        if self._claimer.is_alive():
            self._claimer.join(timeout=5.0)

    # ---------------------------------------------------------------- internals
    def _set(self, job_id: int, **values) -> None:
        with self.session_factory() as s:
            s.execute(update(JobRow).where(JobRow.id == job_id).values(**values))
            s.commit()

    def _claim_loop(self) -> None:
        last_recover = 0.0
        while not self._stop.is_set():
            self._wake.wait(self.POLL_S)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                if time.monotonic() - last_recover >= self.POLL_S:
                    last_recover = time.monotonic()
                    self.recover()
                    self._check_cancel_requests()
                while len(self._running) < self.slots and not self._stop.is_set():
                    job_id = self._claim_one()
                    if job_id is None:
                        break
                    self.pool.submit(self._run, job_id)
            except Exception:  # noqa: BLE001 - the database away for a moment: try again at the next poll
                log.exception("job claimer: claiming failed")

    def _claim_one(self) -> int | None:
        """The oldest queued job, now running here; None when there is none (or all are being claimed)."""
        with self.session_factory() as s:
            q = (select(JobRow).where(JobRow.status == "queued").order_by(JobRow.id).limit(1)
                 .with_for_update(skip_locked=True))
            row = s.scalars(q).first()
            if row is None:
                return None
            row.status, row.worker_id, row.attempts = "running", self.worker_id, (row.attempts or 0) + 1
            if row.started_at is None:
                row.started_at = now()
            job_id = row.id
            with self._lock:
                self._running.add(job_id)
            s.commit()
        return job_id

    def _check_cancel_requests(self) -> None:
        """Cancels asked while the bus was away reach their jobs within a poll."""
        with self._lock:
            mine = list(self._running)
        if not mine:
            return
        with self.session_factory() as s:
            asked = list(s.scalars(select(JobRow.id).where(JobRow.id.in_(mine), JobRow.cancel_requested.is_(True))))
        for job_id in asked:
            if job_id not in self._cancelled:
                self._cancel_here(job_id)

    def _run(self, job_id: int) -> None:
        try:
            self._run_claimed(job_id)
        finally:
            with self._lock:
                self._running.discard(job_id)
                self._cancelled.discard(job_id)
            self.wake()  # a slot is free

    def _run_claimed(self, job_id: int) -> None:
        with self.session_factory() as s:
            job = s.get(JobRow, job_id)
            kind, params = job.kind, dict(job.params)
        try:
            if kind == "verify-blobs":
                status, message, result = self._verify_blobs(job_id)
            elif kind in self._tasks:
                status, message, result = self._run_task(job_id, kind, params)
            else:
                status, message, result = self._run_cli(job_id, kind, params)
        except Exception as exc:  # a job failing must be recorded, never crash the runner
            log.exception("job %s failed", job_id)
            status, message, result = "failed", f"{type(exc).__name__}: {exc}", None
            self._abort(kind, job_id, params, status, message)
        if job_id in self._cancelled and status != "succeeded":
            with self.session_factory() as s:
                asked = bool(s.get(JobRow, job_id).cancel_requested)
            if self._stop.is_set() and not asked:  # this worker is stopping: another one runs the job
                self._set(job_id, status="queued", worker_id=None, progress=0.0,
                          message="the worker running it stopped; queued again")
                return
            status, message = "cancelled", "cancelled by request"
        values = {"status": status, "message": message[-4000:], "result": result, "finished_at": now()}
        if status == "succeeded":
            values["progress"] = 1.0
        self._set(job_id, **values)

    def _run_task(self, job_id: int, kind: str, params: dict):
        last = [0.0]

        def progress(fraction: float) -> None:
            if time.monotonic() - last[0] >= 0.5:
                last[0] = time.monotonic()
                self._set(job_id, progress=max(0.0, min(1.0, float(fraction))))

        with self._lock:
            self._in_process.add(job_id)
        try:
            return self._tasks[kind][0](job_id, params, progress, lambda: job_id in self._cancelled)
        finally:
            with self._lock:
                self._in_process.discard(job_id)

    def _run_cli(self, job_id: int, kind: str, params: dict):
        out_dir = self.jobs_dir / str(job_id)
        out_dir.mkdir(parents=True, exist_ok=True)
        args = cli_args(kind, with_ray_backend(kind, params, self.ray_address), out_dir / "out", self.jobs_dir)
        log_path = out_dir / "stderr.log"
        with open(out_dir / "stdout.log", "wb") as stdout, open(log_path, "wb") as stderr:
            proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], cwd=REPO_ROOT, stdout=stdout,
                                    stderr=stderr, stdin=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=functools.partial(_die_with_parent, os.getpid()))
            with self._lock:
                self._procs[job_id] = proc
            last = None
            while proc.poll() is None:
                if self._stop.is_set() or job_id in self._cancelled:
                    # a shutdown or cancel may land between the claim and this Popen: it must still
                    # stop the child (SIGTERM again is harmless)
                    os.killpg(proc.pid, signal.SIGTERM)
                    try:
                        proc.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        os.killpg(proc.pid, signal.SIGKILL)
                        proc.wait()
                    break
                time.sleep(0.5)
                tail = _tail(log_path) + _tail(out_dir / "stdout.log")
                progress = parse_progress(tail)
                if progress is not None and progress != last:
                    self._set(job_id, progress=progress)
                    last = progress
            with self._lock:
                self._procs.pop(job_id, None)
        stdout_text = (out_dir / "stdout.log").read_text(errors="replace")
        result = _last_json(stdout_text)
        if result is None:
            result = {"stdout_tail": stdout_text[-2000:]}
        result["command"] = ["doorkit", *args]
        if proc.returncode == 0:
            return "succeeded", "done", result
        return "failed", f"exit status {proc.returncode}: {_tail(log_path, 2000)}", result

    def _verify_blobs(self, job_id: int):
        with self.session_factory() as s:
            refs = sorted(referenced_blobs(s))
        bad, missing = [], []
        for i, (sha, ext) in enumerate(refs):
            if job_id in self._cancelled:
                break
            if not self.blobs.exists(sha, ext):
                missing.append(f"{sha}.{ext}")
            elif not self.blobs.verify(sha, ext):
                bad.append(f"{sha}.{ext}")
            if i % 10 == 0:
                self._set(job_id, progress=(i + 1) / len(refs))
        result = {"checked": len(refs), "corrupt": bad, "missing": missing}
        ok = not bad and not missing
        return ("succeeded" if ok else "failed"), ("all blobs match their hashes" if ok else
                                                   f"{len(bad)} corrupt, {len(missing)} missing"), result


def _load_libc():
    """libc, loaded here in the parent: a forked child of this threaded process may not import or dlopen."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc if hasattr(libc, "prctl") else None
    except (OSError, AttributeError):
        return None


_LIBC = _load_libc() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """In a job's child, before it runs: SIGTERM when the thread that started it (it waits on the child
    for as long as the job runs) or its worker dies, even by SIGKILL, so a job queued again after its
    worker died never runs twice at once. Linux only; elsewhere the child outlives its worker."""
    if _LIBC is None:
        return
    _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() != parent_pid:  # the worker died between fork and prctl: nobody would signal us
        os._exit(1)


def _tail(path: Path, n: int = 4000) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - n))
            return f.read().decode(errors="replace")
    except FileNotFoundError:
        return ""


def _last_json(text: str) -> dict | None:
    stripped = text.strip()
    if stripped.startswith("{"):
        try:
            value = json.loads(stripped)
            if isinstance(value, dict):
                return value
        except json.JSONDecodeError:
            pass
    for line in reversed(stripped.splitlines()):
        line = line.strip()
        if line.startswith("{") and line.endswith("}"):
            try:
                value = json.loads(line)
                if isinstance(value, dict):
                    return value
            except json.JSONDecodeError:
                continue
    return None
