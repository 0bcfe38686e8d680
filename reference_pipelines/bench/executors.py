"""Where a bench's jobs run: ``local`` processes, Slurm through submitit, or Ray (``--executor``).

Every executor runs a list of picklable jobs with one function (:func:`~.jobs.run_job`) and says, per job,
whether it finished. :func:`run_jobs` resubmits the failed ones (a killed process, a lost node, a pre-empted
job that did not requeue itself) up to ``retries`` times; errors of the bench's own checks
(:class:`~v2g.errors.V2GError`, e.g. a cache-key mismatch) are not retried. The jobs are idempotent, so a
resubmission never redoes a finished run, and nothing but the run folders is shared: the driver waits, then
builds the report from the finished runs.

- :class:`LocalExecutor`: this process (``jobs=1``) or a pool of ``jobs`` spawned processes, each with
  ``threads`` torch threads (default: the CPUs divided among the processes).
- :class:`SubmititExecutor`: a Slurm job array through submitit (``cluster="local"``: submitit's local
  executor, separate processes on this machine, for tests). On pre-emption or time-out submitit requeues the
  same call (:meth:`_Requeue.checkpoint`).
- :class:`RayExecutor`: Ray tasks on a running cluster (``address``) or a local runtime; Ray itself retries a
  task whose worker died (``max_retries``).

The engines are optional extras: ``pip install 'v2g[slurm]'`` (submitit) and ``'v2g[ray]'``.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from v2g.errors import ConfigError, MissingDependencyError, V2GError

from .runner import Progress

__all__ = [
    "EXECUTORS",
    "BenchJobsFailed",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "SubmititExecutor",
    "run_chunk",
    "run_jobs",
]

EXECUTORS = ("local", "slurm", "ray")

Outcome = tuple[bool, Any]
"""``(True, value)`` for a finished job, ``(False, exception or error text)`` for a failed one."""


class Executor(Protocol):
    """Runs ``fn`` on every job of a batch and reports each outcome, in order."""

    name: str

    def run_batch(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Outcome]: ...


class BenchJobsFailed(V2GError, RuntimeError):
    """Some bench jobs failed after their retries; the finished ones are kept (rerun the bench to resume)."""

    def __init__(self, failures: dict[str, str]) -> None:
        self.failures = failures
        lines = "\n".join(f"  {k}: {v}" for k, v in failures.items())
        super().__init__(
            f"bench: {len(failures)} job(s) failed:\n{lines}\nThe finished runs are kept: rerun the same command "
            "to retry only the failed ones, or --report-only for a report of what has finished."
        )


def _short(err: Any) -> str:
    """One line for an error (a remote traceback's last line)."""
    text = f"{type(err).__name__}: {err}" if isinstance(err, BaseException) else str(err)
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if len(lines) > 3 else " ".join(lines)


def run_chunk(fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Outcome]:
    """``fn`` on each job of a chunk, one after the other in one process; each job's outcome (its error caught,
    so one failing job does not take the chunk's others down)."""
    out: list[Outcome] = []
    for j in jobs:
        try:
            out.append((True, fn(j)))
        except Exception as e:  # noqa: BLE001 - one job's failure is its outcome; the chunk goes on
            out.append((False, e))
    return out


def run_jobs(
    executor: Executor,
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    *,
    retries: int = 2,
    per_task: int = 1,
    label: Callable[[Any], str] = lambda j: str(getattr(j, "label", j)),
    progress: Progress | None = None,
) -> list[Any]:
    """Run ``fn`` on every job through ``executor``, resubmitting failed jobs up to ``retries`` times.

    Args:
        executor: where the tasks run.
        fn: the job function (picklable, e.g. :func:`~.jobs.run_job`).
        jobs: the jobs.
        retries: resubmissions of a failed job (not for :class:`~v2g.errors.V2GError`: the bench's own checks).
        per_task: jobs per executor task, run one after the other (fewer, longer Slurm jobs or processes:
            the interpreter and torch start once per task).
        label: a job's name in errors; progress: a line printer for resubmissions.

    Returns:
        The results, in job order.

    Raises:
        BenchJobsFailed: some jobs still failed (their last error each); the finished ones are kept.
        ConfigError: ``retries < 0`` or ``per_task < 1``.
    """
    if retries < 0:
        raise ConfigError(f"--retries: expected >= 0, got {retries}.", actual=retries)
    if per_task < 1:
        raise ConfigError(f"--jobs-per-task: expected >= 1, got {per_task}.", actual=per_task)
    results: dict[int, Any] = {}
    failures: dict[int, str] = {}
    pending = list(range(len(jobs)))
    task = functools.partial(run_chunk, fn)
    for attempt in range(retries + 1):
        if not pending:
            break
        if attempt and progress:
            progress(
                f"[bench {executor.name}] resubmitting {len(pending)} failed job(s), attempt {attempt + 1}"
            )
        chunks = [pending[k : k + per_task] for k in range(0, len(pending), per_task)]
        outcomes = executor.run_batch(task, [[jobs[i] for i in c] for c in chunks])
        retry = []
        for chunk, (ok, value) in zip(chunks, outcomes, strict=True):
            per_job = value if ok else [(False, value)] * len(chunk)  # a lost task fails all its jobs
            for i, (job_ok, v) in zip(chunk, per_job, strict=True):
                if job_ok:
                    results[i] = v
                    failures.pop(i, None)
                else:
                    failures[i] = _short(v)
                    if not isinstance(v, V2GError):
                        retry.append(i)
        pending = retry
    if failures:
        raise BenchJobsFailed({label(jobs[i]): e for i, e in sorted(failures.items())})
    return [results[i] for i in range(len(jobs))]


def _set_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


@dataclass
class LocalExecutor:
    """Processes on this machine.

    Attributes:
        jobs: parallel processes (1: run in this process, one job after the other).
        threads: torch threads per process when ``jobs > 1`` (None: the CPUs divided among the processes).
    """

    jobs: int = 1
    threads: int | None = None
    name: str = "local"

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise ConfigError(f"--jobs: expected >= 1 parallel jobs, got {self.jobs}.", actual=self.jobs)

    def run_batch(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Outcome]:
        if self.jobs == 1:
            return run_chunk(fn, jobs)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        workers = min(self.jobs, len(jobs))
        threads = self.threads or max(1, (os.cpu_count() or 1) // workers)
        # spawn, not fork: a forked torch process can deadlock in OpenMP
        with ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=_set_threads,
            initargs=(threads,),
        ) as pool:
            futures = [pool.submit(fn, j) for j in jobs]
            out = []
            for f in futures:
                try:
                    out.append((True, f.result()))
                except Exception as e:  # noqa: BLE001 - incl. BrokenProcessPool when a worker was killed: retried
                    out.append((False, e))
            return out


class _Requeue:
    """``fn(job)`` for submitit; on pre-emption or time-out submitit calls :meth:`checkpoint` and requeues the
    same call (the job is idempotent: a finished run is returned from its cache)."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, job: Any) -> Any:
        return self.fn(job)

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)


def _call(fn: Callable[[Any], Any], job: Any) -> Any:
    return fn(job)


def _require(module: str, extra: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingDependencyError(
            f"--executor {extra}: needs the {module!r} package ({e}); install it with pip install 'v2g[{extra}]'."
        ) from None


@dataclass
class SubmititExecutor:
    """A Slurm job array through submitit.

    Attributes:
        folder: submitit's folder (job scripts, logs, pickled jobs and results).
        cluster: ``None`` or ``"slurm"`` (Slurm; an error where there is none), or ``"local"`` (separate
            processes here, submitit's local executor).
        partition: Slurm partition (None: the cluster's default).
        gpus_per_job: GPUs per job; cpus_per_job: CPUs per job; mem_gb: memory per job (None: the default).
        time_min: time limit per job in minutes.
        array_parallelism: at most this many jobs of the array run at once (Slurm's ``%N`` throttle).
        slurm_args: further ``sbatch`` options, e.g. ``{"account": "lab", "qos": "normal"}``.
        poll_s: seconds between checks while waiting.
    """

    folder: Path
    cluster: str | None = None
    partition: str | None = None
    gpus_per_job: int = 0
    cpus_per_job: int = 1
    mem_gb: float | None = None
    time_min: int = 60
    array_parallelism: int = 64
    slurm_args: dict[str, Any] = field(default_factory=dict)
    poll_s: float = 1.0
    name: str = "slurm"

    def __post_init__(self) -> None:
        for k in ("gpus_per_job", "cpus_per_job", "time_min", "array_parallelism"):
            v = getattr(self, k)
            if v < (0 if k == "gpus_per_job" else 1):
                raise ConfigError(f"--{k.replace('_', '-')}: expected a positive count, got {v}.", actual=v)

    def executor(self) -> Any:
        """The configured ``submitit.AutoExecutor``."""
        submitit = _require("submitit", "slurm")
        if self.cluster != "local" and submitit.SlurmExecutor.affinity() < 0:
            raise ConfigError(
                "--executor slurm: no Slurm on this machine (no srun on PATH); run the bench where sbatch works "
                "(a login node), or --slurm-cluster local to try it with local processes."
            )
        ex = submitit.AutoExecutor(folder=str(self.folder), cluster=self.cluster or "slurm")
        params: dict[str, Any] = {
            "name": "bi-flowgs-bench",
            "timeout_min": int(self.time_min),
            "cpus_per_task": int(self.cpus_per_job),
            "gpus_per_node": int(self.gpus_per_job),
            "tasks_per_node": 1,
            "nodes": 1,
            "slurm_array_parallelism": int(self.array_parallelism),
        }
        if self.mem_gb is not None:
            params["mem_gb"] = float(self.mem_gb)
        if self.partition is not None:
            params["slurm_partition"] = self.partition
        if self.slurm_args:
            params["slurm_additional_parameters"] = dict(self.slurm_args)
        ex.update_parameters(**params)
        return ex

    def run_batch(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Outcome]:
        handles = self.executor().map_array(_Requeue(fn), list(jobs))
        while not all(h.done() for h in handles):
            time.sleep(self.poll_s)
        out: list[Outcome] = []
        for h in handles:
            try:
                out.append((True, h.result()))
            except Exception as e:  # noqa: BLE001 - FailedJobError (the job raised) or UncompletedJobError (killed)
                out.append((False, e))
        return out


@dataclass
class RayExecutor:
    """Ray tasks.

    Attributes:
        address: a running cluster (``"auto"``, ``"ray://head:10001"``); None: a local runtime with
            ``num_cpus`` CPUs (started here and shut down after the batch).
        cpus_per_job, gpus_per_job: the resources each task asks for.
        num_cpus: CPUs of the local runtime (None: all).
        max_retries: Ray's own retries of a task whose worker process died.
    """

    address: str | None = None
    cpus_per_job: float = 1.0
    gpus_per_job: float = 0.0
    num_cpus: int | None = None
    max_retries: int = 2
    name: str = "ray"

    def run_batch(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Outcome]:
        ray = _require("ray", "ray")
        started = not ray.is_initialized()
        if started:
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
            if self.address is None:
                kw["num_cpus"] = self.num_cpus
            ray.init(address=self.address, **kw)
        try:
            opts = {
                "num_cpus": self.cpus_per_job,
                "num_gpus": self.gpus_per_job,
                "max_retries": self.max_retries,
            }
            task = ray.remote(**opts)(_call)  # a plain function: ray.remote refuses partials
            refs = [task.remote(fn, j) for j in jobs]
            out: list[Outcome] = []
            for r in refs:
                try:
                    out.append((True, ray.get(r)))
                except Exception as e:  # noqa: BLE001 - RayTaskError (the job raised) or a lost worker / node
                    cause = getattr(e, "cause", None)
                    out.append((False, cause if isinstance(cause, V2GError) else e))
            return out
        finally:
            if started:
                ray.shutdown()
