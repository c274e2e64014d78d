"""Keep freed memory in the process, so that a training update does not page-fault its buffers in
anew every time.

Why: an update allocates and frees the same few-megabyte tensors hundreds of times (a chunk's
activations, the grid's corner indices). glibc hands a block of over 128 KB to the kernel with
its own mmap and returns it on free (the threshold rises as such blocks are freed, up to 32 MB,
but not reliably), and gives back the heap's free top past a trim threshold. Each new block is
then touched in page by page: a 4 KB minor fault each, a trap into the kernel that zeroes the
page. With blocks of up to 256 MB taken from the heap, and up to 512
MB of free top kept, they are reused as they are: on a 2-core AMD EPYC a training update faulted
40-70 times instead of 8,000 (fast preset) or 65,000 (paper) and took 8-10 % less time; the
grid's own passes over 4,096-point chunks took 1.5-2.4x as long with glibc's defaults
(see D8).

Set by the CLI (process.configure_process), through mallopt (glibc reads its MALLOC_* variables
only when the process starts). A user's own MALLOC_MMAP_THRESHOLD_ or MALLOC_TRIM_THRESHOLD_
is kept, and RNBF_KEEP_FREED_MEMORY=0 leaves glibc's defaults. Elsewhere than glibc, nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys

MMAP_THRESHOLD = 256 << 20  # blocks at most this large come from the heap, not their own mmap
TRIM_THRESHOLD = 512 << 20  # free memory at the heap's top kept, up to this much
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameter numbers (malloc.h)
_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")


def keep_freed_memory() -> bool:
    """Apply the settings above; True if they were applied."""
    if not sys.platform.startswith("linux") or os.environ.get("RNBF_KEEP_FREED_MEMORY", "1") == "0":
        return False
    if any(name in os.environ for name in _USER_SETTINGS):
        return False
    try:
        # the process's own symbols, the loaded libc's among them: ctypes.util.find_library would
        # run ldconfig, 30 ms on every import (and `rnbf --help` is meant to be instant)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
