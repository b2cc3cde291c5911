"""Programs a test needs from outside Python (Debian's rtklib, chromium).

Without one, the test skips with the install line; under ``GNSS_OUTLIERS_REQUIRE_DATA=1`` (CI,
whose ``.ci/run`` installs them) it fails instead, so that a missing program cannot pass as green.
"""

from __future__ import annotations

import os

import pytest


def require_program(found: str | None, what: str) -> str:
    """``found`` (a path) or skip / fail saying ``what`` is missing and how to install it."""
    if found:
        return found
    if os.environ.get("GNSS_OUTLIERS_REQUIRE_DATA") == "1":
        pytest.fail(f"{what} (GNSS_OUTLIERS_REQUIRE_DATA=1)", pytrace=False)
    pytest.skip(what)
