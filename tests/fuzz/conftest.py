"""Fuzz-test options and the outcome tally.

``--fuzz-cases N`` (default 300) is the total number of generated cases, split evenly over the
fuzzed readers. Every case's outcome is tallied per reader and mutation; at the end of the
session a summary line is printed (on several pytest-xdist workers: their counts summed by the
controller; the wall time is the controller's) and the tally is written as JSON to the path in the
environment variable ``FUZZ_REPORT`` (default: ``fuzz_report.json`` in pytest's base
temporary folder).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest


def pytest_addoption(parser):
    parser.addoption("--fuzz-cases", type=int, default=300,
                     help="total number of fuzz cases over all readers (default 300)")


class Tally:
    """Outcome counts: ``counts[reader][mutation][outcome]``."""

    def __init__(self):
        self.counts: dict = defaultdict(lambda: defaultdict(Counter))
        self.t0 = time.perf_counter()

    def add(self, reader: str, mutation: str, outcome: str) -> None:
        self.counts[reader][mutation][outcome] += 1

    def merge(self, per_reader: dict) -> None:
        """Add a worker's counts (``as_dict()["per_reader"]``)."""
        for reader, ms in per_reader.items():
            for mutation, outcomes in ms.items():
                self.counts[reader][mutation].update(outcomes)

    def as_dict(self) -> dict:
        per_reader = {r: {m: dict(c) for m, c in sorted(ms.items())}
                      for r, ms in sorted(self.counts.items())}
        outcomes: Counter = Counter()
        for ms in self.counts.values():
            for c in ms.values():
                outcomes.update(c)
        return {"cases": int(sum(outcomes.values())), "outcomes": dict(sorted(outcomes.items())),
                "per_reader": per_reader, "wall_s": round(time.perf_counter() - self.t0, 2)}


_TALLY = Tally()


@pytest.fixture(scope="session")
def fuzz_tally() -> Tally:
    return _TALLY


@pytest.fixture(scope="session")
def fuzz_cases(request) -> int:
    n = int(request.config.getoption("--fuzz-cases"))
    if n < 1:
        raise pytest.UsageError("--fuzz-cases must be >= 1")
    return n


def pytest_sessionfinish(session):
    """On a pytest-xdist worker: hand the worker's counts to the controller."""
    output = getattr(session.config, "workeroutput", None)
    if output is not None:
        output["fuzz_tally"] = _TALLY.as_dict()["per_reader"]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """On the pytest-xdist controller: add each worker's counts as it finishes."""
    _TALLY.merge(getattr(node, "workeroutput", {}).get("fuzz_tally", {}))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    summary = _TALLY.as_dict()
    if not summary["cases"]:
        return
    target = os.environ.get("FUZZ_REPORT")
    if target:
        path = Path(target)
    else:
        factory = getattr(config, "_tmp_path_factory", None)
        path = (factory.getbasetemp() if factory else Path.cwd()) / "fuzz_report.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2, sort_keys=True))
    outcomes = ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items())
    terminalreporter.write_line(
        f"fuzz: {summary['cases']} cases in {summary['wall_s']} s over "
        f"{len(summary['per_reader'])} readers: {outcomes} (report {path})")
