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
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future
from typing import Any

__all__ = ["SerialExecutor", "auto_jobs", "executor", "worker_init"]

#: A batch goes to worker processes by default only when its photos hold this many pixels
#: in all: the pool's start (a fork server importing the measurement, 0.3-1 s) must be small
#: against what the second core saves.
AUTO_MIN_PIXELS = 8e6


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _pixels(path: Any) -> float:
    """Pixels of a PNG or JPEG from the start of its file (0 when not known)."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 18)
    except (OSError, TypeError):
        return 0.0
    from .io import _jpeg_size

    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24:
        return float(int.from_bytes(head[16:20], "big") * int.from_bytes(head[20:24], "big"))
    if head.startswith(b"\xff\xd8"):
        size = _jpeg_size(head)
        return float(size[0] * size[1]) if size else 0.0
    return 0.0


def auto_jobs(items: Sequence[Any]) -> int:
    """Worker processes for a batch by default: one per usable CPU (at most one per photo)
    when the batch holds at least ``AUTO_MIN_PIXELS`` and the CPUs are free (the 1-minute load
    average below their number less one half), else 1 (this process).

    On a saturated machine the pool cannot get more CPU than one process and only adds its
    start and the transfer of results (measured 1.1-1.3 x the serial time at a load of 5 per
    core, docs/benchmarks.md); results do not depend on the choice.
    """
    items = list(items)
    cpus = usable_cpus()
    if cpus < 2 or len(items) < 2:
        return 1
    try:
        busy = os.getloadavg()[0] >= cpus - 0.5
    except (AttributeError, OSError):
        busy = False
    if busy or sum(_pixels(p) for p in items) < AUTO_MIN_PIXELS:
        return 1
    return min(cpus, len(items))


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
def executor(jobs: int | None = 1, scheduler: str | None = None, *,
             items: Sequence[Any] = ()) -> Iterator[Executor]:
    """The executor of a batch.

    Parameters
    ----------
    jobs : int or None
        Worker processes on this machine; 1 = this process; 0 = one per CPU; None = as
        :func:`auto_jobs` says for ``items``.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``): the photos are measured on its
        workers; ``jobs`` is then ignored.
    items : sequence, optional
        The batch's photos (paths), for ``jobs=None``.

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
    if jobs is None:
        jobs = auto_jobs(items)
    if jobs == 0:
        jobs = usable_cpus()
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
