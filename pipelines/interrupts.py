"""Stopping on SIGINT and SIGTERM: one exception in the parent, quiet workers, no process left.

The command line installs :func:`stop_on_signals` around every command. The first SIGINT or
SIGTERM raises :class:`Interrupted` in the main thread; it is a ``BaseException`` (like
``KeyboardInterrupt``) so that no ``except Exception`` swallows it, and no library treats it
as a Ctrl-C of its own. Later signals, while the command shuts down, are ignored. The
executor (``pipelines/executor.py``) catches it, cancels what has not started, ends its
workers and adds to the exception one sentence saying what finished; the command line
prints that one line and exits with 128 + the signal number (130 for SIGINT, 143 for SIGTERM).
When the command ends after a signal, any child process it started that is still alive is
ended as well, and further stop signals stay ignored until the process exits.

Worker processes are started with both signals blocked (:func:`signals_blocked`: a blocked
signal mask is inherited across ``fork`` and ``exec``), so a Ctrl-C that the terminal sends to
the whole process group cannot raise ``KeyboardInterrupt`` in a worker that is still importing;
:func:`worker_setup` then ignores SIGINT for good (the parent decides when workers stop) and
restores the default SIGTERM, which is how the parent ends them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

from gnss_outliers.features.lazy import lazy_module

# only the stop path reads them (ending a run's child processes)
multiprocessing = lazy_module("multiprocessing")
psutil = lazy_module("psutil")

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: seconds a process gets between SIGTERM and SIGKILL
GRACE_S = 2.0

_stopping = threading.Event()
_previous: dict = {}


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; ``progress`` says what finished (set by the executor)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)
        self.progress: str | None = None

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def __str__(self) -> str:
        done = self.progress or ("the stages that finished stay cached; the one that was "
                                 "running is redone by a rerun")
        return f"interrupted by {self.signal_name}: {done}"


def _raise_once(signum, frame):
    if _stopping.is_set():
        return  # already shutting down: a second Ctrl-C changes nothing
    _stopping.set()
    raise Interrupted(signum)


@contextlib.contextmanager
def stop_on_signals():
    """Raise :class:`Interrupted` on the first SIGINT/SIGTERM while inside (main thread
    only). On the way out the previous handlers come back; after a signal, instead, every
    child process started inside that is still alive is ended and both signals stay ignored
    (:func:`restore_handlers` puts the previous handlers back)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = _descendant_pids()   # not to be ended: this process's children from before
    _stopping.clear()
    previous = {s: signal.signal(s, _raise_once) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        if _stopping.is_set():
            # the process is on its way out: further stop signals are ignored by the kernel
            # (SIG_IGN: the interpreter's exit resets Python-level handlers to the default,
            # and a second Ctrl-C would then kill it); restore_handlers undoes this
            for s, h in previous.items():
                _previous.setdefault(s, h)
                signal.signal(s, signal.SIG_IGN)
            end_processes([p for p in _descendants_procs()
                           if p.pid not in before and not _is_resource_tracker(p)])
        else:
            for s, h in previous.items():
                signal.signal(s, h)


def restore_handlers() -> None:
    """Put back the handlers that :func:`stop_on_signals` replaced before a signal stopped it
    (for a program that goes on after an interrupted command, e.g. a test)."""
    for s, h in _previous.items():
        signal.signal(s, h)
    _previous.clear()
    _stopping.clear()


@contextlib.contextmanager
def signals_blocked():
    """Block SIGINT and SIGTERM in this thread while it starts child processes: they are
    born with both blocked. A signal that arrives meanwhile is handled when the block ends
    (or at once by another thread of this process that does not block it)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def worker_setup() -> None:
    """In a worker: SIGINT ignored, SIGTERM back to its default, both unblocked.

    In a thread other than the main one (a Dask worker runs tasks in threads) only SIGTERM
    is unblocked for that thread; SIGINT stays blocked in every thread."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    else:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGTERM,))


def _descendants_procs() -> list[psutil.Process]:
    try:
        return psutil.Process(os.getpid()).children(recursive=True)
    except psutil.Error:  # pragma: no cover - this process always exists
        return []


def _is_resource_tracker(p: psutil.Process) -> bool:
    """multiprocessing's resource tracker: it exits by itself when this process does, and
    ending it first would make the interpreter's exit warn about leaked semaphores."""
    try:
        return any("resource_tracker" in part for part in p.cmdline())
    except psutil.Error:
        return False


def _descendant_pids() -> set[int]:
    """Pids of this process's descendants: on Linux from each thread's ``children`` file in
    /proc (a few reads, where psutil would be imported and list every process), else
    through psutil."""
    me = os.getpid()
    if not os.path.exists(f"/proc/{me}/task/{me}/children"):
        return {p.pid for p in _descendants_procs()}
    out: set[int] = set()
    todo = [me]
    while todo:
        pid = todo.pop()
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:             # the process is gone (it has no descendants then)
            continue
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/children", "rb") as f:
                    kids = [int(k) for k in f.read().split()]
            except OSError:         # the thread is gone
                continue
            todo.extend(k for k in kids if k not in out)
            out.update(kids)
    return out


def process_tree(pids) -> list[psutil.Process]:
    """The processes ``pids`` and all their descendants (those still alive)."""
    out: dict[int, psutil.Process] = {}
    for pid in pids:
        try:
            p = psutil.Process(pid)
            for q in (p, *p.children(recursive=True)):
                out[q.pid] = q
        except psutil.NoSuchProcess:
            continue
    return list(out.values())


def end_processes(procs: list[psutil.Process], grace_s: float = GRACE_S) -> None:
    """SIGTERM ``procs``, wait up to ``grace_s``, SIGKILL what is left, and reap them.

    A child that ``multiprocessing`` started is waited for through its own ``Process``
    object: reaped behind multiprocessing's back, it would look alive to it forever (a
    process pool's manager thread would then never finish, and neither would the exit)."""
    started_here = {p.pid: p for p in multiprocessing.active_children()}
    for p in procs:
        with contextlib.suppress(psutil.Error):
            p.terminate()
    alive = _wait(procs, started_here, grace_s)
    for p in alive:
        with contextlib.suppress(psutil.Error):
            p.kill()
    _wait(alive, started_here, grace_s)


def _wait(procs: list[psutil.Process], started_here: dict, timeout_s: float):
    """The processes of ``procs`` still alive after waiting up to ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    for p in procs:
        if p.pid in started_here:
            started_here[p.pid].join(max(0.0, deadline - time.monotonic()))
    others = [p for p in procs if p.pid not in started_here]
    _, alive = psutil.wait_procs(others, timeout=max(0.0, deadline - time.monotonic()))
    return [p for p in procs if p.pid in started_here and started_here[p.pid].is_alive()] + alive
