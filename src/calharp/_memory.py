"""The C library's allocator told to keep the memory of freed arrays for the next ones, and
its heap made ready at start-up on the other core; Python's garbage collector kept off the
modules a fresh process loads."""

from __future__ import annotations

import sys
from typing import Any

#: arrays below this size come from the allocator's heap (glibc's M_MMAP_THRESHOLD) rather
#: than from pages mapped for each one and returned when it is freed
MMAP_THRESHOLD = 32 << 20
#: the heap's free top is kept up to this size (M_TRIM_THRESHOLD)
TRIM_THRESHOLD = 64 << 20
#: bytes of heap touched at start-up by :func:`prefault_heap` (below ``TRIM_THRESHOLD``, so
#: the allocator keeps them): the first measurement of a 2 Mpx photo takes ~35 MB of fresh
#: heap
PREFAULT_BYTES = 48 << 20
#: glibc's mallopt parameters
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8
#: whether :func:`pause_collector` paused the garbage collector
_PAUSED = False


def pause_collector() -> None:
    """Pause Python's cyclic garbage collector while a fresh ``calharp measure`` loads its
    modules, until :func:`resume_collector`.

    While numpy, OpenCV and calharp load, the collector otherwise runs some 50 times and
    finds nothing to free: the ~30 000 objects they make (functions, classes, their
    dictionaries) live until the process ends (6-10 ms of a fresh ``calharp measure`` on a
    2 Mpx photo). Made by the command line (:func:`calharp.cli.main`) only; nothing is done
    when the collector is off already.
    """
    global _PAUSED
    import gc

    if gc.isenabled():
        gc.disable()
        _PAUSED = True


def resume_collector() -> None:
    """Start the collector that :func:`pause_collector` paused (elsewhere, nothing), the
    objects made until then moved out of its reach (:func:`gc.freeze`: no later collection
    goes through them again); those made after it are collected as usual."""
    global _PAUSED
    if _PAUSED:
        import gc

        _PAUSED = False
        gc.freeze()
        gc.enable()


def reuse_freed_memory() -> bool:
    """Let glibc's allocator reuse the memory of freed arrays of up to 32 MB instead of
    mapping new pages for each (whose first touch costs a page fault, 1-2 us a 4 kB page on
    this kind of machine: 800 for one of the bar fit's 1.2 MB temporaries); whether it was
    done (not on other C libraries).

    A process-wide setting, made by the command line (:func:`calharp.cli.main`) and its
    worker processes, not by the library. On ``benchmarks/bench_process.py``'s photos,
    ``calharp measure`` takes 15 000 page faults instead of 20 000 on thin2, 26 000 instead
    of 32 000-38 000 on real10 (10 Mpx JPEG) and 21 000 instead of 33 000 on syn8; peak
    memory 236 MB on real10 (238 before), 231 MB on syn8 (203: freed memory kept for reuse).
    """
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
                and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def prefault_heap(nbytes: int = PREFAULT_BYTES) -> Any:
    """Touch ``nbytes`` of the allocator's heap in a background thread and give them back to
    it, so that the arrays of the first measurement find their pages mapped; the thread (a
    daemon), or None where it is not done.

    A fresh process's first measurement maps its arrays' pages one fault at a time (~9 000
    faults, 40-60 ms of system time on a 2 Mpx photo, where a second measurement in the
    same process takes ~200): here they are taken on the other core while the interpreter
    imports numpy, OpenCV and calharp. Every thread is first given the main heap
    (glibc's M_ARENA_MAX 1; a thread's allocations otherwise come from an arena of its own,
    which the measurement would not reuse). Made by the command line for the commands that
    measure photos (:func:`calharp.cli.main`), after :func:`reuse_freed_memory` (whose
    thresholds keep the touched blocks on the heap). Not done where no other CPU is free
    (fewer than two usable, or the load average as high as their number less one half: the
    thread would only take the measurement's own time), nor on other C libraries.
    """
    libc = _glibc()
    if libc is None or not other_cpu_free() or not libc.mallopt(_M_ARENA_MAX, 1):
        return None
    import ctypes
    import threading

    malloc, free = libc.malloc, libc.free
    malloc.restype, malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    free.argtypes = [ctypes.c_void_p]
    block = min(MMAP_THRESHOLD, TRIM_THRESHOLD) // 2

    def touch() -> None:
        # blocks below the mmap threshold come from the heap's top, and freed go back to it
        # (the free top is kept up to the trim threshold)
        blocks = [malloc(block) for _ in range(max(1, nbytes // block))]
        for b in blocks:
            if b:
                ctypes.memset(b, 0, block)
        for b in blocks:
            if b:
                free(b)

    t = threading.Thread(target=touch, daemon=True, name="calharp-prefault")
    t.start()
    return t


def _glibc() -> Any:
    """The C library through ctypes, when it is glibc (None otherwise)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    return libc if all(hasattr(libc, f) for f in ("mallopt", "malloc", "free")) else None


def usable_cpus() -> int:
    """CPUs this process may run on."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cpus_free(cpus: int) -> bool:
    """Whether ``cpus`` CPUs are free: the 1-minute load average below their number less one
    half (True where the load is not known). The rule of :func:`calharp.parallel.auto_jobs`
    and of :func:`prefault_heap`."""
    import os

    try:
        return os.getloadavg()[0] < cpus - 0.5
    except (AttributeError, OSError):
        return True


def other_cpu_free() -> bool:
    """Whether another CPU is free for this process: two usable, and free (:func:`cpus_free`).
    The rule of :func:`prefault_heap` and of ``measure --plot``'s drawing process
    (:mod:`calharp.cli.drawing`)."""
    cpus = usable_cpus()
    return cpus >= 2 and cpus_free(cpus)
