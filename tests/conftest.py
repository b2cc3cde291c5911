"""Shared fixtures: the real-data directory and small seeded helpers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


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
        pytest.skip("real data directory not found: set GNSS_OUTLIERS_DATA")
    return d


@pytest.fixture(scope="session")
def tst_dir(data_dir) -> Path:
    return data_dir / "urbannav_hk_tst_20190428"


@pytest.fixture(scope="session")
def berlin_dir(data_dir) -> Path:
    return data_dir / "smartloc_berlin_potsdamer_platz"


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
