"""The C allocator's setting every process of the cell runs with: freed memory is kept for the next allocation.

Why: glibc serves a block above its mmap threshold (128 KiB at start) with a fresh mmap and unmaps it on free,
and trims the heap's free top above 128 KiB. A decision makes tens of such blocks every time (the 16 rotated
inputs, the trunk's activations, the 2 x 16 x 224 x 224 Q maps: several MB each), so each was page-faulted and
zeroed by the kernel again on every decision. Measured on the 2-core AMD EPYC (`narrow`, fp32, 2 threads, 70
decisions in one process): 400 000-620 000 minor page faults and a decision of 39-52 ms with glibc's own
setting, 78 000-80 000 faults and 26-43 ms with this one (`grasp_cell bench` times both in the same run, each
in its own process: `decision_ms_kept_memory` and its reference). The cost is memory the process has freed and not handed back,
at most its own peak.

Only glibc has `mallopt`; elsewhere this does nothing and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt parameters (glibc malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

KEPT_MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's largest: only blocks above 32 MiB get their own mapping
KEPT_TRIM_THRESHOLD = 1024 * 1024 * 1024  # the heap's free top is handed back only above 1 GiB


def _mallopt():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.mallopt
    except (OSError, AttributeError):
        return None


def set_thresholds(mmap_threshold: int, trim_threshold: int) -> bool:
    """Set glibc's mmap and trim thresholds (bytes); False where there is no mallopt or it refused."""
    mallopt = _mallopt()
    if mallopt is None:
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, int(mmap_threshold))) & bool(mallopt(M_TRIM_THRESHOLD, int(trim_threshold)))


def keep_freed_memory() -> bool:
    """From now on, blocks up to 32 MiB come from the heap and freed memory stays there for reuse (see the module
    docstring). Every node's main calls this before it builds its node; True where it took effect."""
    return set_thresholds(KEPT_MMAP_THRESHOLD, KEPT_TRIM_THRESHOLD)
