"""Where the photos of a batch are measured: one :class:`concurrent.futures.Executor` interface.

``jobs=1`` runs in this process (an executor whose futures are done when submitted), ``jobs=N``
in N worker processes, ``scheduler=ADDRESS`` on a Dask cluster (``distributed``, the optional
``calharp[dask]`` extra) through ``Client(ADDRESS).get_executor()``. The batch code only ever
calls ``submit`` and waits on futures, so it is the same everywhere, and since each photo is
measured by the same function from the same inputs the results do not depend on where.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from typing import Any

__all__ = ["SerialExecutor", "executor", "worker_init"]


class SerialExecutor(Executor):
    """Runs each task when it is submitted, in this process (``jobs=1``)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: B036 - handed to the caller through the future
            if isinstance(exc, (KeyboardInterrupt, SystemExit)) or not isinstance(
                    exc, Exception):
                raise
            fut.set_exception(exc)
        return fut


_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def worker_init() -> None:
    """In each worker process: one thread for OpenCV and the BLAS (the processes are the
    parallelism; N processes of N threads each would fight over the cores), and the parent's
    signal handling undone."""
    import signal

    for var in _ONE_THREAD:  # read by the BLAS when numpy is first imported, just below
        os.environ.setdefault(var, "1")
    # Ctrl-C reaches the whole process group: the parent answers it (one line, the journal
    # kept); workers would each print a traceback. SIGTERM kills a worker plainly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # OpenCV is always there in calharp; be quiet if its build differs
        pass


@contextlib.contextmanager
def executor(jobs: int = 1, scheduler: str | None = None) -> Iterator[Executor]:
    """The executor of a batch.

    Parameters
    ----------
    jobs : int
        Worker processes on this machine; 1 = this process; 0 = one per CPU.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``): the photos are measured on its
        workers; ``jobs`` is then ignored.

    Yields
    ------
    concurrent.futures.Executor
    """
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ImportError("--scheduler needs Dask's distributed: pip install "
                              "'calharp[dask]'") from None
        client = Client(scheduler)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if jobs == 0:
        jobs = os.cpu_count() or 1
    if jobs < 0:
        raise ValueError(f"jobs should be >= 0, got {jobs}")
    if jobs == 1:
        yield SerialExecutor()
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # Not fork: a fork of a process whose OpenCV / BLAS threads hold a lock deadlocks the child
    # (seen under pytest). A fork server started once, with calharp's measurement imported
    # into it, forks clean workers that need no imports of their own; spawn where there is
    # no fork server (macOS, Windows: each worker imports calharp).
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["calharp.parallel", "calharp.measure"])
    else:
        ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=worker_init)
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
