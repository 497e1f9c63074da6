"""Summary statistics: every reported number carries its count and a 95% CI."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class MeanCI:
    """A sample mean with its two-sided 95% Student-t confidence half-width.

    :param mean: the sample mean.
    :param half_width: the CI is ``mean ± half_width`` (NaN for fewer than two samples).
    :param n: the number of samples.
    """

    mean: float
    half_width: float
    n: int

    def __post_init__(self) -> None:
        if self.n < 0:
            raise ValueError(f"n must be >= 0, got {self.n}")

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width

    def __str__(self) -> str:
        return f"{format_ci(self.mean, self.half_width)} (n={self.n})"


def format_ci(mean: float | None, half_width: float | None, digits: int = 3) -> str:
    """``"mean ± half_width"``, or ``"mean ± n/a"`` where there is no CI (one sample: the half-width is NaN,
    or ``null`` once written to JSON); ``"n/a"`` without a mean (no samples)."""
    if mean is None or not math.isfinite(mean):
        return "n/a"
    if half_width is None or not math.isfinite(half_width):
        return f"{mean:.{digits}f} ± n/a"
    return f"{mean:.{digits}f} ± {half_width:.{digits}f}"


def mean_ci(values: Iterable[float], confidence: float = 0.95) -> MeanCI:
    """Mean and Student-t confidence half-width of ``values``."""
    data = np.asarray(list(values), dtype=np.float64)
    n = int(data.size)
    if n == 0:
        return MeanCI(math.nan, math.nan, 0)
    if n == 1:
        return MeanCI(float(data[0]), math.nan, 1)
    sem = float(data.std(ddof=1)) / math.sqrt(n)
    half = float(stats.t.ppf(0.5 + confidence / 2.0, df=n - 1)) * sem
    return MeanCI(float(data.mean()), half, n)
