"""The one executor: order, the shared object sent once per worker, failures, progress lines
and an interrupt in the middle of a process pool (the Dask backend: test_distributed.py)."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time

import pytest
from live_processes import live_descendants, wait_gone

from gnss_outliers.pipelines import interrupts
from gnss_outliers.pipelines.config import ExperimentConfig, Parallel
from gnss_outliers.pipelines.executor import run_units

BACKENDS = ("sequential", "threads", "processes")


class Shared:
    """A payload that counts how often this process unpickled it."""

    received = 0

    def __init__(self, offset: int):
        self.offset = offset

    def __setstate__(self, state):
        self.__dict__.update(state)
        type(self).received += 1


def slow_square(x: int, delay_s: float) -> int:
    time.sleep(delay_s)
    return x * x


def plus_shared(x: int, shared: Shared) -> tuple[int, int, int]:
    time.sleep(0.02)
    return x + shared.offset, os.getpid(), Shared.received


def fail_on(x: int, bad: int, marks: str) -> int:
    if x == bad:
        raise ValueError(f"unit {x} is bad")
    time.sleep(0.5)
    open(os.path.join(marks, str(x)), "w").close()
    return x


def sleep_and_report(x: int, delay_s: float, marks: str | None = None) -> dict:
    time.sleep(delay_s)
    if marks:
        open(os.path.join(marks, str(x)), "w").close()
    return {"x": x, "cached": x % 2 == 0}


@pytest.mark.parametrize("backend", BACKENDS)
def test_results_come_back_in_input_order(backend):
    # later units finish first: the order of completion must not leak into the result
    units = [(i, 0.05 * (5 - i)) for i in range(6)]
    before = live_descendants()
    out = run_units(slow_square, units, Parallel(backend=backend, n_jobs=3))
    assert out == [i * i for i in range(6)]
    assert live_descendants() <= before, "workers left behind"


@pytest.mark.parametrize("backend", BACKENDS)
def test_start_order_is_a_permutation(backend):
    units = [(i, 0.0) for i in range(4)]
    out = run_units(slow_square, units, Parallel(backend=backend, n_jobs=2), order=[3, 1, 0, 2])
    assert out == [0, 1, 4, 9]
    with pytest.raises(ValueError, match="permutation"):
        run_units(slow_square, units, Parallel(backend=backend), order=[0, 0, 1, 2])


def test_shared_object_goes_to_each_worker_once():
    out = run_units(plus_shared, [(i,) for i in range(12)], Parallel(n_jobs=2),
                    shared=Shared(100))
    assert [r[0] for r in out] == [100 + i for i in range(12)]
    pids = {r[1] for r in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    # every unit in a worker saw the payload unpickled exactly once in that process
    assert {r[2] for r in out} == {1}
    # in this process (sequential and threads) the object is passed, never copied
    before = Shared.received
    seq = run_units(plus_shared, [(1,), (2,)], Parallel(backend="threads", n_jobs=2),
                    shared=Shared(5))
    assert [r[0] for r in seq] == [6, 7] and Shared.received == before


@pytest.mark.parametrize("backend", BACKENDS)
def test_first_failure_is_raised_unchanged_and_stops_the_rest(backend, tmp_path):
    before = live_descendants()
    with pytest.raises(ValueError, match="unit 1 is bad"):
        run_units(fail_on, [(i, 1, str(tmp_path)) for i in range(12)],
                  Parallel(backend=backend, n_jobs=2))
    time.sleep(1.0)  # a unit that was left running would finish within this
    done = sorted(int(p.name) for p in tmp_path.iterdir())
    # at most the units already handed to the workers ran (2 per worker in flight), not 11
    assert len(done) <= 4 and 1 not in done, done
    assert not wait_gone(live_descendants() - before)


def test_progress_lines_without_a_terminal(caplog):
    caplog.set_level(logging.INFO, logger="gnss_outliers")
    out = run_units(sleep_and_report, [(i, 0.15) for i in range(6)],
                    Parallel(backend="sequential", progress_s=0.2), desc="demo", noun="runs",
                    is_cached=lambda r: r["cached"])
    assert [r["x"] for r in out] == list(range(6))
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("demo:")]
    middle = [s for s in lines if "elapsed" in s]
    assert middle, lines
    assert all("/6 runs done" in s and "left" in s and "reused from the cache" in s
               for s in middle)
    assert lines[-1].startswith("demo: 6 runs done (3 reused from the cache) in ")
    assert lines[-1].endswith("(sequential, 1 worker)")


def test_config_refuses_an_address_for_another_backend_and_ray_is_gone():
    with pytest.raises(ValueError, match="is for backend 'dask'"):
        Parallel(backend="processes", address="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="not a scheduler address"):
        Parallel(backend="dask", address="somewhere")
    assert Parallel(backend="dask", address="tcp://10.0.0.5:8786").address
    with pytest.raises(ValueError):
        ExperimentConfig.model_validate({"experiment": "x", "datasets": ["synthetic_dense"],
                                         "parallel": {"backend": "ray"}})


def test_interrupt_stops_the_pool_and_says_what_finished(tmp_path):
    """SIGINT to this process in the middle of a process pool, once two units finished:
    Interrupted comes out of the executor carrying the count; the running units are ended,
    not waited for; no worker survives."""
    before = live_descendants()
    units = [(i, 0.2 if i < 2 else 60.0, str(tmp_path)) for i in range(8)]

    def interrupt_after_two():
        while len(list(tmp_path.iterdir())) < 2:
            time.sleep(0.05)
        time.sleep(1.0)  # the executor looks at its futures every 0.5 s
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=interrupt_after_two, daemon=True)
    # a known handler to come back to: a shell that starts the tests in the background
    # hands them SIGINT ignored, and Python then installs none of its own
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with interrupts.stop_on_signals():
            watcher.start()
            with pytest.raises(interrupts.Interrupted) as info:
                run_units(sleep_and_report, units, Parallel(n_jobs=2), desc="demo",
                          noun="runs", is_cached=lambda r: r["cached"])
    finally:
        interrupts.restore_handlers()
        restored = signal.signal(signal.SIGINT, inherited)
    exc = info.value
    assert exc.exit_code == 130 and exc.signal_name == "SIGINT"
    assert str(exc) == ("interrupted by SIGINT: demo: 2 of 8 runs finished and cached "
                        "(1 reused from an earlier run), 6 not started or cancelled")
    assert not wait_gone(live_descendants() - before, 5.0), "a worker outlived the interrupt"
    # the 60-s units were ended, not waited for: none of them finished
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0", "1"]
    assert restored is signal.default_int_handler
