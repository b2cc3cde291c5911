"""Parquet storage of schema-checked tables: provenance in the file metadata, atomic writes.

A table is written to a temporary name in the same folder, flushed and renamed, so a reader
never sees a half-written file under the final name. Temporary files left by a killed writer
are removed by the next write of the same table.

Large tables are written as a partitioned dataset (:class:`PartitionedWriter`,
:func:`write_partitioned`): one Parquet part per partition and chunk, each atomic, and a
``_MANIFEST.json`` with every part's checksum written last. :func:`read_partitioned` refuses a
folder without a valid manifest, so a run killed half-way is never read as complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .columns import Columns
from .errors import SchemaError
from .lazy import lazy_module
from .schemas import TableSchema
from .strict_json import dumps_strict

pd = lazy_module("pandas")

_META_KEY = b"gnss_outliers"
MANIFEST_NAME = "_MANIFEST.json"
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)$")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a temporary file's writer, say)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_tmp(path: Path) -> None:
    """Delete ``.<name>.tmp-<pid>`` files next to ``path`` whose writer process is gone."""
    if not path.parent.is_dir():
        return
    for p in path.parent.glob(f".{path.name}.tmp-*"):
        m = _TMP_RE.match(p.name)
        if m and m["name"] == path.name and not pid_alive(int(m["pid"])):
            p.unlink(missing_ok=True)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_bytes(path: str | Path, data: bytes, sync_dir: bool = True) -> str:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename; returns the
    SHA-256 of ``data``. ``sync_dir=False`` leaves the folder's fsync (which makes the rename
    durable) to a later write into the same folder (a stage's manifest, written last)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_tmp(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    if sync_dir:
        _fsync_dir(path.parent)
    return hashlib.sha256(data).hexdigest()


def atomic_write_json(path: str | Path, obj, sync_dir: bool = True) -> str:
    """Write ``obj`` as indented, key-sorted strict JSON (NaN and infinities as null) through
    :func:`atomic_write_bytes`; returns the file's SHA-256."""
    return atomic_write_bytes(path, dumps_strict(obj).encode(), sync_dir)


def _fsync_and_sha256(path: Path) -> str:
    """fsync ``path`` and return its SHA-256, hashing in a thread meanwhile (both release
    the GIL; for a large table they take about as long)."""
    out: dict = {}

    def digest():
        try:
            out["sha256"] = sha256_file(path)
        except BaseException as exc:   # re-raised below, in the caller's thread
            out["error"] = exc

    worker = threading.Thread(target=digest, daemon=True)
    worker.start()
    try:
        with open(path, "rb+") as f:
            os.fsync(f.fileno())
    finally:
        worker.join()
    if "error" in out:
        raise out["error"]
    return out["sha256"]


def arrow_array(a: np.ndarray) -> pa.Array:
    """One column as an Arrow array, as ``pa.Table.from_pandas`` makes it (NaN and None are
    nulls; object columns strings), built from buffers: ``pa.array`` would import pandas."""
    n = len(a)
    if a.dtype.kind == "U":
        return _string_array(a, np.ones(n, dtype=bool))
    if a.dtype == object:   # strings, None where missing
        is_str = np.fromiter((isinstance(v, str) for v in a), bool, n)
        return _string_array(np.where(is_str, a, "").astype(str), is_str)
    if a.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), n, [None, _bits(a)])
    a = np.ascontiguousarray(a)
    valid = ~np.isnan(a) if a.dtype.kind == "f" else np.ones(n, dtype=bool)
    return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), n,
                                 [_validity(valid), pa.py_buffer(a)])


def _string_array(u: np.ndarray, valid: np.ndarray) -> pa.Array:
    """A ``U`` array as Arrow UTF-8 strings (offsets and bytes from one encoding), null where
    not ``valid``."""
    n = len(u)
    ascii_ = _ascii_strings(u) if n else (np.zeros(0, np.int64), np.zeros(0, np.uint8))
    if ascii_ is not None:
        lens, data = ascii_
    else:
        enc = np.char.encode(u, "utf-8")
        width = enc.dtype.itemsize
        lens = np.char.str_len(enc).astype(np.int64)
        data = enc.view(np.uint8).reshape(n, width)[np.arange(width) < lens[:, None]]
    offsets = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(lens, out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), n, [_validity(valid), pa.py_buffer(offsets),
                                                  pa.py_buffer(np.ascontiguousarray(data))])


def _ascii_strings(u: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(lengths, concatenated bytes) of a non-empty ``U`` array whose characters are all
    ASCII (their UTF-8 bytes are their code points), else None. A string's length is up to
    its last non-NUL character, as numpy reads it."""
    width = u.dtype.itemsize // 4
    points = np.ascontiguousarray(u).view(np.uint32).reshape(len(u), width)
    if width == 0 or points.max() >= 128:
        return None
    if points.min() > 0:                       # every string of the full width
        return np.full(len(u), width, dtype=np.int64), points.astype(np.uint8).reshape(-1)
    used = points != 0
    lens = np.where(used.any(axis=1), width - np.argmax(used[:, ::-1], axis=1), 0)
    data = points.astype(np.uint8)[np.arange(width) < lens[:, None]]
    return lens.astype(np.int64), data


def _bits(mask: np.ndarray) -> pa.Buffer:
    return pa.py_buffer(np.packbits(mask, bitorder="little"))


def _validity(valid: np.ndarray) -> pa.Buffer | None:
    """Arrow's validity bitmap of ``valid`` (None: every value valid)."""
    return None if valid.all() else _bits(valid)


def arrow_table(cols: Columns) -> pa.Table:
    """Columns as an Arrow table (:func:`arrow_array` per column), without pandas."""
    return pa.Table.from_arrays([arrow_array(cols[k]) for k in cols.columns],
                                names=cols.columns)


def dictionary_columns(table: pa.Table) -> list[str]:
    """The columns Parquet dictionary-encodes: the strings (satellite ids, letters repeat),
    not the floats, whose values hardly repeat (encoding them took twice the time to write
    TST's observations and made the file 25 % larger)."""
    return [f.name for f in table.schema if pa.types.is_string(f.type)
            or pa.types.is_large_string(f.type) or pa.types.is_dictionary(f.type)]


def statistics_columns(table: pa.Table, schema: TableSchema) -> list[str] | bool:
    """The columns whose min / max Parquet records: the schema's keys (a file's time span,
    say), not the measurements (their statistics took 7 % of TST's observations' write and
    nothing reads them); every column where the schema has no keys."""
    keys = [k for k in schema.keys if k in table.column_names]
    return keys or True


def write_table(df, path: str | Path, schema: TableSchema,
                provenance: dict | None = None, sync_dir: bool = True) -> str:
    """Validate ``df`` (a DataFrame or a :class:`~.columns.Columns`) against ``schema`` and
    write it atomically as Parquet.

    The file metadata carries the schema name and version plus ``provenance`` (dataset,
    config hash, code version, ...). Returns the SHA-256 of the written file. ``sync_dir``:
    as for :func:`atomic_write_bytes`.
    """
    path = Path(path)
    df = schema.validate(df, where=str(path))
    meta = {"table": schema.name, "schema_version": schema.version, **(provenance or {})}
    table = (arrow_table(df) if isinstance(df, Columns)
             else pa.Table.from_pandas(df.reset_index(drop=True), preserve_index=False))
    existing = table.schema.metadata or {}
    table = table.replace_schema_metadata({**existing,
                                           _META_KEY: dumps_strict(meta, indent=None).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_tmp(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        pq.write_table(table, tmp, compression="zstd", use_dictionary=dictionary_columns(table),
                       write_statistics=statistics_columns(table, schema))
        digest = _fsync_and_sha256(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if sync_dir:
        _fsync_dir(path.parent)
    return digest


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
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise SchemaError(f"table '{schema.name}': {path} is not a readable Parquet table "
                          f"({exc})") from None
    if meta.get("table") not in (None, schema.name):
        raise SchemaError(f"{path}: holds table '{meta.get('table')}', expected '{schema.name}'")
    if meta.get("schema_version") not in (None, schema.version):
        raise SchemaError(f"{path}: schema version {meta.get('schema_version')}, "
                          f"this code reads version {schema.version}")
    df = schema.validate(df, where=str(path))
    df.attrs["provenance"] = meta
    return df


def _partition_dir(cols: tuple[str, ...], values: tuple) -> str:
    return "/".join(f"{c}={quote(str(v), safe='')}" for c, v in zip(cols, values))


class PartitionedWriter:
    """Write a table chunk by chunk as a partitioned Parquet dataset under ``root``.

    Layout ``root/<col>=<value>/.../part-<chunk:05d>.parquet``; the partition columns stay in
    the files. Opening the writer deletes an old manifest (the old dataset is no longer
    complete); :meth:`close` writes the new manifest last and removes files it does not list.
    Use as a context manager: an exception leaves no manifest. Part names depend only on the
    chunk order, so the same chunks give byte-identical files.
    """

    def __init__(self, root: str | Path, schema: TableSchema, partition_cols=(),
                 provenance: dict | None = None):
        self.root = Path(root)
        self.schema = schema
        self.partition_cols = tuple(partition_cols)
        unknown = [c for c in self.partition_cols if c not in schema.names]
        if unknown:
            raise SchemaError(f"table '{schema.name}': partition column(s) {unknown} "
                              f"not in the schema")
        self.provenance = dict(provenance or {})
        self.parts: list[dict] = []
        self._chunk = 0
        self._closed = False
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / MANIFEST_NAME).unlink(missing_ok=True)
        _fsync_dir(self.root)

    def write(self, df: pd.DataFrame) -> list[dict]:
        """Validate ``df`` and write one part per partition value; returns the new parts."""
        if self._closed:
            raise RuntimeError("PartitionedWriter is closed")
        idx = self._chunk
        self._chunk += 1
        df = self.schema.validate(df, where=f"{self.root} chunk {idx}")
        if not len(df):
            return []
        groups = ([((), df)] if not self.partition_cols else
                  df.groupby(list(self.partition_cols), sort=True, dropna=False))
        new = []
        for key, part in groups:
            key = key if isinstance(key, tuple) else (key,)
            rel = Path(_partition_dir(self.partition_cols, key)) / f"part-{idx:05d}.parquet"
            digest = write_table(part, self.root / rel, self.schema,
                                 {**self.provenance, "chunk": idx})
            entry = {"path": rel.as_posix(), "sha256": digest, "rows": int(len(part)),
                     "partition": {c: str(v) for c, v in zip(self.partition_cols, key)}}
            self.parts.append(entry)
            new.append(entry)
        return new

    def close(self) -> dict:
        """Write the manifest (last) and delete unlisted files; returns the manifest."""
        if self._closed:
            raise RuntimeError("PartitionedWriter is closed")
        self._closed = True
        manifest = {"table": self.schema.name, "schema_version": self.schema.version,
                    "partition_cols": list(self.partition_cols),
                    "rows": int(sum(p["rows"] for p in self.parts)),
                    "chunks": self._chunk, "parts": self.parts, "provenance": self.provenance}
        listed = {self.root / p["path"] for p in self.parts}
        for f in self.root.rglob("*.parquet"):
            if f not in listed:
                f.unlink()
        for f in self.root.rglob(".*.tmp-*"):
            f.unlink(missing_ok=True)
        atomic_write_json(self.root / MANIFEST_NAME, manifest)
        return manifest

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and not self._closed:
            self.close()
        self._closed = True
        return False


def write_partitioned(df: pd.DataFrame, root: str | Path, partition_cols, schema: TableSchema,
                      provenance: dict | None = None) -> dict:
    """Write ``df`` as one chunk of a partitioned dataset; returns the manifest."""
    with PartitionedWriter(root, schema, partition_cols, provenance) as w:
        w.write(df)
        return w.close()


def read_manifest(root: str | Path, schema: TableSchema | None = None,
                  verify: bool = True) -> dict:
    """The manifest of a partitioned dataset, checked: it exists and parses, names ``schema``,
    and (``verify``) every listed part exists with its recorded SHA-256. SchemaError if not."""
    root = Path(root)
    mpath = root / MANIFEST_NAME
    if not mpath.is_file():
        raise SchemaError(f"{root}: no {MANIFEST_NAME}: the partitioned table is incomplete "
                          f"(a writer did not finish) or not a table")
    try:
        manifest = json.loads(mpath.read_text())
        parts = manifest["parts"]
        table = manifest["table"]
    except (ValueError, KeyError, TypeError) as exc:
        raise SchemaError(f"{mpath}: unreadable manifest ({exc})") from None
    if schema is not None:
        if table != schema.name:
            raise SchemaError(f"{root}: holds table '{table}', expected '{schema.name}'")
        if manifest.get("schema_version") != schema.version:
            raise SchemaError(f"{root}: schema version {manifest.get('schema_version')}, "
                              f"this code reads version {schema.version}")
    if verify:
        for p in parts:
            f = root / p["path"]
            if not f.is_file():
                raise SchemaError(f"{root}: part {p['path']} listed in the manifest is missing")
            if sha256_file(f) != p["sha256"]:
                raise SchemaError(f"{root}: part {p['path']} does not match its checksum")
    return manifest


def read_partitioned(root: str | Path, schema: TableSchema, verify: bool = True,
                     partitions: dict | None = None) -> pd.DataFrame:
    """Read a dataset written by :class:`PartitionedWriter` (only the parts its manifest
    lists, in order), optionally only the parts whose partition values match ``partitions``
    (``{col: value}``); validated against ``schema``."""
    root = Path(root)
    manifest = read_manifest(root, schema, verify=verify)
    want = {k: str(v) for k, v in (partitions or {}).items()}
    frames = [read_table(root / p["path"], schema) for p in manifest["parts"]
              if all(p["partition"].get(k) == v for k, v in want.items())]
    if frames:
        df = pd.concat(frames, ignore_index=True)
    else:
        df = pd.DataFrame({c.name: pd.Series(dtype=object if c.dtype == "string" else c.dtype)
                           for c in schema.columns if c.required})
    df = schema.validate(df, where=str(root))
    df.attrs["provenance"] = manifest.get("provenance", {})
    df.attrs["manifest_rows"] = manifest.get("rows")
    return df
