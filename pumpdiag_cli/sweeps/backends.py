"""Where a sweep's chunks run (:class:`Backend`): this process, worker processes on this
machine, or a Dask cluster.

Local workers are forked from this process on Linux once it has loaded what they need
(:func:`_process_pool`), and spawned by joblib's loky elsewhere; each runs BLAS with one
thread, so that ``--jobs 2`` uses two cores and not four, watches its parent (and exits
when it is gone), and formats, writes and verifies its own chunk files
(:func:`chunks.write_chunk_csv`). The chunks, their files and ``--resume`` are
:mod:`pumpdiag_cli.sweeps.engine`'.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import figurefiles, runfolder
from pumpdiag_cli.sweeps.chunkfiles import Task, write_chunk_csv

#: How long to try to reach a Dask scheduler before giving up.
DASK_TIMEOUT = "10s"
#: A worker's environment: its BLAS starts with one thread (threadpoolctl holds it there too).
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def resolve_jobs(jobs: int) -> int:
    """``--jobs``: −1 means every CPU; more workers than CPUs are capped (with no gain)."""
    cpus = os.cpu_count() or 1
    if jobs == -1:
        return cpus
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: use a positive number of workers, or -1 for all {cpus} CPUs")
    return min(jobs, cpus)


_WATCHDOG: threading.Thread | None = None


def _watch_parent(parent: int | None) -> None:
    """In a worker process: exit as soon as the pumpdiag process that started it is gone.

    A killed sweep (SIGKILL, or a batch scheduler's hard stop) cannot shut its joblib
    workers down; without this they would finish their chunk and idle on for minutes.
    """
    global _WATCHDOG
    if parent is None or os.getpid() == parent or _WATCHDOG is not None:
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    _WATCHDOG = threading.Thread(target=watch, daemon=True, name="pumpdiag-parent-watchdog")
    _WATCHDOG.start()


#: What a fresh worker does first: import a module (its name), or call a module-level
#: function with arguments ((function, args)).
Warm = str | tuple[Callable[..., Any], tuple]


def _init_worker(parent: int | None, warm: tuple[Warm, ...], forked: bool = False) -> None:
    """A fresh worker process: watch its parent, and import (or compute) what its chunks
    will need (``warm``), while the parent is still training the SVM.

    A ``forked`` worker starts as a copy of the parent: it drops the parent's run folders
    and locks (the parent claims and adopts the files a worker writes), leaves Ctrl-C and
    SIGTERM to the parent (which stops its workers), and sets the one-thread BLAS
    environment for anything it loads or starts.
    """
    _watch_parent(parent)
    if forked:
        runfolder.forked_child()
        os.environ.update(ONE_THREAD)
    _warm(warm)


def _warm(warm: tuple[Warm, ...]) -> None:
    import importlib

    for item in warm:
        try:
            if isinstance(item, str):
                importlib.import_module(item)
            else:
                function, args = item
                function(*args)
        except Exception:   # only a head start: a real problem shows, with its message, in the chunk
            pass


def _ready() -> int:
    return os.getpid()


def run_task(worker: Callable, shared: Any, task: Task, index: int, chunk_dir: str | None = None):
    """Run one task with BLAS held to a single thread (each worker is one core).

    With ``chunk_dir`` (workers that see the run folder: this process, or joblib's on this
    machine) the chunk file is formatted, written and verified here, in parallel, and only
    its record goes back; else (Dask) the table goes back for the parent to write.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        table = worker(shared, task)
    if chunk_dir is None:
        return index, table
    return index, write_chunk_csv(Path(chunk_dir), task, table)


def _process_pool(jobs: int, warm: tuple[Warm, ...]) -> Any:
    """``jobs`` worker processes, each started with :func:`_init_worker`.

    On Linux, while this process runs no other thread (forking a process with threads
    can copy a lock that some thread held), this process imports and computes ``warm``
    once, then forks the workers: they start in milliseconds with all of it (numba's
    loaded loops, the covariance recursion), and the parent has it too for its own work
    (the SVM's training data run through the filters). Elsewhere (macOS and Windows
    spawn), joblib's loky starts fresh interpreters, which then take about 0.4 s each to
    start Python and import numpy again, and ``warm`` runs in each. Either way a chunk's
    numbers depend on its task only, so the results are the same bytes.
    """
    if figurefiles.can_fork():
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        _warm(warm)
        return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_init_worker, initargs=(os.getpid(), (), True))
    from joblib.externals.loky import get_reusable_executor

    return get_reusable_executor(max_workers=jobs, timeout=300, initializer=_init_worker,
                                 initargs=(os.getpid(), warm), env=ONE_THREAD)


def _stop_pool(executor: Any) -> None:
    """Stop a pool's workers at once, whatever they are doing (a failed or interrupted run
    must not wait for the chunks still running)."""
    from concurrent.futures import ProcessPoolExecutor

    if not isinstance(executor, ProcessPoolExecutor):   # loky's
        executor.shutdown(wait=False, kill_workers=True)
        return
    processes = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.kill()
    for process in processes:
        process.join()
    executor.shutdown(wait=True)   # its manager thread ends: this process is single-threaded again


class Backend:
    """Where chunks run: this process (``jobs`` 1), worker processes (:func:`_process_pool`),
    or a Dask cluster.

    A Dask scheduler is contacted when the block is entered, so an unreachable address is
    refused before anything is trained or written. The local worker processes (backend
    ``joblib``) are started when the block is entered, too, ready with the modules named
    in ``warm`` (those the worker function needs; or a ``(function, args)`` of it called):
    forked from this process once it has them (Linux), or spawned to import them while
    this process goes on (the SVM's training; see :func:`_process_pool`). Inside the
    block the parent's BLAS also runs one thread: its workers, or its own chunks, keep
    every core busy.
    """

    def __init__(self, kind: str = "joblib", jobs: int = 1, scheduler: str | None = None,
                 warm: Sequence[Warm] = ()):
        if kind not in ("joblib", "dask"):
            raise InputError(f"--backend {kind!r}: choose joblib or dask")
        if scheduler and kind != "dask":
            raise InputError("--scheduler goes with --backend dask")
        self.kind, self.jobs, self.scheduler = kind, resolve_jobs(jobs), scheduler
        self.warm = tuple(warm)
        self.client = None
        self.executor = None
        self._limits = None

    def __enter__(self) -> Backend:
        if self.kind == "dask":
            try:
                from distributed import Client
            except ImportError:
                raise InputError("--backend dask needs the 'distributed' package: pip install 'pumpdiag[dask]'") from None
            try:
                if self.scheduler:
                    self.client = Client(self.scheduler, timeout=DASK_TIMEOUT)
                else:
                    self.client = Client(processes=False, n_workers=self.jobs, threads_per_worker=1,
                                         dashboard_address=None)
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                where = self.scheduler or "a local cluster"
                raise InputError(f"cannot reach the Dask scheduler at {where} "
                                 f"({exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
            return self
        if self.jobs > 1:
            self.executor = _process_pool(self.jobs, self.warm)
            for _ in range(self.jobs):   # start the workers now; they import while we train
                self.executor.submit(_ready)
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=1)
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._limits is not None:
            self._limits.restore_original_limits()
            self._limits = None
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.executor is not None:
            # every chunk is in, or the run failed: stop the workers now (an orderly shutdown
            # at the interpreter's exit waits seconds for processes that have nothing to do)
            _stop_pool(self.executor)
            self.executor = None

    def call(self, function: Callable[..., Any], *args: Any) -> Any:
        """``function(*args)`` in one of joblib's workers if there are any (a process that
        holds less than this one), else here."""
        if self.executor is None:
            return function(*args)
        return self.executor.submit(function, *args).result()

    @property
    def local(self) -> bool:
        """Whether the workers see this machine's files (so they write the chunk files)."""
        return self.kind == "joblib"

    def map(self, worker: Callable, shared: Any, tasks: Sequence[Task],
            chunk_dir: Path | None = None) -> Iterator[tuple[int, Any]]:
        """Yield (index into ``tasks``, result) as tasks finish, in any order.

        The result is the worker's table, or with ``chunk_dir`` (a :attr:`local` backend
        only) the record of the chunk file the worker wrote there.
        """
        if not tasks:
            return
        where = str(chunk_dir) if chunk_dir is not None else None
        if self.kind == "dask":
            from distributed import as_completed

            if self.client is None:
                raise RuntimeError("Backend.map outside its with-block")
            shared_f = self.client.scatter(shared, broadcast=True) if shared is not None else None
            futures = [self.client.submit(run_task, worker, shared_f, t, i, where, pure=False)
                       for i, t in enumerate(tasks)]
            for future in as_completed(futures):
                yield future.result()
            return
        if self.executor is None or len(tasks) == 1:
            for i, t in enumerate(tasks):
                yield run_task(worker, shared, t, i, where)
            return
        from concurrent.futures import as_completed as completed

        futures = [self.executor.submit(run_task, worker, shared, t, i, where) for i, t in enumerate(tasks)]
        try:
            for future in completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()
