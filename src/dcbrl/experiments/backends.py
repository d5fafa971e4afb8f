"""Execution backends: where jobs run. Only the parent process ever writes results.

- ``local``: threads of this process (``--workers N``, default the number of cores), one job
  each at a time: the kernel (`run_world`) releases the GIL, so the jobs train in parallel
  without starting and importing numba in worker processes (about 2 s of CPU each); with
  ``--workers 1`` the jobs run one after another on the calling thread (`InProcessBackend`).
- ``processes``: a process pool on this machine (``--workers N``, default the number of cores),
  for jobs whose Python part is long beside the kernel's.
- ``ray``: Ray tasks (the optional extra ``dcbrl[ray]``); ``ray.init()`` starts a local instance,
  ``address`` (or ``RAY_ADDRESS``) attaches to a running cluster.

A job's results do not depend on the backend: each world draws from its own seed's streams.
Workers report finished episodes through a shared counter, so one progress bar stays live.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from typing import Any, Protocol

from dcbrl.errors import InputError
from dcbrl.experiments.jobs import Job, JobResult, run_job

ResultFn = Callable[[JobResult], None]
ProgressFn = Callable[[int], None]


class BackendUnavailable(InputError):
    """The chosen backend cannot run here (e.g. the ray extra is not installed)."""


class Backend(Protocol):
    def run(self, jobs: Sequence[Job], on_result: ResultFn, on_progress: ProgressFn) -> None:
        """Run every job, calling on_result in this process as each finishes."""
        ...


class InProcessBackend:
    """Run jobs one after another in this process (``local`` with one worker)."""

    def run(self, jobs: Sequence[Job], on_result: ResultFn, on_progress: ProgressFn) -> None:
        for job in jobs:
            on_result(run_job(job, on_progress))


class Cancelled(Exception):
    """Raised in a job's thread by its progress callback once the run is interrupted."""


class ThreadBackend:
    """`workers` threads of this process, each running one job at a time (``local``).

    Results are identical to `InProcessBackend`'s: each world draws only from its own seed's
    streams and writes only its own records. On Ctrl-C (or any error) no new job starts, and a
    running job stops at its next progress report, after the world it is training.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1

    def run(self, jobs: Sequence[Job], on_result: ResultFn, on_progress: ProgressFn) -> None:
        stop = threading.Event()
        lock = threading.Lock()
        total = [0]

        def count(n: int) -> None:
            if stop.is_set():
                raise Cancelled
            with lock:
                total[0] += n

        pool = ThreadPoolExecutor(max_workers=min(self.workers, max(1, len(jobs))),
                                  thread_name_prefix="dcbrl-job")
        seen = 0
        try:
            pending: set[Future[JobResult]] = {pool.submit(run_job, job, count) for job in jobs}
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                seen = _report_progress(total[0], seen, on_progress)
                for fut in done:
                    on_result(fut.result())
        except BaseException:
            stop.set()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


_counter: Any = None


def _init_worker(counter: Any) -> None:
    """Pool initializer: share the episode counter; leave Ctrl-C to the parent."""
    global _counter
    _counter = counter
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _count(n: int) -> None:
    with _counter.get_lock():
        _counter.value += n


def _pool_job(job: Job) -> JobResult:
    return run_job(job, _count)


class ProcessBackend:
    """A process pool of `workers` processes on this machine (spawned, not forked)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1

    def run(self, jobs: Sequence[Job], on_result: ResultFn, on_progress: ProgressFn) -> None:
        ctx = mp.get_context("spawn")
        counter = ctx.Value("q", 0)
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, max(1, len(jobs))),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(counter,),
        )
        seen = 0
        try:
            pending: set[Future[JobResult]] = {pool.submit(_pool_job, job) for job in jobs}
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                seen = _report_progress(counter.value, seen, on_progress)
                for fut in done:
                    on_result(fut.result())
            pool.shutdown(wait=True)
        except BaseException:
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in processes:
                proc.terminate()
            raise


def _report_progress(total: int, seen: int, on_progress: ProgressFn) -> int:
    if total > seen:
        on_progress(total - seen)
    return max(total, seen)


class RayBackend:
    """Ray tasks: a local instance by default, or a running cluster at `address`."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise BackendUnavailable(
                "the ray backend needs the optional extra: pip install 'dcbrl[ray]'"
            ) from None
        self.ray = ray
        address = address or os.environ.get("RAY_ADDRESS")
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"address": address} if address else {}
            if not address and workers:
                kwargs["num_cpus"] = workers
            if address:
                _probe_ray_address(address)
            try:
                ray.init(log_to_driver=False, include_dashboard=False, **kwargs)
            except (ConnectionError, TimeoutError, RuntimeError, ValueError) as err:
                where = f" at {address!r}" if address else ""
                raise BackendUnavailable(f"cannot start or reach Ray{where}: {err}") from None

    def run(self, jobs: Sequence[Job], on_result: ResultFn, on_progress: ProgressFn) -> None:
        ray = self.ray

        @ray.remote
        class Counter:
            def __init__(self) -> None:
                self.value = 0

            def add(self, n: int) -> None:
                self.value += n

            def get(self) -> int:
                return self.value

        counter = Counter.remote()  # type: ignore[attr-defined]

        @ray.remote(num_cpus=1)  # type: ignore[untyped-decorator]
        def task(job: Job) -> JobResult:
            return run_job(job, lambda n: counter.add.remote(n))

        refs = [task.remote(job) for job in jobs]
        seen = 0
        try:
            while refs:
                done, refs = ray.wait(refs, num_returns=1, timeout=0.5)
                seen = _report_progress(ray.get(counter.get.remote()), seen, on_progress)
                for ref in done:
                    on_result(ray.get(ref))
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise


#: Seconds to wait for a Ray cluster's address to accept a connection.
RAY_CONNECT_TIMEOUT_S = 5.0


def _probe_ray_address(address: str) -> None:
    """Fail fast (BackendUnavailable naming `address`) when nothing listens at a Ray cluster's
    ``host:port`` (or ``ray://host:port``); ``ray.init`` itself retries for minutes. The special
    addresses ``auto`` and ``local`` are left to Ray."""
    import socket

    if address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://").rstrip("/")
    host, sep, port_text = hostport.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise BackendUnavailable(
            f"Ray address {address!r}: expected host:port, ray://host:port, auto or local"
        )
    try:
        with socket.create_connection((host.strip("[]"), int(port_text)),
                                      timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as err:
        raise BackendUnavailable(
            f"no Ray cluster reachable at {address!r} ({err.strerror or err}); start one with "
            "`ray start --head`, or omit --address for a local instance"
        ) from None


def make_backend(name: str, workers: int | None = None, address: str | None = None) -> Backend:
    """The backend called `name`; local or processes with one worker run in this process."""
    if name == "ray":
        return RayBackend(address, workers)
    if name in ("local", "processes"):
        if workers == 1:
            return InProcessBackend()
        return ThreadBackend(workers) if name == "local" else ProcessBackend(workers)
    raise ValueError(f"unknown backend {name!r} (known: local, processes, ray)")


def chunks(items: Sequence[Any], size: int) -> Iterator[Sequence[Any]]:
    for i in range(0, len(items), size):
        yield items[i : i + size]
