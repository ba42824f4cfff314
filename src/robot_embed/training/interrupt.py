"""Ctrl-C and SIGTERM during training: finish the step, save it, then stop.

Inside :func:`deferred_interrupts` the first SIGINT or SIGTERM only sets a flag that the
loop reads between steps, so a checkpoint is never written from a half-done optimizer
step; a second signal interrupts at once.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType


@contextmanager
def deferred_interrupts() -> Iterator[Callable[[], bool]]:
    """Yields ``interrupted()``: whether a SIGINT or SIGTERM arrived (main thread only;
    elsewhere signals keep their handlers and it is always False)."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    received: list[int] = []

    def handler(signum: int, frame: FrameType | None) -> None:
        if received:
            raise KeyboardInterrupt
        received.append(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: bool(received)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
