"""Keep freed memory inside the process, so large tensors reuse pages instead of faulting in new ones.

glibc's malloc hands out big blocks (above a threshold that grows to at most 32 MiB) as
fresh `mmap`s and unmaps them on `free`, and it returns the heap's free top to the kernel.
An ACT training step at 480x640 frees and re-allocates activation buffers far above that
threshold (the ResNet stem's output at batch 8), and the kernel zeroes each page of a new
mapping on first touch, so every step pays tens of thousands of minor page faults; once
freed memory stays in the heap they nearly vanish and the step is faster
(benchmarks/bench_act_speed.py measures both: `faults/step`, `--malloc-defaults` to compare).
Torch's CPU allocator has no cache of its own; it calls malloc. Batch-1 inference frees
nothing that large and gains nothing, so only the trainer calls this.

The price is that the process keeps its peak memory until it exits (it never shrinks
back), which is what a trainer does anyway.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import resource

log = logging.getLogger(__name__)

# mallopt(3) parameters, from glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_KEEP_FREE_BYTES = 2**31 - 1  # free heap top kept before giving memory back (mallopt takes an int)

_applied = False


def keep_freed_memory() -> bool:
    """Serve every allocation from the heap and keep up to 2 GiB of it free (glibc only; idempotent).

    Returns:
        True when the setting is in effect, False on a C library without `mallopt`
        (macOS, musl): nothing changes there.
    """
    global _applied
    if _applied:
        return True
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError, TypeError):
        log.info("no mallopt in the C library %s: freed memory is handled by its defaults", name)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    if not (mallopt(_M_MMAP_MAX, 0) and mallopt(_M_TRIM_THRESHOLD, _KEEP_FREE_BYTES)):
        log.info("mallopt refused the settings: freed memory is handled by the C library's defaults")
        return False
    _applied = True
    return True


def minor_page_faults() -> int:
    """Minor page faults of this process so far (a count; unlike a time, load does not change it)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
