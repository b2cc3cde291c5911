"""The one executor behind every fan-out: cross-evaluation jobs, localizer runs, retrain scores.

``run_units(fn, units, parallel, ...)`` calls ``fn(*unit)`` for every unit (a tuple of
picklable arguments; ``fn`` a top-level function, so every backend ships it by reference) and
returns the results in the order of ``units``, whatever the backend and the order of
completion. ``shared``: one object that every unit needs (the feature tables of a
cross-evaluation); it is sent once per worker, not once per unit, and passed as the last
argument: ``fn(*unit, shared)``.

Backends (``parallel.backend`` of the config):

- ``sequential``: in this process, one unit after the other;
- ``threads``: ``n_jobs`` daemon threads of this process (numpy, XGBoost, torch and GTSAM
  release the GIL in their heavy parts);
- ``processes`` (the default): a pool of ``n_jobs`` spawn-started worker processes (not
  forked: a forked child inherits torch's and OpenMP's thread state);
- ``dask``: a Dask distributed client on ``parallel.address`` (a running scheduler, e.g.
  ``tcp://host:8786``), or without an address a ``LocalCluster`` of ``n_jobs`` worker processes
  with one thread each, closed afterwards. Workers must see the same artifact folders (a
  shared file system): units read their inputs from and write their stage folders there.

Progress: every ``parallel.progress_s`` seconds one log line (done/total, units reused from
the cache, elapsed, an estimate of the time left), whether stderr is a terminal, a file or a
pipe; on a terminal a tqdm bar replaces those lines. A last line gives the total.

Failures and interrupts: the first unit that raises stops the fan-out: units not started are
dropped, running ones stopped (worker processes ended; threads are abandoned: daemon threads
do not keep the interpreter alive), and the unit's exception is raised here unchanged. On
:class:`~.interrupts.Interrupted` the same happens and the exception gets one sentence saying
how many units finished (and whether their results are kept) and how many did not.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import logging
import multiprocessing
import os
import queue
import sys
import threading
import time
from typing import Any, Callable, Sequence

from gnss_outliers.features.lazy import lazy_module

from .config import ConfigError, Parallel
from .interrupts import (GRACE_S, Interrupted, end_processes, process_tree, signals_blocked,
                         worker_setup)

tqdm = lazy_module("tqdm")  # the progress bar on a terminal
distributed = lazy_module("distributed")  # parallel.backend: dask

log = logging.getLogger("gnss_outliers")

#: seconds between checks of the futures (bounds how late progress lines are)
POLL_S = 0.5


# --------------------------------------------------------------------------- in the workers

_worker_shared: Any = None
_worker_ready = False


def _setup_worker_process(shared=None) -> None:
    """Once per worker process: quiet signals, one compute thread, warnings-only logging."""
    global _worker_shared, _worker_ready
    worker_setup()
    _worker_shared = shared
    if _worker_ready:
        return
    _worker_ready = True
    logging.basicConfig(level=logging.WARNING)
    # one thread per worker: torch (and OpenMP) read this when first imported, which in a
    # worker that runs no model is never (importing torch here would cost seconds)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _call_in_pool(fn: Callable, args: tuple):
    """A unit in a process-pool worker; the shared object came with the initializer."""
    return fn(*args) if _worker_shared is None else fn(*args, _worker_shared)


def _call_in_dask(fn: Callable, args: tuple, shared):
    """A unit in a Dask worker thread; ``shared`` is the worker's copy of the scattered data."""
    _setup_worker_process(None)
    return fn(*args) if shared is None else fn(*args, shared)


# --------------------------------------------------------------------------- progress

def _clock(seconds: float) -> str:
    """``m:ss``, or ``h:mm:ss`` from an hour on."""
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"


class Progress:
    """Counts finished units; log lines every ``every_s`` (or a tqdm bar on a terminal)."""

    def __init__(self, desc: str, noun: str, total: int, every_s: float,
                 is_cached: Callable[[Any], bool] | None, kept: bool):
        self.desc, self.noun, self.total, self.every_s = desc, noun, total, every_s
        self.is_cached, self.kept = is_cached, kept
        self.done = self.cached = 0
        self.t0 = self.last = time.monotonic()
        self.bar = None
        if sys.stderr is not None and sys.stderr.isatty():
            self.bar = tqdm.tqdm(total=total, desc=desc, unit=noun.rstrip("s") or "unit",
                            leave=False)

    def finished(self, result) -> None:
        self.done += 1
        if self.is_cached is not None and self.is_cached(result):
            self.cached += 1
        if self.bar is not None:
            self.bar.update(1)

    def _reused(self) -> str:
        return f" ({self.cached} reused from the cache)" if self.is_cached else ""

    def tick(self) -> None:
        now = time.monotonic()
        if self.bar is not None or now - self.last < self.every_s or self.done == self.total:
            return
        self.last = now
        elapsed = now - self.t0
        left = (f"about {_clock(elapsed / self.done * (self.total - self.done))} left"
                if self.done else "time left unknown")
        log.info("%s: %d/%d %s done%s, %s elapsed, %s", self.desc, self.done, self.total,
                 self.noun, self._reused(), _clock(elapsed), left)

    def close(self, backend: str, workers: int) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.done == self.total:
            log.info("%s: %d %s done%s in %s (%s, %d worker%s)", self.desc, self.total,
                     self.noun, self._reused(), _clock(time.monotonic() - self.t0), backend,
                     workers, "" if workers == 1 else "s")

    def stopped_line(self) -> str:
        """What finished and what did not, for the interrupt message."""
        if not self.kept:
            fate = " (not kept: a rerun computes them again)"
        elif self.is_cached:
            fate = f" and cached ({self.cached} reused from an earlier run)"
        else:
            fate = " and cached"
        return (f"{self.desc}: {self.done} of {self.total} {self.noun} finished{fate}, "
                f"{self.total - self.done} not started or cancelled")


# --------------------------------------------------------------------------- backends

class _Sequential:
    """Runs a unit when it is submitted; the future is done on return."""

    workers = capacity = 1

    def __init__(self, shared):
        self.shared = shared

    def submit(self, fn, args) -> cf.Future:
        fut: cf.Future = cf.Future()
        fut.set_result(fn(*args) if self.shared is None else fn(*args, self.shared))
        return fut

    def wait(self, futures, timeout):
        return set(futures)

    def stop(self) -> None:
        pass

    close = stop


class _Threads:
    """``n`` daemon threads taking units from a queue (an abandoned unit cannot keep the
    interpreter alive after an interrupt, as ThreadPoolExecutor's joined threads would)."""

    def __init__(self, n: int, shared):
        self.workers = self.capacity = n
        self.shared = shared
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.submitted: list[cf.Future] = []
        self.threads = [threading.Thread(target=self._work, daemon=True,
                                         name=f"gnss-outliers-worker-{i}") for i in range(n)]
        for t in self.threads:
            t.start()

    def _work(self) -> None:
        while (item := self.queue.get()) is not None:
            fut, fn, args = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args) if self.shared is None else fn(*args, self.shared))
            except BaseException as exc:  # handed to the caller through the future
                fut.set_exception(exc)

    def submit(self, fn, args) -> cf.Future:
        fut: cf.Future = cf.Future()
        self.submitted.append(fut)
        self.queue.put((fut, fn, args))
        return fut

    def wait(self, futures, timeout):
        return cf.wait(futures, timeout, return_when=cf.FIRST_COMPLETED).done

    def stop(self) -> None:
        """Units not started are cancelled; running ones are left to their daemon threads."""
        for fut in self.submitted:
            fut.cancel()
        for _ in self.threads:
            self.queue.put(None)

    def close(self) -> None:
        for _ in self.threads:
            self.queue.put(None)
        for t in self.threads:
            t.join()


class _Processes:
    """A spawn-started ProcessPoolExecutor; the shared object goes to each worker once, by
    the initializer. Stopping ends the workers and their children (e.g. DDP ranks)."""

    def __init__(self, n: int, shared):
        self.workers, self.capacity = n, 2 * n
        self.before = {p.pid for p in multiprocessing.active_children()}
        self.pool = cf.ProcessPoolExecutor(max_workers=n,
                                           mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_setup_worker_process,
                                           initargs=(shared,))

    def submit(self, fn, args):
        with signals_blocked():  # a worker started here is born with SIGINT/SIGTERM blocked
            return self.pool.submit(_call_in_pool, fn, args)

    def wait(self, futures, timeout):
        return cf.wait(futures, timeout, return_when=cf.FIRST_COMPLETED).done

    def stop(self) -> None:
        pids = {p.pid for p in multiprocessing.active_children()} - self.before
        tree = process_tree(pids)  # before the workers die, or their children get re-parented
        self.pool.shutdown(wait=False, cancel_futures=True)
        end_processes(tree)
        self.pool.shutdown(wait=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


class _Dask:
    """A Dask distributed client: on ``address``, or on a LocalCluster of ``n`` worker
    processes (one thread each) that lives as long as this fan-out."""

    def __init__(self, n: int, shared, address: str | None):
        try:
            distributed.Client  # noqa: B018 (loads Dask distributed, an optional extra)
        except ImportError:
            raise ConfigError("parallel.backend 'dask' needs Dask distributed: "
                              "pip install 'gnss-outliers[distributed]'") from None
        self.distributed = distributed
        # the scheduler and nannies of a LocalCluster live in this process and log every
        # connection at INFO through the root logger; keep the warnings only
        self.logger = logging.getLogger("distributed")
        self.log_level = self.logger.level
        self.logger.setLevel(logging.WARNING)
        self.client = self.cluster = None
        self.cluster_pids: set[int] = set()
        self.submitted: list = []
        try:
            # the cluster's loop thread, and the worker processes it starts, inherit the block
            with signals_blocked():
                if address:
                    self.client = distributed.Client(address, timeout="30s")
                else:
                    before = {p.pid for p in multiprocessing.active_children()}
                    self.cluster = distributed.LocalCluster(
                        n_workers=n, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.ERROR)
                    self.cluster_pids = ({p.pid for p in multiprocessing.active_children()}
                                         - before)
                    self.client = distributed.Client(self.cluster)
            self.workers = max(1, sum(self.client.nthreads().values()))
            self.capacity = 2 * self.workers
            self.shared = (self.client.scatter(shared, broadcast=True, hash=False)
                           if shared is not None else None)
        except BaseException:
            self.stop()
            raise

    def submit(self, fn, args):
        fut = self.client.submit(_call_in_dask, fn, args, self.shared, pure=False)
        self.submitted.append(fut)
        return fut

    def wait(self, futures, timeout):
        try:
            self.distributed.wait(futures, timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            pass
        return {f for f in futures if f.done()}

    def stop(self) -> None:
        """Cancel every unit; end a LocalCluster's workers at once (a remote cluster's
        workers finish the unit they are running: Dask cannot stop a running task)."""
        # workers being ended make the cluster log warnings nobody asked for
        self.logger.setLevel(logging.CRITICAL)
        if self.client is not None and self.submitted:
            self.client.cancel(self.submitted, force=True)
        if self.cluster_pids:
            end_processes(process_tree(self.cluster_pids), grace_s=0.5)
        self.close(timeout=GRACE_S)

    def close(self, timeout: float | None = None) -> None:
        try:
            if self.client is not None:
                self.client.close(timeout=timeout)
            if self.cluster is not None:
                self.cluster.close(timeout=timeout)
        finally:
            self.logger.setLevel(self.log_level)


def _open(parallel: Parallel, n_units: int, shared):
    n = max(1, min(parallel.n_jobs, n_units))
    backend = parallel.backend
    if backend == "sequential" or (n == 1 and backend in ("threads", "processes")):
        return _Sequential(shared)
    if backend == "threads":
        return _Threads(n, shared)
    if backend == "processes":
        return _Processes(n, shared)
    if backend == "dask":
        return _Dask(n, shared, parallel.address)
    raise AssertionError(backend)  # the config admits no other


# --------------------------------------------------------------------------- the executor

def run_units(fn: Callable, units: Sequence[tuple], parallel: Parallel, *, shared=None,
              desc: str = "jobs", noun: str = "units", order: Sequence[int] | None = None,
              is_cached: Callable[[Any], bool] | None = None, kept: bool = True) -> list:
    """``[fn(*u) for u in units]`` (``fn(*u, shared)`` with ``shared``) on the backend of
    ``parallel``, in the order of ``units`` (see the module docstring).

    order: the order to start units in (e.g. longest first), default the given order;
    is_cached: tells from a result whether the unit was reused from the cache (counted in
    the progress lines); kept: whether finished units' results survive an interrupt (a unit
    that writes its own stage folder), for the interrupt message.
    """
    n = len(units)
    if not n:
        return []
    todo = collections.deque(range(n) if order is None else order)
    if sorted(todo) != list(range(n)):
        raise ValueError("order must be a permutation of the unit indices")
    results: list = [None] * n
    progress = Progress(desc, noun, n, parallel.progress_s, is_cached, kept)
    pool = None
    running: dict = {}
    try:
        pool = _open(parallel, n, shared)
        while todo or running:
            while todo and len(running) < pool.capacity:
                i = todo.popleft()
                running[pool.submit(fn, units[i])] = i
            for fut in pool.wait(list(running), POLL_S):
                i = running.pop(fut)
                results[i] = fut.result()
                progress.finished(results[i])
            progress.tick()
    except BaseException as exc:
        if pool is not None:
            pool.stop()
        if isinstance(exc, Interrupted) and exc.progress is None:
            exc.progress = progress.stopped_line()
        progress.close(parallel.backend, pool.workers if pool is not None else 0)
        raise
    pool.close()
    progress.close(parallel.backend, pool.workers)
    return results
