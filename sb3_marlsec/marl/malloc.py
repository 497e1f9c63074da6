"""Keep freed memory in the process for the next update (glibc's ``mallopt``).

An update makes the same large tensors again and again (MADDPG's ``[agents, 1024, hidden]`` activations and
gradients, about 0.8 MB each). glibc's ``malloc`` hands blocks of that size out as fresh ``mmap`` pages or
trims them from the heap when they are freed, so every update touches new pages: hundreds of page faults
per update, several microseconds each on a VM, and writes into memory that is not in any cache.
:func:`retain_freed_memory` raises the ``mmap`` and trim thresholds (``M_MMAP_THRESHOLD``,
``M_TRIM_THRESHOLD``; ``man 3 mallopt``), so freed blocks stay in the heap and are reused. The numbers
computed do not change (the same operations on the same values), only where they are stored; the process
keeps up to ``trim_threshold`` bytes of freed memory instead of returning it to the system.
``benchmarks/maddpg_speed.py --malloc`` measures it.
"""

from __future__ import annotations

import ctypes
import platform

M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
M_MMAP_THRESHOLD = -3
# glibc's ceiling for M_MMAP_THRESHOLD: 32 MiB on 64-bit systems, 512 KiB on 32-bit ones
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024 if ctypes.sizeof(ctypes.c_void_p) == 8 else 512 * 1024


def retain_freed_memory(
    mmap_threshold: int = MMAP_THRESHOLD_MAX, trim_threshold: int = 1024 * 1024 * 1024
) -> bool:
    """Keep freed blocks below ``mmap_threshold`` bytes in the heap, and up to ``trim_threshold`` bytes of
    free heap in the process. Process-wide; call it once, in a process that trains.

    :return: whether both took effect (``False`` where the C library is not glibc: macOS, Windows, musl).
    """
    if not 0 < mmap_threshold <= MMAP_THRESHOLD_MAX:
        raise ValueError(f"mmap_threshold must be in 1..{MMAP_THRESHOLD_MAX} bytes, got {mmap_threshold}")
    if not 0 < trim_threshold < 2**31:
        raise ValueError(f"trim_threshold must be in 1..{2**31 - 1} bytes, got {trim_threshold}")
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    mallopt = ctypes.CDLL(None).mallopt  # the process's own C library
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, mmap_threshold)) and bool(mallopt(M_TRIM_THRESHOLD, trim_threshold))
