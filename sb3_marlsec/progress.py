"""Progress of a long command as plain lines, for output that is not a terminal (a log file, CI, a pipe).

A terminal gets a progress bar (SB3's, tqdm's); elsewhere a bar is noise, so the long commands print one line
each time another tenth of the work is done instead:

    train zero_sum: 30% (6000/20000 decisions), 41 s
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressLines:
    """Print ``label: NN% (done/total unit), T s`` each time another ``step`` of ``total`` is done.

    :param label: what is being done (the command and its object).
    :param total: the amount of work at 100%.
    :param unit: what ``total`` counts (env steps, decisions, cells).
    :param stream: where the lines go (default ``sys.stderr``).
    :param step: the fraction of ``total`` between two lines.
    """

    def __init__(
        self, label: str, total: int, *, unit: str = "", stream: TextIO | None = None, step: float = 0.1
    ) -> None:
        if total < 1:
            raise ValueError(f"total must be >= 1, got {total}")
        if not 0 < step <= 1:
            raise ValueError(f"step must be in (0, 1], got {step}")
        self.label, self.total, self.unit, self.step = label, int(total), unit, float(step)
        self.stream = stream
        self.start = time.perf_counter()
        self.done = 0
        self._next = 1

    def tick(self, n: int = 1) -> None:
        """Report ``n`` more units done."""
        self.done += n
        self.update(self.done)

    def update(self, done: int) -> None:
        """Report that ``done`` of ``total`` is finished (a running count, not an increment)."""
        self.done = done
        tenth = int(min(done, self.total) / self.total / self.step + 1e-9)
        if tenth < self._next:
            return
        self._next = tenth + 1
        unit = f" {self.unit}" if self.unit else ""
        seconds = time.perf_counter() - self.start
        percent = min(100, round(100 * tenth * self.step))
        print(
            f"{self.label}: {percent}% ({min(done, self.total)}/{self.total}{unit}), {seconds:.0f} s",
            file=self.stream or sys.stderr,
            flush=True,
        )
