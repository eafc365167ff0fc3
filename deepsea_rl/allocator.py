"""Process-wide memory-allocator setting for the entry points (Linux with glibc only).

Batched rollouts allocate and free the same batch-sized tensors at every control step (an
evaluation batch of 4000 envs: 64 KiB per ``[n, 4]`` physics tensor, 1.3 MiB per actor
activation). glibc's ``malloc`` serves blocks above its mmap threshold with ``mmap`` and hands
them back with ``munmap``, and returns the free top of its heap to the OS above its trim
threshold, so many of those tensors fault their pages in afresh, zero-filled by the kernel. For
8 x 500 multidir that is ~0.46 M page faults. :func:`reuse_freed_memory` raises both thresholds
(``mallopt``), so freed blocks stay in the process for the next step: ~0.12 M faults, 1.11x for
the protocol alone in a fresh process and ~1.04x for a whole ``evaluate.py protocol=multidir``
(bench/README.md, "Freed memory kept for reuse"). The arithmetic is untouched, so every result
is bit-identical; peak memory grows by ~4 %.

``train.py``, ``evaluate.py`` and the population members call it at start. It is a no-op off
glibc, and ``DEEPSEA_RL_MALLOC_TUNING=0`` in the environment leaves the allocator as it is.
The library never calls it on import: changing a process's allocator is the program's decision.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["MMAP_THRESHOLD_BYTES", "OPT_OUT_ENV", "TRIM_THRESHOLD_BYTES", "reuse_freed_memory"]

OPT_OUT_ENV = "DEEPSEA_RL_MALLOC_TUNING"
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024  # glibc's largest allowed value on 64-bit
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024
_M_TRIM_THRESHOLD = -1  # <malloc.h>
_M_MMAP_THRESHOLD = -3


def reuse_freed_memory() -> bool:
    """Keep freed memory in the process for reuse (glibc ``mallopt``); ``True`` when applied.

    Sets ``M_MMAP_THRESHOLD`` to 32 MiB (blocks below it come from the heap, which also stops
    glibc's dynamic threshold) and ``M_TRIM_THRESHOLD`` to 1 GiB (the heap's free top is kept up
    to that much). Returns ``False`` and changes nothing off Linux/glibc or with
    ``DEEPSEA_RL_MALLOC_TUNING=0``.
    """
    if os.environ.get(OPT_OUT_ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc without mallopt
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    ok = (mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1) and ok
    return ok
