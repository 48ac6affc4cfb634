"""How many worker processes a stage may start: the cores this process may use, and of them the
ones the machine leaves idle.

On a machine shared with other sessions, Linux gives each session one share of the cores
whatever its number of processes (the scheduler's autogroups): workers then only add their own
cost (the fork, pickling, each process' warm-up; +1.2 s of CPU for `lpvfmu generate`, measured)
and the stage is faster in one process. On idle cores they divide the wall time.
"""

from __future__ import annotations

import math
import os
import sys


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def idle_cores() -> int:
    """The available cores less those busy with other work (the 1-minute load average, less
    this process): at least 1."""
    cores = available_cores()
    try:
        busy = max(0.0, os.getloadavg()[0] - 1.0)
    except (AttributeError, OSError):
        return cores
    return max(1, min(cores, cores - math.floor(busy + 0.5)))


# ---- interrupts and worker processes ----------------------------------------------------------
#
# SIGINT and SIGTERM stop a command with one line (cli.main prints it): the handler below raises
# KeyboardInterrupt or errors.Terminated in the main thread. Two moments must not be hit by it:
# the fork of a worker process (an exception raised inside the interpreter's fork hooks is
# printed and swallowed, and the command ran on) and the cleanup after the first signal (a
# second one would interrupt it). Inside `deferred_interrupts` a signal is noted and raised at
# its end; after the first signal the others are ignored.

_STATE = {"depth": 0, "pending": None, "interrupted": False}


def _on_signal(signum, frame) -> None:  # noqa: ARG001 (the signal module's signature)
    import signal

    from .errors import Terminated

    if _STATE["interrupted"]:
        return                          # the first signal's cleanup is running: let it end
    if _STATE["depth"] > 0:
        _STATE["pending"] = signum
        return
    _STATE["interrupted"] = True
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def install_interrupt_handlers() -> dict:
    """SIGINT and SIGTERM through `_on_signal` (main thread only; `python -m generator` does it
    before anything else); returns the previous handlers."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    _STATE.update(depth=0, pending=None, interrupted=False)
    sys.unraisablehook = _redeliver_unraisable_interrupt
    return {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}


def _redeliver_unraisable_interrupt(unraisable) -> None:
    """A signal that landed in a finalizer (a ZipFile's __del__ during garbage collection): the
    interpreter cannot raise it there and would print "Exception ignored in ..." with a traceback
    and go on, the interrupt lost. Instead the signal is sent again a moment later, to land in
    ordinary code; any other unraisable exception is printed as by default."""
    import signal
    import threading

    from .errors import Terminated

    kind = unraisable.exc_type
    if kind is not None and issubclass(kind, (KeyboardInterrupt, Terminated)) and _STATE["interrupted"]:
        _STATE["interrupted"] = False
        signum = signal.SIGTERM if issubclass(kind, Terminated) else signal.SIGINT
        threading.Timer(0.02, os.kill, (os.getpid(), signum)).start()
        return
    sys.__unraisablehook__(unraisable)


class deferred_interrupts:
    """A section that a signal does not interrupt: it is raised when the section ends."""

    def __enter__(self):
        _STATE["depth"] += 1
        return self

    def __exit__(self, *exc) -> None:
        _STATE["depth"] -= 1
        if _STATE["depth"] == 0 and _STATE["pending"] is not None and not _STATE["interrupted"]:
            signum, _STATE["pending"] = _STATE["pending"], None
            if exc[0] is None:
                _on_signal(signum, None)


def _worker_start() -> None:
    """In a worker process: the parent decides about an interrupt (a Ctrl-C reaches the whole
    process group); a SIGTERM ends the worker as by default."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class WorkerPool:
    """A ProcessPoolExecutor whose workers are started with interrupts deferred and are killed
    (not waited for) when the block ends with an exception, e.g. Ctrl-C: a worker mid-task or
    blocked on the executor's pipe would otherwise keep the command from ending.

        >>> with WorkerPool(2) as pool:                               # doctest: +SKIP
        ...     futures = [pool.submit(f, x) for x in xs]
    """

    def __init__(self, workers: int):
        from concurrent.futures import ProcessPoolExecutor
        with deferred_interrupts():
            self.pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_start)

    def submit(self, fn, *args, **kwargs):
        with deferred_interrupts():         # the first submits fork the workers
            return self.pool.submit(fn, *args, **kwargs)

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.pool.shutdown(wait=True)
            return
        with deferred_interrupts():
            # the executor has no public way to stop a running task: its processes (a dict
            # of the standard library's executor) are killed, then it is shut down
            processes = list((getattr(self.pool, "_processes", None) or {}).values())
            self.pool.shutdown(wait=False, cancel_futures=True)
            for p in processes:
                try:
                    p.kill()
                except (OSError, ValueError):
                    pass
            for p in processes:
                p.join(timeout=5.0)
