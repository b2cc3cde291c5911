"""What a test needs from outside the suite: the real data directory (``conftest.py``) and
programs from Debian (rtklib, chromium).

Without one, the test skips saying what is missing; under ``GNSS_OUTLIERS_REQUIRE_DATA=1`` (CI,
whose ``.ci/run`` installs the programs and points at the data) it fails instead, so that a
missing program or data directory cannot pass as green.
"""

from __future__ import annotations

import os

import pytest

REQUIRE_ENV = "GNSS_OUTLIERS_REQUIRE_DATA"


def required() -> bool:
    """Whether a missing requirement fails (CI) instead of skipping."""
    return os.environ.get(REQUIRE_ENV) == "1"


def require_program(found: str | None, what: str) -> str:
    """``found`` (a path) or skip / fail saying ``what`` is missing and how to install it."""
    if found:
        return found
    if required():
        pytest.fail(f"{what} ({REQUIRE_ENV}=1)", pytrace=False)
    pytest.skip(what)
