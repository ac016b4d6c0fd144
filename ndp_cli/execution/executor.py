"""Executors for independent stage tasks: ``local`` (process pool) and ``ray``.

A task function is a plain stage function ``fn(out_dir: Path, **kwargs) -> dict``
that writes its artifact into ``out_dir`` and returns a JSON-serializable
summary. The executor calls it through :func:`run_task`, which stages the
artifact beside its final place and renames it in, together with a
``task.json`` holding the inputs hash and the summary, so a re-run can skip a
finished task and an interrupted one leaves nothing half-written.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import importlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from ndp_cli.artifacts import atomic_path, sha256_file
from ndp_cli.errors import MissingExtraError, NdpError

TASK_RECORD = "task.json"
ProgressCallback = Callable[["TaskResult"], None]


class ExecutionError(NdpError):
    """An executor could not be set up (bad address, missing extra)."""


@dataclasses.dataclass(frozen=True)
class Task:
    """One stage call: ``fn`` is ``"package.module:function"``; ``kwargs`` are JSON-serializable."""

    key: str
    fn: str
    kwargs: Mapping[str, Any]
    artifact_dir: Path

    @property
    def inputs_hash(self) -> str:
        """Hash of the function, its arguments and the content of any input files they name."""
        digest = hashlib.sha256(self.fn.encode())
        digest.update(json.dumps(self.kwargs, sort_keys=True, default=str).encode())
        for name in sorted(self.kwargs):
            value = self.kwargs[name]
            if isinstance(value, (str, Path)) and len(str(value)) < 4096 and Path(value).exists():
                digest.update(f"{name}={sha256_file(value)}".encode())
        return digest.hexdigest()


@dataclasses.dataclass(frozen=True)
class TaskResult:
    key: str
    status: str  # "done" | "skipped" | "failed"
    value: Mapping[str, Any]
    attempts: int
    wall_s: float
    error: str = ""
    worker: str = ""


def _resolve(fn: str) -> Callable[..., Mapping[str, Any]]:
    module, _, name = fn.partition(":")
    return getattr(importlib.import_module(module), name)


def finished_record(task: Task) -> Mapping[str, Any] | None:
    """The task's record when its artifact exists with the same inputs hash, else None.

    A result that says it is incomplete (``"complete": false``, e.g. training stopped by a wall cap) is
    not finished: a re-run does it again rather than keep what it could not reproduce.
    """
    record = Path(task.artifact_dir) / TASK_RECORD
    try:
        data = json.loads(record.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("inputs_hash") != task.inputs_hash:
        return None
    value = data.get("value")
    if isinstance(value, Mapping) and value.get("complete") is False:
        return None
    return data


class TaskAbandoned(RuntimeError):
    """The job that asked for a task is gone (its parent process or its folder): the result is not written."""


# Set in pool workers (see _init_worker): the pid of the process whose job they serve.
_job_parent: int | None = None


def _check_job(task: Task) -> None:
    """In a pool worker: refuse to write for a job whose parent process or folder has gone."""
    if _job_parent is None:
        return
    from ndp_cli.execution.lifetime import parent_alive

    if not parent_alive(_job_parent):
        raise TaskAbandoned(f"{task.key}: the process that asked for it (pid {_job_parent}) is gone")
    if not Path(task.artifact_dir).parent.is_dir():
        raise TaskAbandoned(f"{task.key}: its job folder {Path(task.artifact_dir).parent} is gone")


def run_task(task: Task, attempt: int = 1) -> dict[str, Any]:
    """Run one task in this process and write its artifact atomically; returns its record."""
    start = time.perf_counter()
    _check_job(task)
    with atomic_path(task.artifact_dir) as staging:
        staging.mkdir(parents=True)
        value = dict(_resolve(task.fn)(out_dir=staging, **task.kwargs) or {})
        record = {
            "key": task.key,
            "fn": task.fn,
            "kwargs": dict(task.kwargs),
            "inputs_hash": task.inputs_hash,
            "value": value,
            "wall_s": time.perf_counter() - start,
            "worker": f"{os.uname().nodename}:{os.getpid()}",
            "attempts": attempt,
        }
        (staging / TASK_RECORD).write_text(json.dumps(record, indent=2, sort_keys=True, default=str))
        _check_job(task)  # the last moment before the rename: never into a folder whose job is gone
    return record


class Executor(Protocol):
    def run(self, tasks: Sequence[Task], progress: ProgressCallback | None = None) -> list[TaskResult]: ...


def _skip_finished(tasks: Sequence[Task], progress: ProgressCallback | None) -> tuple[list[TaskResult], list[Task]]:
    done, todo = [], []
    for task in tasks:
        record = finished_record(task)
        if record is None:
            todo.append(task)
            continue
        result = TaskResult(task.key, "skipped", record.get("value", {}), 0, 0.0, worker=record.get("worker", ""))
        done.append(result)
        if progress:
            progress(result)
    return done, todo


def _ordered(tasks: Sequence[Task], results: list[TaskResult]) -> list[TaskResult]:
    by_key = {r.key: r for r in results}
    return [by_key[t.key] for t in tasks]


def _error_line(exc: BaseException) -> str:
    """The first line of the exception's message, or its type when it has none."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker(threads: int, parent_pid: int) -> None:
    """Pool initializer: the worker dies with its parent, and its BLAS and OpenMP get their share of the cores.

    (The thread variables are set before numpy loads.)
    """
    global _job_parent
    from ndp_cli import numerics
    from ndp_cli.execution.lifetime import die_with_parent

    die_with_parent(parent_pid)
    _job_parent = parent_pid
    for name in _THREAD_VARIABLES:
        os.environ[name] = "1" if numerics.deterministic() else str(threads)  # the mode's one thread stays


def _make_job_folders(tasks: Sequence[Task]) -> None:
    """Create the folders the tasks write into, so that a worker can tell a job whose folder has gone."""
    for task in tasks:
        Path(task.artifact_dir).parent.mkdir(parents=True, exist_ok=True)


class _Attempts:
    """Retry bookkeeping shared by the executors: each task gets ``1 + retries`` tries."""

    def __init__(self, tasks: Sequence[Task], retries: int, results: list[TaskResult],
                 progress: ProgressCallback | None):
        self.retries, self.results, self.progress = retries, results, progress
        self.tries = {t.key: 0 for t in tasks}
        self.started = {t.key: time.perf_counter() for t in tasks}

    def next_try(self, task: Task) -> int:
        self.tries[task.key] += 1
        return self.tries[task.key]

    def done(self, task: Task, record: Mapping[str, Any]) -> None:
        self._emit(TaskResult(task.key, "done", record["value"], record["attempts"],
                              time.perf_counter() - self.started[task.key], worker=record["worker"]))

    def failed(self, task: Task, exc: BaseException) -> bool:
        """Record a failed try; True when the task should be tried again."""
        if self.tries[task.key] <= self.retries:
            return True
        self._emit(TaskResult(task.key, "failed", {}, self.tries[task.key],
                              time.perf_counter() - self.started[task.key], error=_error_line(exc)))
        return False

    def _emit(self, result: TaskResult) -> None:
        self.results.append(result)
        if self.progress:
            self.progress(result)


@dataclasses.dataclass(frozen=True)
class LocalExecutor:
    """A process pool on this machine (one worker: in this process).

    A task that raises, or whose worker process dies, is tried again up to
    ``retries`` times; a dead worker takes the tasks running beside it down too,
    and those are tried again as well. Workers die with this process
    (:mod:`ndp_cli.execution.lifetime`) and never write for a job that is gone.
    """

    workers: int = max(1, os.cpu_count() or 1)
    retries: int = 2
    in_process: bool | None = None  # None: in this process when workers == 1

    def run(self, tasks: Sequence[Task], progress: ProgressCallback | None = None) -> list[TaskResult]:
        results, todo = _skip_finished(tasks, progress)
        book = _Attempts(todo, self.retries, results, progress)
        _make_job_folders(todo)
        if self.in_process or (self.in_process is None and self.workers <= 1):
            for task in todo:
                while True:
                    try:
                        book.done(task, run_task(task, book.next_try(task)))
                        break
                    except Exception as exc:  # noqa: BLE001 - recorded, not raised
                        if not book.failed(task, exc):
                            break
            return _ordered(tasks, results)
        import multiprocessing

        # spawn: workers start clean (no inherited threads of torch or BLAS in a forked child).
        context = multiprocessing.get_context("spawn")
        pending = list(todo)
        while pending:
            retry: list[Task] = []
            n = min(self.workers, len(pending))
            share = max(1, (os.cpu_count() or 1) // n)
            with cf.ProcessPoolExecutor(max_workers=n, mp_context=context, initializer=_init_worker,
                                        initargs=(share, os.getpid())) as pool:
                futures = {pool.submit(run_task, t, book.next_try(t)): t for t in pending}
                for future in cf.as_completed(futures):
                    task = futures[future]
                    try:
                        book.done(task, future.result())
                    except Exception as exc:  # noqa: BLE001 - recorded, not raised
                        if book.failed(task, exc):
                            retry.append(task)
            pending = retry
        return _ordered(tasks, results)


class TaskPool:
    """A local process pool kept open across submissions: :meth:`submit` hands tasks to the workers at once and
    returns; :meth:`Submitted.results` waits for them, in the tasks' order. Stages that wait on nothing can so run
    beside the stages of a chain that do. A context manager; the workers start in :meth:`__enter__` (a worker dies
    with the thread that started it), and leaving it cancels what has not started and waits for the rest.

    A task that raises, or whose worker dies, is tried again in this process, up to ``retries`` times in all.
    """

    def __init__(self, workers: int, retries: int = 2):
        self.workers = max(1, int(workers))
        self.retries = retries
        self._pool: cf.ProcessPoolExecutor | None = None

    def __enter__(self) -> TaskPool:
        import multiprocessing

        share = max(1, (os.cpu_count() or 1) // self.workers)
        self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_init_worker, initargs=(share, os.getpid()))
        warm = [self._pool.submit(os.getpid) for _ in range(self.workers)]  # every worker starts from this thread
        spawn = getattr(self._pool, "_adjust_process_count", None)
        processes = getattr(self._pool, "_processes", None)
        while spawn is not None and processes is not None and len(processes) < self.workers:
            spawn()
        cf.wait(warm)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def submit(self, tasks: Sequence[Task]) -> Submitted:
        """Start ``tasks`` (those with a finished artifact are skipped) and return at once."""
        if self._pool is None:
            raise ExecutionError("the task pool is not open", field="executor")
        skipped, todo = _skip_finished(tasks, None)
        _make_job_folders(todo)
        return Submitted(self, list(tasks), skipped, {t.key: self._pool.submit(run_task, t, 1) for t in todo})

    def run(self, tasks: Sequence[Task], progress: ProgressCallback | None = None) -> list[TaskResult]:
        return self.submit(tasks).results(progress)


class Submitted:
    """Tasks handed to a :class:`TaskPool`; :meth:`results` collects them."""

    def __init__(self, pool: TaskPool, tasks: list[Task], skipped: list[TaskResult],
                 futures: dict[str, cf.Future]):
        self.pool, self.tasks, self.skipped, self.futures = pool, tasks, skipped, futures

    def results(self, progress: ProgressCallback | None = None) -> list[TaskResult]:
        """Wait for every task (retrying failures in this process); the results in the tasks' order."""
        results = list(self.skipped)
        for r in results:
            if progress:
                progress(r)
        todo = [t for t in self.tasks if t.key in self.futures]
        book = _Attempts(todo, self.pool.retries, results, progress)
        for task in todo:
            book.next_try(task)
            try:
                book.done(task, self.futures[task.key].result())
                continue
            except Exception as exc:  # noqa: BLE001 - recorded, not raised
                again = book.failed(task, exc)
            while again:
                try:
                    book.done(task, run_task(task, book.next_try(task)))
                    break
                except Exception as exc:  # noqa: BLE001
                    again = book.failed(task, exc)
        return _ordered(self.tasks, results)


@dataclasses.dataclass(frozen=True)
class RayExecutor:
    """Tasks as Ray remote functions: attach to ``address`` or start a local Ray instance.

    A task that raises, or whose worker dies, is submitted again up to ``retries`` times.
    """

    address: str | None = None
    retries: int = 2
    workers: int | None = None  # CPUs for a local instance; ignored when attaching

    def _init(self) -> Any:
        try:
            import ray
        except ImportError as exc:
            raise MissingExtraError("the ray executor needs Ray: pip install -e '.[ray]'", field="--executor") from exc
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "ignore_reinit_error": True,
                "logging_level": "ERROR",
                "log_to_driver": False,
                "include_dashboard": False,
            }
            if self.address:
                kwargs["address"] = self.address
            elif self.workers:
                kwargs["num_cpus"] = self.workers
            try:
                ray.init(**kwargs)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise ExecutionError(
                    f"cannot attach to Ray at {self.address!r}: {_error_line(exc)}", field="--ray-address"
                ) from exc
        return ray

    def run(self, tasks: Sequence[Task], progress: ProgressCallback | None = None) -> list[TaskResult]:
        results, todo = _skip_finished(tasks, progress)
        if not todo:
            return _ordered(tasks, results)
        ray = self._init()
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        book = _Attempts(todo, self.retries, results, progress)
        refs = {remote.remote(t, book.next_try(t)): t for t in todo}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            task = refs.pop(ready[0])
            try:
                book.done(task, ray.get(ready[0]))
            except Exception as exc:  # noqa: BLE001 - a task error or a dead worker; recorded, not raised
                if book.failed(task, getattr(exc, "cause", None) or exc):
                    refs[remote.remote(task, book.next_try(task))] = task
        return _ordered(tasks, results)


def make_executor(name: str, workers: int | None = None, ray_address: str | None = None, retries: int = 2,
                  fresh_processes: bool = False) -> Executor:
    """``local`` (default) or ``ray``; the CLI's ``--executor`` option maps here.

    ``fresh_processes``: a local executor runs even a single worker's tasks in a new process, never in this one.
    """
    if name == "local":
        return LocalExecutor(workers=workers or max(1, os.cpu_count() or 1), retries=retries,
                             in_process=False if fresh_processes else None)
    if name == "ray":
        return RayExecutor(address=ray_address, retries=retries, workers=workers)
    raise ExecutionError(f"unknown executor {name!r}; expected 'local' or 'ray'", field="--executor")
