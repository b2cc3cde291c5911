"""The fuzz tests' outcome tally, one per process, and its summary.

``tests/fuzz`` adds every case's outcome (per reader and mutation); the root conftest sums the
pytest-xdist workers' tallies on the controller and prints one summary line at the end of the
session, writing the tally as JSON to the path in ``FUZZ_REPORT`` (default:
``fuzz_report.json`` in pytest's base temporary folder).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter, defaultdict
from pathlib import Path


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


#: this process's tally (a worker's, or the single process's)
TALLY = Tally()


def write_summary(terminalreporter, config) -> None:
    """The summary line and the JSON report, when any case ran."""
    summary = TALLY.as_dict()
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
