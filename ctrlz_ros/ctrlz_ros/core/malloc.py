"""Keep a checkpoint's megabyte buffers on pages that are already mapped.

Each checkpoint crosses the supervisor as several live copies of a few megabytes at once
(the middleware's buffer, the C message, the Python array, the bytes that are verified).
glibc serves allocations above its mmap threshold with a fresh ``mmap`` and gives freed
memory above its trim threshold back to the kernel, so each copy touches new pages and takes
a page fault for every 4 KB of them: three live 2 MB copies made 50 times cost ~72,000 minor
faults here, and 1,465 with the thresholds below (``tests/unit/test_malloc.py``). End to end,
publish -> held for a 2.1 MB checkpoint over shared memory went from a median of 8.7 to 5.3 ms
on the idle machine, and from 19.8 to 12.3 ms under load (``benchmarks.bench_transport
--malloc both``; README, Benchmarks).

:func:`tune_malloc` raises both thresholds (``mallopt``, at run time) so that those buffers
come from, and go back to, the heap. The cost: up to ``trim_threshold`` bytes of freed memory
per malloc arena stay in the process's RSS. Pure: no rclpy; a no-op off glibc.
"""

import ctypes
import ctypes.util

#: ``mallopt`` parameters (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: Allocations up to this size come from the heap: glibc's own ceiling for its dynamic
#: threshold on 64-bit systems (DEFAULT_MMAP_THRESHOLD_MAX), room for checkpoints of megabytes.
MMAP_THRESHOLD = 32 << 20
#: Freed memory kept for reuse before the heap is trimmed: room for a few checkpoints' copies.
TRIM_THRESHOLD = 16 << 20


def tune_malloc(mmap_threshold: int = MMAP_THRESHOLD,
                trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """
    Set glibc's mmap and trim thresholds for this process (every thread's arena).

    :return: True if both were set; False where the C library has no ``mallopt`` or refused
        (not glibc), which leaves the allocator as it was.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, int(mmap_threshold))) and bool(
        mallopt(M_TRIM_THRESHOLD, int(trim_threshold)))
