"""The timing harness shared by the speed benchmarks in this folder.

The benchmarks run as ``python benchmarks/NAME.py`` (from any folder: Python puts the script's own folder,
this one, first on ``sys.path``) and import it as ``from harness import ...``.

- :func:`parser`: the ``argparse`` parser every benchmark starts from, its description the script's
  docstring, printed as written;
- :class:`Stopwatch`: ``perf_counter`` seconds of one span (a training run, a loop written out in place);
- :func:`per_call`: seconds per call of a function over ``n`` calls after one warm-up call;
- :func:`interleaved`: a baseline and its candidates timed in the same rounds, the order reversed every
  other round (or kept, ``alternate=False``), one result per method and round;
- :func:`ratios` and :func:`summarize`: the per-round ratios of two methods and their median and quartiles
  (the benchmarks print the median of the per-round ratios, not the quotient of two medians, so that the
  drift of a busy machine's speed between rounds cancels within each ratio).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, TypeVar

T = TypeVar("T")


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser whose ``--help`` prints ``doc`` (the script's docstring) as written."""
    return argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


class Stopwatch:
    """``with Stopwatch() as clock: ...`` then ``clock.seconds``: the span's ``perf_counter`` seconds."""

    def __init__(self) -> None:
        self.start = 0.0
        self.seconds = 0.0

    def __enter__(self) -> Stopwatch:
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self.start


def per_call(fn: Callable[[], object], n: int) -> float:
    """Seconds per call of ``fn`` over ``n`` calls, after one untimed warm-up call (``1 / per_call`` is
    the calls per second)."""
    fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def interleaved(
    methods: Sequence[Callable[[int], T]], rounds: int, *, alternate: bool = True
) -> list[list[T]]:
    """Run every method once per round, ``methods[i](round)``; with ``alternate`` the order is reversed in
    every odd round (first, second, ... in round 0; ..., second, first in round 1). Returns one list per
    method, in the order of ``methods``, of its results in round order."""
    results: list[list[T]] = [[] for _ in methods]
    order = list(range(len(methods)))
    for r in range(rounds):
        for i in order if not (alternate and r % 2) else order[::-1]:
            results[i].append(methods[i](r))
    return results


def ratios(numerators: Sequence[float], denominators: Sequence[float]) -> list[float]:
    """The per-round ratios ``numerators[r] / denominators[r]``."""
    if len(numerators) != len(denominators):
        raise ValueError(f"{len(numerators)} numerators but {len(denominators)} denominators")
    return [a / b for a, b in zip(numerators, denominators, strict=True)]


@dataclass(frozen=True)
class Summary:
    """The median and quartiles of one benchmark figure over its rounds."""

    median: float
    q1: float
    q3: float
    n: int


def summarize(values: Sequence[float], quartiles: Literal["exclusive", "inclusive"] = "exclusive") -> Summary:
    """Median and quartiles of ``values``. ``quartiles`` is the method of :func:`statistics.quantiles`:
    ``"exclusive"`` (its default, positions ``k (n + 1) / 4``) or ``"inclusive"`` (positions
    ``1 + k (n - 1) / 4``, the linear interpolation of ``numpy.percentile``'s default). One value is its
    own median and quartiles."""
    if not values:
        raise ValueError("no values to summarize")
    if len(values) == 1:
        return Summary(values[0], values[0], values[0], 1)
    q1, _, q3 = statistics.quantiles(values, n=4, method=quartiles)
    return Summary(statistics.median(values), q1, q3, len(values))
