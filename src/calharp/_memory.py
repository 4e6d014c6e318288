"""The C library's allocator told to keep the memory of freed arrays for the next ones."""

from __future__ import annotations

import sys

#: arrays below this size come from the allocator's heap (glibc's M_MMAP_THRESHOLD) rather
#: than from pages mapped for each one and returned when it is freed
MMAP_THRESHOLD = 32 << 20
#: the heap's free top is kept up to this size (M_TRIM_THRESHOLD)
TRIM_THRESHOLD = 64 << 20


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
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, MMAP_THRESHOLD)
                and mallopt(m_trim_threshold, TRIM_THRESHOLD))
