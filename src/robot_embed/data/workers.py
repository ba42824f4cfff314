"""Worker processes that die with their parent, whatever kills it.

Each worker asks the kernel to SIGKILL it when its parent dies (Linux
``PR_SET_PDEATHSIG``), and a watchdog thread checks the parent every half second as well
(the portable fallback, and a guard for a parent that died before the worker started).
Workers ignore SIGINT (a Ctrl-C reaches the whole process group): the parent owns
interruption and kills the workers.
So a killed ``generate`` never leaves orphans that go on writing shards into a folder that
another generation may reuse.

Hand-written rather than ``multiprocessing.Pool``: a job here carries a shard's robots
(hundreds of kB, more than a pipe holds), and ``Pool.terminate()`` can then wait forever
for its task thread, blocked writing a job that no worker will read (a SIGTERM sometimes
took over 60 s to end ``generate``). Each worker here has a pipe of its own, gets a job
only when it is idle, and stopping early is one SIGKILL per worker: no locks are shared.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from multiprocessing import get_context
from multiprocessing.connection import Connection, wait
from typing import Any, TypeVar

T = TypeVar("T")
_PR_SET_PDEATHSIG = 1


def _die_with(parent: int) -> None:
    """Tie this process's life to ``parent``'s."""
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


def _serve(function: Callable[[Any], Any], connection: Connection, parent: int) -> None:
    """A worker's loop: ``function(job)`` for each job received, until ``None``; sends
    ``(True, result)`` or ``(False, exception)``."""
    _die_with(parent)
    while (job := connection.recv()) is not None:
        try:
            reply: tuple[bool, Any] = (True, function(job))
        except Exception as error:  # the parent re-raises it
            reply = (False, error)
        try:
            connection.send(reply)
        except (pickle.PicklingError, TypeError, AttributeError):
            connection.send((False, RuntimeError(repr(reply[1]))))


def run_parallel(function: Callable[[Any], T], jobs: Iterable[Any], workers: int) -> Iterator[T]:
    """``function(job)`` for every job, in ``workers`` spawned processes, results in
    completion order. A worker's exception is raised here; if the caller stops early (an
    exception, an interrupt, a closed generator) the workers are killed at once."""
    context = get_context("spawn")
    queue = iter(list(jobs))
    started: list[tuple[Any, Connection]] = []
    try:
        for _ in range(workers):
            mine, theirs = context.Pipe()
            process = context.Process(
                target=_serve, args=(function, theirs, os.getpid()), daemon=True
            )
            process.start()
            theirs.close()
            started.append((process, mine))
        busy: dict[Any, Connection] = {}  # sentinel or connection -> connection
        for process, connection in started:
            job = next(queue, None)
            if job is None:
                connection.send(None)
                continue
            connection.send(job)
            busy[connection] = connection
            busy[process.sentinel] = connection
        while busy:
            for ready in wait(list(busy)):
                connection = busy.get(ready)
                if connection is None or not connection.poll():
                    if connection is not None and ready is not connection:
                        raise RuntimeError("a worker process died before it sent its result")
                    continue
                try:
                    ok, value = connection.recv()
                except EOFError:
                    raise RuntimeError("a worker process died while sending its result") from None
                if not ok:
                    raise value
                yield value
                job = next(queue, None)
                connection.send(job)
                if job is None:
                    for key in [k for k, c in busy.items() if c is connection]:
                        del busy[key]
    finally:
        for process, connection in started:
            if process.exitcode is None:
                process.kill()
            process.join()
            connection.close()
