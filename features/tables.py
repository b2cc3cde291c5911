"""Parquet storage of schema-checked tables: provenance in the file metadata, atomic writes.

A table is written to a temporary name in the same folder, flushed and renamed, so a reader
never sees a half-written file under the final name.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .errors import SchemaError
from .schemas import TableSchema

_META_KEY = b"gnss_outliers"


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: str | Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=2, sort_keys=True, default=str).encode())


def write_table(df: pd.DataFrame, path: str | Path, schema: TableSchema,
                provenance: dict | None = None) -> str:
    """Validate ``df`` against ``schema`` and write it atomically as Parquet.

    The file metadata carries the schema name and version plus ``provenance`` (dataset,
    config hash, code version, ...). Returns the SHA-256 of the written file.
    """
    path = Path(path)
    df = schema.validate(df, where=str(path))
    meta = {"table": schema.name, "schema_version": schema.version, **(provenance or {})}
    table = pa.Table.from_pandas(df.reset_index(drop=True), preserve_index=False)
    existing = table.schema.metadata or {}
    table = table.replace_schema_metadata({**existing,
                                           _META_KEY: json.dumps(meta, default=str).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd")
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return sha256_file(path)


def read_metadata(path: str | Path) -> dict:
    """The provenance dict stored by :func:`write_table` (empty if the file has none)."""
    md = pq.read_schema(path).metadata or {}
    raw = md.get(_META_KEY)
    return json.loads(raw) if raw else {}


def read_table(path: str | Path, schema: TableSchema) -> pd.DataFrame:
    """Read a Parquet table and check it against ``schema`` (name, version and columns)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"table '{schema.name}' not found at {path}")
    try:
        meta = read_metadata(path)
        df = pq.read_table(path).to_pandas()
    except (pa.ArrowInvalid, OSError) as exc:
        raise SchemaError(f"{path}: not a readable Parquet table ({exc})") from None
    if meta.get("table") not in (None, schema.name):
        raise SchemaError(f"{path}: holds table '{meta.get('table')}', expected '{schema.name}'")
    if meta.get("schema_version") not in (None, schema.version):
        raise SchemaError(f"{path}: schema version {meta.get('schema_version')}, "
                          f"this code reads version {schema.version}")
    df = schema.validate(df, where=str(path))
    df.attrs["provenance"] = meta
    return df
