"""sb3_marlsec.marl.malloc: glibc's thresholds raised for a training process; bad sizes refused by value."""

from __future__ import annotations

import platform
import resource

import pytest
import torch as th

from sb3_marlsec.marl.malloc import MMAP_THRESHOLD_MAX, retain_freed_memory


def _faults_of_repeated_blocks() -> int:
    for _ in range(3):  # blocks of an update's size, freed at once (the first ones may grow the heap)
        th.empty(3, 1024, 64).fill_(1.0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        th.empty(3, 1024, 64).fill_(1.0)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_retain_freed_memory_stops_page_faults_of_repeated_tensors():
    # glibc's initial thresholds (128 KiB): every 0.8 MB block is a fresh mmap, 192 new pages each time
    assert retain_freed_memory(mmap_threshold=128 * 1024, trim_threshold=128 * 1024) is True
    fresh = _faults_of_repeated_blocks()
    assert fresh >= 20 * 100
    assert retain_freed_memory() is True  # the defaults, as marlsec train-team sets them
    assert _faults_of_repeated_blocks() < fresh / 4  # the same blocks come back from the heap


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
