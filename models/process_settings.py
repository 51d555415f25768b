"""Process settings for torch workloads on a few cores: keep freed memory mapped, and keep
numpy's BLAS from competing with torch's threads. ``configure_process()`` applies both;
grasp-server, grasp-train, grasp-eval and the segmenter's trainer call it first.

Memory. A detection allocates and frees a few hundred tensors of 0.1-20 MB. With glibc's defaults
every block above the mmap threshold (128 KiB, adapting up to 32 MiB) is a fresh mmap and
freed heap tops above 128 KiB go back to the kernel, so each detection faults its whole
working set in again: 10-30 k minor page faults per detection, each paid in the kernel
(docs/results/journal/2026-12-17-speed-first-pass.md). Raising both thresholds
keeps those pages mapped from one detection to the next; RSS then stays at the largest
working set instead of rising and falling. Capping the arenas bounds that plateau: glibc
would otherwise keep one arena per thread that ran a detection (up to 8 per core).

torch has no CPU caching allocator to switch on, and jemalloc / tcmalloc would be a system
library to preload; ``mallopt`` is in every glibc. Elsewhere (musl, macOS) this does nothing.

Threads. numpy's OpenBLAS keeps its own pool, one thread a core, whose threads spin for
about 0.1 s after each call before they sleep. Any numpy matrix product in a detection's
tail (decode, NMS, frame transforms) thus left a spinning thread on each core while the next
detection's backbone ran, and torch's two threads got half the machine: the backbone took
150-200 ms instead of 90 (docs/results/journal/2026-12-17-speed-second-pass.md). numpy's
products here are 3 x 3 to (K, 9): one
thread is all they need. threadpoolctl is the maintained way to set a loaded BLAS's pool.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy  # noqa: F401  (loaded first: its BLAS must be in the process to be found)
import torch
from threadpoolctl import ThreadpoolController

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
    libc = ctypes.CDLL(name) if name else None
    mallopt = getattr(libc, "mallopt", None)
    # Not glibc (no gnu_get_libc_version): its mallopt, if any, means something else.
    if mallopt is None or not hasattr(libc, "gnu_get_libc_version"):
        return False
    applied = all(mallopt(param, ctypes.c_int(min(value, 2**31 - 1)))
                  for param, value in ((_M_MMAP_THRESHOLD, settings.mmap_threshold),
                                       (_M_TRIM_THRESHOLD, settings.trim_threshold),
                                       (_M_ARENA_MAX, settings.arena_max)))
    if not applied:
        LOG.warning("glibc refused a malloc setting of %s", settings)
    return applied


def single_threaded_numpy_blas() -> int:
    """Set every BLAS pool that is not torch's (numpy's and scipy's OpenBLAS) to one thread.
    Returns how many pools were set."""
    torch_libs = Path(torch.__file__).parent
    controller = ThreadpoolController()
    others = [c.filepath for c in controller.lib_controllers
              if c.user_api == "blas" and not Path(c.filepath).is_relative_to(torch_libs)]
    if others:
        controller.select(filepath=others).limit(limits=1)
    return len(others)


def configure_process(*, malloc: bool = True, blas: bool = True) -> None:
    """The settings of the module docstring, for a process that runs torch detections or
    training; ``malloc`` / ``blas`` False leaves that one at its default (the benches' A/B)."""
    if malloc:
        retain_freed_memory()
    if blas:
        single_threaded_numpy_blas()


def add_default_flags(parser: argparse.ArgumentParser) -> None:
    """--malloc-defaults and --blas-defaults, which a bench passes on to ``configure_process``."""
    parser.add_argument("--malloc-defaults", action="store_true",
                        help="keep glibc's malloc defaults (the CLIs retain freed memory)")
    parser.add_argument("--blas-defaults", action="store_true",
                        help="keep numpy's BLAS pool at one thread a core (the CLIs set it to one)")
