"""Stop a long run cleanly on SIGINT / SIGTERM: the loop asks, the run finishes what it has.

The handler only records the signal, so an estimator is never cut off mid-update; the
loop checks `StopRequest.signum` between records and scores the part that ran. A second
signal raises KeyboardInterrupt at once (the user insists), and the atomic writers still
remove their temporary files on the way out.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["StopRequest", "stop_on_signals"]


class StopRequest:
    """Whether (and by which signal) the run was asked to stop."""

    def __init__(self) -> None:
        """Start with no stop requested."""
        self.signum: int | None = None

    @property
    def exit_code(self) -> int:
        """The shell's exit code for the signal (130 for SIGINT, 143 for SIGTERM), else 0."""
        return 128 + self.signum if self.signum is not None else 0


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """Turn SIGINT and SIGTERM into a `StopRequest` for the duration of the block.

    Returns:
        The request the loop polls (outside the main thread: one that never fires).
    """
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        del frame
        if request.signum is not None:
            raise KeyboardInterrupt
        request.signum = signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield request
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
