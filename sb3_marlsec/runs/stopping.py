"""A requested stop for the training loops: SIGTERM or Ctrl-C ends a run at its next safe point.

``marlsec train-team`` and ``marlsec train`` checkpoint what was trained when they stop. A signal that
raised at once could land mid-update or between two checkpoint files, leaving a checkpoint that resumes,
but not as the uninterrupted run would (or files from two moments). Inside :class:`StopRequest` the first
SIGTERM or SIGINT only records the request; the loop's callback reads :attr:`StopRequest.requested` at the
points where it also writes its periodic checkpoints and stops there. A second signal raises
``KeyboardInterrupt`` at once, for a user who will not wait. Not nestable: an inner request keeps the
signals it catches to itself (the outer one's handler is put back on exit).
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequest:
    """Context manager: while active, SIGTERM/SIGINT request a stop (main thread only; elsewhere Python
    cannot set handlers and the defaults stay).

    :param where: where the loop stops, for the message printed on the first signal.
    """

    def __init__(self, where: str) -> None:
        self.where = where
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signal is not None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signal is not None:  # asked twice: stop at once
            raise KeyboardInterrupt(f"signal {signum}")
        self.signal = signum
        print(f"signal {signum}: stopping at {self.where} (again to stop at once)", file=sys.stderr)

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = {signum: signal.signal(signum, self._handle) for signum in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def raise_if_requested(self, what: str) -> None:
        """After the run saved itself: turn a requested stop into ``KeyboardInterrupt`` (the CLI's exit 130,
        "rerun with --resume")."""
        if self.signal is not None:
            raise KeyboardInterrupt(f"signal {self.signal}: {what}")
