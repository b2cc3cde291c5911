"""Fuzz-test options and fixtures.

``--fuzz-cases N`` (default 300) is the total number of generated cases, split evenly over the
fuzzed readers. Every case's outcome is tallied per reader and mutation (``fuzz_tally.py``);
the root conftest prints the summary line at the end of the session (on several pytest-xdist
workers: their counts summed by the controller; the wall time is the controller's).
"""

from __future__ import annotations

import pytest
from fuzz_tally import TALLY, Tally


def pytest_addoption(parser):
    parser.addoption("--fuzz-cases", type=int, default=300,
                     help="total number of fuzz cases over all readers (default 300)")


@pytest.fixture(scope="session")
def fuzz_tally() -> Tally:
    return TALLY


@pytest.fixture(scope="session")
def fuzz_cases(request) -> int:
    n = int(request.config.getoption("--fuzz-cases"))
    if n < 1:
        raise pytest.UsageError("--fuzz-cases must be >= 1")
    return n
