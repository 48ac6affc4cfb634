"""The engine: dask.distributed, a result cache per task key, a progress bar.

* A LocalCluster of `workers` processes (one thread each) by default; `scheduler=ADDRESS` uses
  an existing cluster (`dask scheduler` + `dask worker ... --nthreads 1`), waiting for
  `workers` of its workers when given.
* The FMUs reach every worker through a worker plugin (`FmuFiles`): written once into each
  worker's local directory, also on a worker that joins later.
* Every task has a deterministic key (a hash of the run configuration and the task's spec);
  its result is written to DIR/tasks/<key>.json as soon as it arrives, so a rerun with the same
  seed and options reads it back instead of recomputing it (it resumes).
* A worker lost mid-run: the scheduler reruns its tasks on the other workers (each future
  completes once); a task that ends as KilledWorker is resubmitted. Results are stored by key,
  so nothing is lost or counted twice.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

from distributed.diagnostics.plugin import WorkerPlugin

from ..errors import CampaignError, CampaignOptionError, LpvFmuError
from ..files import atomic_output
from .tasks import install_fmus

SCHEDULER_TIMEOUT = 10.0       # s to connect to an existing scheduler
WORKERS_TIMEOUT = 60.0         # s to wait for the requested number of its workers
WORKERS_POLL = 0.5             # s between the run loop's questions for the worker count
MAX_RESUBMISSIONS = 3          # per task, after the scheduler's own retries (KilledWorker)
ALLOWED_FAILURES = 1           # the scheduler's retries of a task that killed its worker (local)
TASKS_DIR = "tasks"


class FmuFiles(WorkerPlugin):
    """Installs the campaign's FMUs (sha -> (file name, bytes)) on every worker."""

    def __init__(self, files: Mapping[str, tuple[str, bytes]]):
        self.files = dict(files)
        digest = hashlib.sha256("".join(sorted(files)).encode()).hexdigest()
        self.name = f"lpvfmu-fmus-{digest[:16]}"

    def setup(self, worker) -> None:
        install_fmus(self.files, getattr(worker, "local_directory", None))


@dataclass(frozen=True)
class Task:
    key: str
    func: Callable
    args: tuple


def task_key(prefix: str, *parts) -> str:
    """A deterministic key from JSON-able parts (the same inputs give the same key)."""
    text = json.dumps(parts, sort_keys=True, default=_jsonable, allow_nan=True)
    return f"{prefix}-{hashlib.sha256(text.encode()).hexdigest()[:24]}"


def _jsonable(o):
    import numpy as np
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "to_json"):
        return o.to_json()
    raise TypeError(f"cannot hash {type(o).__name__}")


class ResultCache:
    """DIR/tasks/<key>.json, one file per finished task (written atomically)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def get(self, key: str) -> dict | None:
        path = self.folder / f"{key}.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None            # absent, or unreadable: recompute

    def put(self, key: str, value: dict) -> None:
        with atomic_output(self.folder / f"{key}.json") as tmp, open(tmp, "w") as fh:
            json.dump(value, fh, allow_nan=True)

    def keys(self) -> set[str]:
        return {p.stem for p in self.folder.glob("*.json")} if self.folder.is_dir() else set()


class Progress:
    """One line on stderr: a bar on a terminal, a line per 10 % otherwise."""

    def __init__(self, total: int, label: str, enabled: bool, stream=None):
        self.total, self.label, self.enabled = total, label, enabled and total > 0
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.last_decile = -1

    def update(self, done: int, workers: int) -> None:
        if not self.enabled:
            return
        frac = done / self.total
        text = (f"{self.label} [{'#' * int(30 * frac):<30}] {done}/{self.total} "
                f"({workers} workers, {time.perf_counter() - self.t0:.1f} s)")
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        elif int(10 * frac) > self.last_decile:
            self.last_decile = int(10 * frac)
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


class Engine:
    """A dask client on a local or an existing cluster, with the FMUs installed on its workers."""

    def __init__(self, client, cluster, kind: str, address: str):
        self.client, self.cluster, self.kind, self.address = client, cluster, kind, address
        self.cached = self.computed = self.resubmitted = 0
        self.max_workers = self.n_workers()
        self._polled = (time.monotonic(), self.max_workers)     # _workers_now's last answer
        self.worker_processes = True         # False: a local cluster of threads

    @classmethod
    def start(cls, *, workers: int | None, scheduler: str | None,
              files: Mapping[str, tuple[str, bytes]], processes: bool = True) -> "Engine":
        """Raises CampaignError (nothing started) for an unreachable scheduler.

        processes=False (a local cluster only): the workers are threads of this process. That
        is what the compiled engine wants: its loop runs without the GIL, the threads share the
        imported modules and start in a fraction of a second, and a crash inside an FMU is
        still caught per thread (cosim_runner.c). What threads give up is the isolation of an
        uncatchable failure (SIGKILL, memory exhaustion): it ends the campaign's process, where
        a worker process would be restarted; the finished tasks are cached, so a rerun resumes.
        The fmpy master (its FMI 2 logger is process-global) keeps processes."""
        from distributed import Client, LocalCluster

        if scheduler:
            address = _check_reachable(scheduler)
            try:
                client = Client(address, timeout=SCHEDULER_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as exc:
                raise CampaignOptionError("scheduler", f"cannot connect to a Dask scheduler "
                                          f"({_reason(exc)})", scheduler) from None
            engine = cls(client, None, "cluster", address)
            try:
                if workers:
                    client.wait_for_workers(workers, timeout=WORKERS_TIMEOUT)
                elif not client.scheduler_info().get("workers"):
                    client.wait_for_workers(1, timeout=WORKERS_TIMEOUT)
            except (TimeoutError, OSError):
                n = engine.n_workers()
                engine.close()
                raise CampaignOptionError("scheduler", f"{n} workers connected within "
                                          f"{WORKERS_TIMEOUT:g} s, {workers or 1} requested",
                                          scheduler) from None
        else:
            # one thread per worker process: the co-simulation master runs one run at a time;
            # the scheduler's HTTP server starts anyway: on a free loopback port, not on 8787
            # (threads talk through dask's in-process transport: no host to bind)
            where = {"host": "127.0.0.1"} if processes else {}
            import dask
            # a task whose run kills its worker (an FMU crash, the watchdog) is retried once:
            # the retry finds the run's journal entry and records it as failed (faults.py)
            # (a lower setting of the caller's is kept)
            allowed = min(ALLOWED_FAILURES, int(dask.config.get(
                "distributed.scheduler.allowed-failures", ALLOWED_FAILURES)))
            with dask.config.set({"distributed.scheduler.allowed-failures": allowed}):
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=processes, **where,
                                       dashboard_address="127.0.0.1:0",
                                       # the workers' own logs (heartbeats lost while the
                                       # cluster closes, "Compute Failed" with a traceback)
                                       # say nothing the campaign does not report itself
                                       silence_logs=logging.CRITICAL)
            client = Client(cluster)
            engine = cls(client, cluster, "local", cluster.scheduler_address)
            engine.worker_processes = processes
        try:
            client.register_plugin(FmuFiles(files))
        except Exception:
            engine.close()
            raise
        engine.max_workers = engine.n_workers()
        return engine

    def _workers_now(self) -> int:
        """n_workers() at most every WORKERS_POLL s: each asks the scheduler (a round trip), and
        asking per finished task cost more than the task on a busy machine."""
        now = time.monotonic()
        if now - self._polled[0] >= WORKERS_POLL:
            self._polled = (now, self.n_workers())
        return self._polled[1]

    def n_workers(self) -> int:
        try:
            return len(self.client.scheduler_info().get("workers", {}))
        except Exception:  # a scheduler gone away: report zero, the run loop says why
            return 0

    def describe(self) -> dict:
        return {"kind": self.kind, "scheduler": self.address, "workers": self.max_workers,
                "tasks_cached": self.cached, "tasks_computed": self.computed,
                "tasks_resubmitted": self.resubmitted,
                "workers_are": "processes" if self.worker_processes else "threads"}

    def run(self, tasks: Sequence[Task], cache: ResultCache | None, *, progress: bool,
            label: str) -> dict[str, dict]:
        """Results by key for every task: read from the cache or computed on the cluster."""
        from distributed import as_completed

        results: dict[str, dict] = {}
        todo: dict[str, Task] = {}
        for t in tasks:
            if t.key in results or t.key in todo:
                continue
            hit = cache.get(t.key) if cache is not None else None
            if hit is not None:
                results[t.key] = hit
                self.cached += 1
            else:
                todo[t.key] = t
        bar = Progress(len(results) + len(todo), label, progress)
        bar.update(len(results), self.n_workers())
        futures = self._submit(list(todo.values()))
        attempts = {k: 0 for k in todo}
        # results gathered as the futures finish (no round trip to the scheduler per result),
        # on this client's event loop (as_completed defaults to the default client's: with
        # several clients in a process their comms would be written from the wrong thread)
        queue = as_completed(list(futures), loop=self.client.loop, with_results=True,
                             raise_errors=False)
        try:
            for fut, value in queue:
                key = futures.pop(fut)
                if fut.status == "error":
                    exc = fut.exception()
                    if _worker_died(exc) and attempts[key] >= MAX_RESUBMISSIONS:
                        # the same task keeps killing its worker (an FMU crash the compiled
                        # engine could not catch, memory): stop instead of resubmitting forever
                        raise CampaignError(
                            f"{label}: task {key} killed its worker {attempts[key] + 1} times "
                            f"(each after the scheduler's own retries): an FMU crash or memory "
                            f"exhaustion in that run; see the workers' logs") from None
                    if _worker_died(exc):
                        attempts[key] += 1
                        self.resubmitted += 1
                        t = todo[key]
                        new = self.client.submit(t.func, *t.args,
                                                 key=f"{key}-resubmit{attempts[key]}")
                        futures[new] = key
                        queue.add(new)
                        continue
                    raise _user_error(exc) from None
                if fut.status == "cancelled":
                    raise CampaignError(f"{label}: the scheduler cancelled the tasks (lost the "
                                        f"connection?); rerun to resume")
                fut.release()
                if key not in results:           # one result per key, whoever delivered it
                    results[key] = value
                    self.computed += 1
                    if cache is not None:
                        cache.put(key, value)
                n = self._workers_now()
                self.max_workers = max(self.max_workers, n)
                bar.update(len(results), n)
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"{label}: lost the Dask scheduler ({_reason(exc)}); rerun to "
                                f"resume from the finished tasks") from None
        finally:
            bar.close()
            for fut in futures:
                fut.cancel()
        return results

    def _submit(self, tasks: Sequence[Task]) -> dict:
        """future -> task key; the tasks of one function (and number of arguments) go in one
        client.map call, a graph each, instead of one submission per task."""
        groups: dict[tuple, list[Task]] = {}
        for t in tasks:
            groups.setdefault((t.func, len(t.args)), []).append(t)
        futures = {}
        for (func, n_args), group in groups.items():
            if not n_args:
                futures.update({self.client.submit(func, key=t.key): t.key for t in group})
                continue
            columns = [[t.args[i] for t in group] for i in range(n_args)]
            for t, fut in zip(group, self.client.map(func, *columns, key=[t.key for t in group])):
                futures[fut] = t.key
        return futures

    def compute(self, func: Callable, *args):
        """One uncached task on the cluster (e.g. the trajectories of the worst case)."""
        return self.result(self.submit(func, *args))

    def submit(self, func: Callable, *args):
        """An uncached task started on the cluster; its value: `result`."""
        return self.client.submit(func, *args, pure=False)

    def result(self, fut):
        try:
            return fut.result()
        except Exception as exc:
            raise _user_error(exc) from None

    def close(self) -> None:
        # closing after an interrupt or a worker death, dask logs its workers' state changes
        # with tracebacks: none of them is the user's business at that point
        quiet = logging.getLogger("distributed")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            for thing in (self.client, self.cluster):
                if thing is not None:
                    try:
                        thing.close()
                    except Exception:  # closing after a lost scheduler: nothing left to do
                        pass
        finally:
            quiet.setLevel(level)


def _worker_died(exc) -> bool:
    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError
    return isinstance(exc, (KilledWorker, CommClosedError))


def _user_error(exc: BaseException) -> BaseException:
    if isinstance(exc, LpvFmuError):
        return exc
    if _worker_died(exc):
        return CampaignError(f"a task killed its worker ({type(exc).__name__}): an FMU crash or "
                             f"memory exhaustion; see the workers' logs")
    if isinstance(exc, ModuleNotFoundError):
        return CampaignError(f"a worker cannot import {exc.name!r}: install lpvfmu on every "
                             f"worker of the cluster")
    return exc


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def check_scheduler_address(address: str) -> tuple[str, str, int] | None:
    """(tcp://HOST:PORT, HOST, PORT) of a scheduler address, checked for its form and port
    range only (nothing is contacted: the options are checked before any work); None for
    another protocol."""
    addr = address if "://" in address else f"tcp://{address}"
    proto, _, rest = addr.partition("://")
    if proto != "tcp":
        return None
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit():
        raise CampaignOptionError("scheduler", "not an address tcp://HOST:PORT", address)
    if not 1 <= int(port) <= 65535:
        raise CampaignOptionError("scheduler", f"port {int(port)} is out of range (a TCP port "
                                               f"is 1 to 65535)", address)
    return addr, host, int(port)


def _check_reachable(address: str) -> str:
    """tcp://HOST:PORT (or HOST:PORT); refuses at once when nothing listens there."""
    parsed = check_scheduler_address(address)
    if parsed is None:
        return address
    addr, host, port = parsed
    try:
        with socket.create_connection((host, port), timeout=SCHEDULER_TIMEOUT):
            pass
    except OSError as exc:
        raise CampaignOptionError("scheduler", f"cannot connect to a Dask scheduler "
                                               f"({exc.strerror or _reason(exc)})", address) from None
    return addr


def environment_note() -> dict:
    load = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    return {"cpu_count": os.cpu_count(), "load_average_1min": load}


def finite_or_none(v):
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None
