"""Worker processes that die with their parent, whatever kills it.

Each worker asks the kernel to SIGKILL it when its parent dies (Linux
``PR_SET_PDEATHSIG``), and a watchdog thread checks the parent every half second as well
(the portable fallback, and a guard for a parent that died before the worker started).
Workers ignore SIGINT (a Ctrl-C reaches the whole process group): the parent owns
interruption and terminates the pool.
So a killed ``generate`` never leaves orphans that go on writing shards into a folder that
another generation may reuse.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from multiprocessing import get_context
from typing import Any, TypeVar

T = TypeVar("T")
_PR_SET_PDEATHSIG = 1


def _die_with(parent: int) -> None:
    """Pool initializer: tie this process's life to ``parent``'s."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    name = ctypes.util.find_library("c")
    if name is not None and hasattr(signal, "SIGKILL"):
        with contextlib.suppress(OSError, AttributeError):  # not Linux: the watchdog alone
            ctypes.CDLL(name, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()


def run_parallel(function: Callable[[Any], T], jobs: Iterable[Any], workers: int) -> Iterator[T]:
    """``function(job)`` for every job, in ``workers`` spawned processes, results in
    completion order. The pool is terminated (not drained) if the caller stops early."""
    context = get_context("spawn")
    pool = context.Pool(workers, initializer=_die_with, initargs=(os.getpid(),))
    try:
        yield from pool.imap_unordered(function, jobs)
        pool.close()
    finally:
        pool.terminate()
        pool.join()
