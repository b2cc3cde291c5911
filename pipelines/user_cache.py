"""The user's cache folder for this package: ``$XDG_CACHE_HOME/gnss-outliers`` (else
``~/.cache/gnss-outliers``).

What lives there can always be made again (the empty MLflow store template of
``tracking.py``, the parsed YAML documents of ``yaml_documents.py``): deleting the folder costs
time, never a result.
"""

from __future__ import annotations

import os
from pathlib import Path


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/gnss-outliers``, else ``~/.cache/gnss-outliers`` (not created)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gnss-outliers"
