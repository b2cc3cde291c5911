"""Shared fixtures: the real-data directory and small seeded helpers.

Every test that reads the real data (through ``data_dir``, ``tst_dir`` or ``berlin_dir``, at any
depth of its fixtures) must carry the ``real_data`` marker: collection fails otherwise, so that
``-m "not real_data"`` is a true offline run. Without the data directory those tests skip with
a reason, unless ``GNSS_OUTLIERS_REQUIRE_DATA=1`` (CI), where they fail.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from fuzz_tally import TALLY, write_summary
from required_tools import REQUIRE_ENV, required

REPO_ROOT = Path(__file__).resolve().parents[1]
DATA_FIXTURES = ("data_dir", "tst_dir", "berlin_dir")


def _data_dir() -> Path | None:
    env = os.environ.get("GNSS_OUTLIERS_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO_ROOT.parent / "shared" / "data")
    for c in candidates:
        if c.is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The real datasets' root (``GNSS_OUTLIERS_DATA``); tests needing it skip with a reason."""
    d = _data_dir()
    if d is None:
        if required():
            pytest.fail(f"real data directory not found ({REQUIRE_ENV}=1): set "
                        f"GNSS_OUTLIERS_DATA", pytrace=False)
        pytest.skip("real data directory not found: set GNSS_OUTLIERS_DATA")
    return d


def pytest_collection_modifyitems(config, items):
    unmarked = [item.nodeid for item in items
                if set(DATA_FIXTURES) & set(getattr(item, "fixturenames", ()))
                and item.get_closest_marker("real_data") is None]
    if unmarked:
        raise pytest.UsageError("tests reading the real data without the real_data marker: "
                                + ", ".join(unmarked))
    # the modules with slow tests first (stable otherwise): on several workers (make test runs
    # pytest-xdist, a module per worker at a time) the long ones start at once instead of
    # leaving one worker busy with them at the end
    slow_files = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow_files)


@pytest.fixture(scope="session")
def tst_dir(data_dir) -> Path:
    return data_dir / "urbannav_hk_tst_20190428"


@pytest.fixture(scope="session")
def berlin_dir(data_dir) -> Path:
    return data_dir / "smartloc_berlin_potsdamer_platz"


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def pytest_sessionfinish(session):
    """On a pytest-xdist worker: hand the worker's fuzz tally to the controller."""
    output = getattr(session.config, "workeroutput", None)
    if output is not None:
        output["fuzz_tally"] = TALLY.as_dict()["per_reader"]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """On the pytest-xdist controller: add each worker's fuzz tally as it finishes."""
    TALLY.merge(getattr(node, "workeroutput", {}).get("fuzz_tally", {}))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    write_summary(terminalreporter, config)
