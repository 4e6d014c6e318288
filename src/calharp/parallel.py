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

from ._memory import cpus_free, usable_cpus
from .errors import MissingDependency, Name

__all__ = ["ProcessPool", "SerialExecutor", "WorkerDied", "auto_jobs", "executor", "worker_init"]

#: A batch goes to worker processes by default only when its photos hold this many pixels
#: in all: the pool's start (a fork server importing the measurement, 0.3-1 s) must be small
#: against what the second core saves.
AUTO_MIN_PIXELS = 8e6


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
    if not cpus_free(cpus) or sum(_pixels(p) for p in items) < AUTO_MIN_PIXELS:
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


def worker_init(parent_pid: int | None = None) -> None:
    """In each worker process: one thread for OpenCV and the BLAS (the processes are the
    parallelism; N processes of N threads each would fight over the cores), the parent's
    signal handling undone, and a watch on the parent: a worker ends as soon as the process
    that asked for it is gone (``kill -9`` of ``calharp``), instead of running on and keeping
    the fork server and the resource tracker alive."""
    import signal

    from ._memory import reuse_freed_memory

    for var in _ONE_THREAD:  # read by the BLAS when numpy is first imported, just below
        os.environ.setdefault(var, "1")
    reuse_freed_memory()
    # Ctrl-C reaches the whole process group: the parent answers it (one line, the journal
    # kept); workers would each print a traceback. SIGTERM kills a worker plainly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if parent_pid is not None:
        import threading

        threading.Thread(target=_die_with, args=(parent_pid,), daemon=True,
                         name="calharp-parent-watch").start()
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # OpenCV is always there in calharp; be quiet if its build differs
        pass


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _die_with(pid: int) -> None:
    """Block until process ``pid`` ends, then end this process (a worker's watch thread)."""
    import select
    import time

    fd = None
    try:
        fd = os.pidfd_open(pid)  # Linux >= 5.3: readable once the process has ended
    except (AttributeError, OSError):
        fd = None
    if fd is not None:
        select.select([fd], [], [])
    else:
        while _alive(pid):
            time.sleep(0.5)
    os._exit(1)


def _quiet_orphan_workers() -> None:
    """In the fork server (which imports this module before forking workers): a worker it
    starts after the batch's process has ended (SIGTERM, Ctrl-C) cannot open that process's
    semaphores, and would print a traceback; it ends quietly instead."""
    import sys
    from types import FrameType

    frame: FrameType | None = sys._getframe()
    while frame is not None and not (frame.f_code.co_name == "main" and frame.f_code
                                     .co_filename.endswith(os.path.join("multiprocessing",
                                                                        "forkserver.py"))):
        frame = frame.f_back
    if frame is None:
        return  # imported elsewhere than by the fork server: the hook is left alone
    previous = sys.excepthook

    def hook(kind: type[BaseException], value: BaseException, tb: Any) -> None:
        last = tb
        while last is not None and last.tb_next is not None:
            last = last.tb_next
        if issubclass(kind, FileNotFoundError) and last is not None \
                and last.tb_frame.f_code.co_filename.endswith("synchronize.py"):
            return
        previous(kind, value, tb)

    sys.excepthook = hook


_quiet_orphan_workers()


class WorkerDied(RuntimeError):
    """The worker process measuring a task died twice, the second time measuring it alone."""


class ProcessPool(Executor):
    """Worker processes that survive the death of one of them.

    A worker killed (``kill``, the kernel's out-of-memory killer, a crash in a C library)
    breaks a :class:`~concurrent.futures.ProcessPoolExecutor`: every task in it fails with
    ``BrokenProcessPool``. Here the pool is replaced and the tasks it held are submitted
    again; a task that was in a pool broken twice is then run alone in a process of its own,
    so that only the task that kills its worker fails (:class:`WorkerDied`), and the others
    of the batch are measured.
    """

    def __init__(self, jobs: int, ctx: Any) -> None:
        import threading

        self._jobs, self._ctx = jobs, ctx
        self._lock = threading.Lock()
        self._alone_lock = threading.Lock()
        self._closing = False
        self._pool = self._new(jobs)

    def _new(self, n: int) -> Any:
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(max_workers=n, mp_context=self._ctx,
                                   initializer=worker_init, initargs=(os.getpid(),))

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        outer: Future = Future()
        outer.set_running_or_notify_cancel()
        self._launch(outer, fn, args, kwargs, 0)
        return outer

    def _launch(self, outer: Future, fn: Callable[..., Any], args: tuple, kwargs: dict,
                tries: int) -> None:
        from concurrent.futures.process import BrokenProcessPool

        with self._lock:
            if self._closing:
                outer.set_exception(RuntimeError("the batch was stopped"))
                return
            pool = self._pool
            try:
                inner = pool.submit(fn, *args, **kwargs)
            except BrokenProcessPool:
                pool = self._replace(pool)
                inner = pool.submit(fn, *args, **kwargs)
        inner.add_done_callback(
            lambda f: self._done(f, pool, outer, fn, args, kwargs, tries))

    def _replace(self, broken: Any) -> Any:
        """A fresh pool in place of ``broken`` (under the lock)."""
        if self._pool is broken:
            broken.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new(self._jobs)
        return self._pool

    def _done(self, f: Future, pool: Any, outer: Future, fn: Callable[..., Any], args: tuple,
              kwargs: dict, tries: int) -> None:
        import threading
        from concurrent.futures.process import BrokenProcessPool

        if f.cancelled():
            outer.cancel()
            return
        exc = f.exception()
        if exc is None:
            outer.set_result(f.result())
            return
        if not isinstance(exc, BrokenProcessPool) or self._closing:
            outer.set_exception(exc)
            return
        if tries >= 1:  # in two broken pools: measure it alone to know whether it is to blame
            threading.Thread(target=self._alone, args=(outer, fn, args, kwargs),
                             daemon=True).start()
            return
        with self._lock:
            if not self._closing:
                self._replace(pool)
        self._launch(outer, fn, args, kwargs, tries + 1)

    def _alone(self, outer: Future, fn: Callable[..., Any], args: tuple, kwargs: dict) -> None:
        from concurrent.futures.process import BrokenProcessPool

        with self._alone_lock:
            solo = self._new(1)
            try:
                outer.set_result(solo.submit(fn, *args, **kwargs).result())
            except BrokenProcessPool:
                outer.set_exception(WorkerDied(
                    "its worker process died twice, the second time measuring it alone "
                    "(killed, out of memory, or a crash)"))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                outer.set_exception(exc)
            finally:
                solo.shutdown(wait=True)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._closing = cancel_futures or self._closing
            pool = self._pool
        pool.shutdown(wait=wait, cancel_futures=cancel_futures)

    def terminate(self) -> None:
        """Stop at once: pending tasks cancelled, the workers killed (Ctrl-C, SIGTERM)."""
        with self._lock:
            self._closing = True
            pool = self._pool
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                p.kill()
            except Exception:  # noqa: BLE001 - already gone
                pass
        # joined while this process still holds the pool's semaphores: a worker the fork
        # server was starting would otherwise fail to open them and print a traceback
        for p in procs:
            try:
                p.join(2)
            except Exception:  # noqa: BLE001 - not started, or gone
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
    import numbers

    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral)):
        raise TypeError(f"jobs should be a whole number or None, got {type(jobs).__name__}")
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise MissingDependency(Name("scheduler"), " needs Dask's distributed: pip "
                                    "install 'calharp[dask]'") from None
        from .io import InputError

        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            msg = " ".join(str(exc).split())[:160] or type(exc).__name__
            raise InputError(f"cannot reach the Dask scheduler at {scheduler} ({msg}); is it "
                             "running, and is the address right?") from None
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

    # Not fork: a fork of a process whose OpenCV / BLAS threads hold a lock deadlocks the child
    # (seen under pytest). A fork server started once, with calharp's measurement imported
    # into it, forks clean workers that need no imports of their own; spawn where there is
    # no fork server (macOS, Windows: each worker imports calharp).
    ctx: multiprocessing.context.BaseContext
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["calharp.parallel", "calharp.batch"])
    else:
        ctx = multiprocessing.get_context("spawn")
    pool = ProcessPool(jobs, ctx)
    try:
        yield pool
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.shutdown(wait=True)
