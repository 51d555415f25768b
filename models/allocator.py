"""glibc malloc settings for long-running torch processes: keep freed memory mapped.

A detection allocates and frees a few hundred tensors of 0.1-20 MB. With glibc's defaults
every block above the mmap threshold (128 KiB, adapting up to 32 MiB) is a fresh mmap and
freed heap tops above 128 KiB go back to the kernel, so each detection faults its whole
working set in again: 10-30 k minor page faults per detection, each paid in the kernel
(docs/RESULTS.md "Where a detection's time goes" has the figures). Raising both thresholds
keeps those pages mapped from one detection to the next; RSS then stays at the largest
working set instead of rising and falling. Capping the arenas bounds that plateau: glibc
would otherwise keep one arena per thread that ran a detection (up to 8 per core).

torch has no CPU caching allocator to switch on, and jemalloc / tcmalloc would be a system
library to preload; ``mallopt`` is in every glibc. Elsewhere (musl, macOS) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import sys
from dataclasses import dataclass

LOG = logging.getLogger(__name__)

# mallopt parameter numbers, glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8


@dataclass(frozen=True)
class MallocSettings:
    """mmap_threshold: blocks at least this large are mmapped (and unmapped on free);
    trim_threshold: free memory at the heap's top beyond this goes back to the kernel;
    arena_max: malloc arenas shared by all threads."""

    mmap_threshold: int = 256 << 20
    trim_threshold: int = 1 << 30
    arena_max: int = 2


def retain_freed_memory(settings: MallocSettings = MallocSettings()) -> bool:
    """Apply ``settings`` to this process's glibc malloc; call it before the heavy work
    starts (arenas already made stay). Returns whether glibc took every setting."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    mallopt = getattr(ctypes.CDLL(name), "mallopt", None) if name else None
    gnu = getattr(ctypes.CDLL(name), "gnu_get_libc_version", None) if name else None
    if mallopt is None or gnu is None:  # not glibc: its mallopt, if any, means something else
        return False
    applied = all(mallopt(param, ctypes.c_int(min(value, 2**31 - 1)))
                  for param, value in ((_M_MMAP_THRESHOLD, settings.mmap_threshold),
                                       (_M_TRIM_THRESHOLD, settings.trim_threshold),
                                       (_M_ARENA_MAX, settings.arena_max)))
    if not applied:
        LOG.warning("glibc refused a malloc setting of %s", settings)
    return applied
