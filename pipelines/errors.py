"""The pipeline's own errors; each becomes one line on stderr and an exit code in the CLI.

Light on purpose (no config records, no pandas) so the command line can catch them without
paying for what raises them.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A config or catalog that does not parse or validate, or a bad option value; the
    message names the file and the field. Exit code 2."""


class LockedError(RuntimeError):
    """Another run holds the experiment's lock. Exit code 3."""
