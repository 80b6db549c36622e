"""Helpers on this process as the operating system sees it (allocator, limits)."""

from __future__ import annotations

import ctypes
import gc


def release_memory() -> bool:
    """Hand the memory a finished computation freed back to the system.

    A training run leaves tens of MB of freed blocks in the allocator's arenas
    (one per worker thread), which the kernel keeps holding for as long as the
    page is open: measured here, training all seven models left 433 MB, 379 MB
    after this. Runs the garbage collector, then glibc's ``malloc_trim(0)``.

    Returns
    -------
    bool
        True when ``malloc_trim`` ran (glibc); False elsewhere (macOS, musl,
        Windows), where only the garbage collector ran.
    """
    gc.collect()
    try:
        trim = ctypes.CDLL(None).malloc_trim  # the process's own C library
    except (OSError, AttributeError, TypeError):
        return False
    trim(0)
    return True
