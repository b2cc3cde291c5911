"""The live descendants of a process, for tests that no worker outlives its fan-out."""

from __future__ import annotations

import psutil


def live_descendants(pid: int | None = None) -> set[int]:
    """Pids of the live (not zombie) descendants of ``pid`` (default: this process), but
    multiprocessing's resource tracker, which lives as long as the process that started it."""
    out = set()
    for p in psutil.Process(pid).children(recursive=True):
        try:
            if p.status() != psutil.STATUS_ZOMBIE and not any(
                    "resource_tracker" in part for part in p.cmdline()):
                out.add(p.pid)
        except psutil.NoSuchProcess:
            continue
    return out


def wait_gone(pids: set[int], timeout_s: float = 10.0) -> set[int]:
    """The pids of ``pids`` still alive (not zombies) after waiting up to ``timeout_s``."""
    procs = []
    for pid in pids:
        try:
            procs.append(psutil.Process(pid))
        except psutil.NoSuchProcess:
            continue
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    return {p.pid for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE}
