"""Errors that name where bad input was found (file, line, field)."""

from __future__ import annotations

from pathlib import Path


class InputFileError(ValueError):
    """A raw input file cannot be read; the message names the file and, where known, the line.

    Attributes: ``path`` (file), ``line`` (1-based line number or None), ``field`` (column or
    record name or None), ``reason`` (what is wrong).
    """

    def __init__(self, path: str | Path, reason: str, line: int | None = None,
                 field: str | None = None):
        self.path = str(path)
        self.line = line
        self.field = field
        self.reason = reason
        where = self.path if line is None else f"{self.path}:{line}"
        what = f" field '{field}'" if field else ""
        super().__init__(f"{where}:{what} {reason}".replace(": ", ": ", 1))


class SchemaError(ValueError):
    """A table does not match its declared schema; the message names table and column."""


class MissingDataError(FileNotFoundError):
    """A dataset's files are not in the data directory; the message lists them and their source."""


class ArtifactError(ValueError):
    """A model artifact folder is incomplete, tampered with (a file fails its checksum), of
    another kind, or not a format this code reads; the message names the folder and file."""
