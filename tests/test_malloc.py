"""sb3_marlsec.marl.malloc: glibc's thresholds raised for a training process; bad sizes refused by value."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from sb3_marlsec.marl.malloc import MMAP_THRESHOLD_MAX, retain_freed_memory

_FAULTS = """
import resource, sys
import torch as th
from sb3_marlsec.marl.malloc import retain_freed_memory
assert retain_freed_memory(**eval(sys.argv[1])) is True
for _ in range(3):  # blocks of an update's size, freed at once (the first ones grow the heap)
    th.empty(3, 1024, 64).fill_(1.0)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    th.empty(3, 1024, 64).fill_(1.0)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults_of_repeated_blocks(**kwargs: int) -> int:
    """Page faults of 20 fresh 0.8 MB tensors in a new process (this one's heap is already large)."""
    done = subprocess.run(
        [sys.executable, "-c", _FAULTS, repr(kwargs)], capture_output=True, text=True, check=True, timeout=120
    )
    return int(done.stdout.split()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_retain_freed_memory_stops_page_faults_of_repeated_tensors():
    # glibc's initial thresholds (128 KiB): every 0.8 MB block is a fresh mmap, 192 new pages each time
    fresh = _faults_of_repeated_blocks(mmap_threshold=128 * 1024, trim_threshold=128 * 1024)
    assert fresh >= 20 * 100
    assert _faults_of_repeated_blocks() < fresh / 4  # the defaults, as marlsec train-team sets them


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mmap_threshold": 0}, "mmap_threshold must be in 1..33554432 bytes, got 0"),
        ({"mmap_threshold": MMAP_THRESHOLD_MAX + 1}, "got 33554433"),
        ({"trim_threshold": -5}, "trim_threshold must be in 1..2147483647 bytes, got -5"),
    ],
)
def test_retain_freed_memory_refuses_bad_sizes(kwargs, message):
    with pytest.raises(ValueError, match=message):
        retain_freed_memory(**kwargs)
