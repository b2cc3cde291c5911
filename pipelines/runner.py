"""The stage runner: content-hash caching, atomic outputs, a manifest written last.

A stage's folder holds its Parquet tables, extra files, ``summary.json`` and
``manifest.json``. The manifest is the commit point: it is removed before a stage
recomputes and written (atomically) only after every output is in place, with the SHA-256
of each. A folder whose manifest is missing, whose key differs or whose files do not match
their checksums is recomputed, so a run killed half way is redone, never read half-valid.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from gnss_outliers import __version__
from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.schemas import TableSchema
from gnss_outliers.features.tables import (atomic_write_bytes, atomic_write_json, read_table,
                                           sha256_file, write_table)

from .config import config_hash
from .errors import ConfigError

pd = lazy_module("pandas")

log = logging.getLogger("gnss_outliers")
MANIFEST = "manifest.json"
SUMMARY = "summary.json"


@dataclass
class StageOutput:
    """What a stage computed: tables (name -> (frame, schema)), a summary, extra files."""

    tables: dict[str, tuple[pd.DataFrame, TableSchema]] = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    files: dict[str, bytes] = field(default_factory=dict)
    #: tables that may legitimately have no rows (any other empty table fails the stage)
    may_be_empty: frozenset[str] = frozenset()


@dataclass
class StageResult:
    stage: str
    out_dir: Path
    summary: dict
    skipped: bool
    manifest: dict

    def table(self, name: str, schema: TableSchema) -> pd.DataFrame:
        return load_output(self.out_dir, name, schema, self.manifest)


@functools.lru_cache(maxsize=1)
def code_identity() -> str:
    """Hash of the package's own source files (every room, sub-packages included), so cached
    results go stale when code changes: SHA-256 over each ``*.py`` file's path (relative to
    the package root) and bytes, in path order (the value ``Path.rglob`` and ``sorted``
    gave; ``os.scandir`` finds the files in about half the time)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(__version__.encode())
    for room in ("features", "estimation", "models", "pipelines"):
        files: list[tuple[list[str], str]] = []
        _source_files(os.path.join(root, room), [room], files)
        files.sort()
        for parts, path in files:
            h.update("/".join(parts).encode())
            with open(path, "rb") as f:
                h.update(f.read())
    return h.hexdigest()[:16]


def _source_files(folder: str, parts: list[str], out: list) -> None:
    """Every ``*.py`` file under ``folder`` as (its path parts, its path); like
    ``Path.rglob``, into folders but not into links to folders."""
    with os.scandir(folder) as it:
        entries = list(it)
    for e in entries:
        if e.is_dir(follow_symlinks=False):
            _source_files(e.path, [*parts, e.name], out)
        elif e.name.endswith(".py"):
            out.append(([*parts, e.name], e.path))


_REPORTED_REUSE: set[str] = set()


def _log_reuse(stage: str, out_dir: Path) -> None:
    """'inputs unchanged, reusing' once per stage folder and process (a stage is asked for by
    every stage downstream of it), then at debug level."""
    where = str(out_dir.resolve())
    level = logging.DEBUG if where in _REPORTED_REUSE else logging.INFO
    _REPORTED_REUSE.add(where)
    log.log(level, "%s: inputs unchanged, reusing %s", stage, out_dir)


def _valid_manifest(out_dir: Path, key: str) -> dict | None:
    mpath = out_dir / MANIFEST
    if not mpath.is_file():
        return None
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if manifest.get("key") != key:
        return None
    for rel, digest in manifest.get("outputs", {}).items():
        p = out_dir / rel
        if not p.is_file() or sha256_file(p) != digest:
            log.warning("%s: %s does not match its checksum in %s; rebuilding the stage",
                        manifest.get("stage", "stage"), p,
                        out_dir / MANIFEST) if p.is_file() else log.warning(
                "%s: %s listed in %s is missing; rebuilding the stage",
                manifest.get("stage", "stage"), p, out_dir / MANIFEST)
            return None
    return manifest


def run_stage(stage: str, out_dir: str | Path, key_material: dict,
              compute: Callable[[], StageOutput], *, force: bool = False,
              provenance: dict | None = None) -> StageResult:
    """Run ``compute`` unless ``out_dir`` already holds a valid result for ``key_material``.

    key_material: everything the result depends on (input hashes, resolved settings);
    the package version is added. provenance goes into every table's Parquet metadata.
    """
    out_dir = Path(out_dir)
    key_material = {**key_material, "stage": stage, "version": __version__,
                    "code": code_identity()}
    key = config_hash(key_material)
    if not force:
        manifest = _valid_manifest(out_dir, key)
        if manifest is not None:
            _log_reuse(stage, out_dir)
            summary = json.loads((out_dir / SUMMARY).read_text())
            return StageResult(stage, out_dir, summary, True, manifest)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MANIFEST).unlink(missing_ok=True)
    t0 = time.perf_counter()
    result = compute()
    empty = [n for n, (df, _) in result.tables.items() if df.empty and n not in result.may_be_empty]
    if empty:
        raise SchemaError(f"{stage} ({out_dir}): the result has no rows in {empty}; nothing "
                          f"is cached (check the inputs named in the log above)")
    return commit_outputs(stage, out_dir, result, key_material, key,
                          time.perf_counter() - t0, provenance)


def commit_outputs(stage: str, out_dir: str | Path, result: StageOutput, key_material: dict,
                   key: str | None = None, wall_s: float = 0.0,
                   provenance: dict | None = None) -> StageResult:
    """Write a stage's tables, files and summary into ``out_dir``, then its manifest (the
    commit point: SHA-256 of every output). Also for folders written outside
    :func:`run_stage` (``compare``, the closed loop), so every output folder has one."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MANIFEST).unlink(missing_ok=True)
    key = key or config_hash(key_material)
    prov = {"stage": stage, "config_hash": key, "code_version": __version__, **(provenance or {})}
    outputs: dict[str, str] = {}
    # each output is flushed before its rename; the folder is flushed once, by the manifest
    # (a rename lost to a crash leaves a manifest naming a missing or stale file, or none:
    # the stage is recomputed either way)
    for name, (df, schema) in result.tables.items():
        rel = f"{name}.parquet"
        outputs[rel] = write_table(df, out_dir / rel, schema, prov, sync_dir=False)
    for rel, data in result.files.items():
        outputs[rel] = atomic_write_bytes(out_dir / rel, data, sync_dir=False)
    summary = {**result.summary, "stage": stage, "stage_wall_s": round(wall_s, 3)}
    outputs[SUMMARY] = atomic_write_json(out_dir / SUMMARY, summary, sync_dir=False)
    manifest = {"stage": stage, "key": key, "inputs": key_material, "outputs": outputs,
                "wall_s": wall_s, "finished_unix": time.time()}
    atomic_write_json(out_dir / MANIFEST, manifest)
    return StageResult(stage, out_dir, summary, False, manifest)


def writable_dir(path: str | Path, what: str = "--out") -> Path:
    """``path`` as a folder this process can write into (created if missing); else a
    ConfigError naming it and why."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot create the folder ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: the folder is not writable")
    return path


def load_output(out_dir: str | Path, name: str, schema: TableSchema,
                manifest: dict | None = None) -> pd.DataFrame:
    """Read one table of a finished stage, verifying its checksum against the manifest."""
    out_dir = Path(out_dir)
    if manifest is None:
        mpath = out_dir / MANIFEST
        if not mpath.is_file():
            raise SchemaError(f"{out_dir}: no {MANIFEST}; the stage did not finish, rerun it")
        manifest = json.loads(mpath.read_text())
    rel = f"{name}.parquet"
    digest = manifest.get("outputs", {}).get(rel)
    path = out_dir / rel
    if digest is None:
        raise SchemaError(f"{out_dir}: the stage wrote no table '{name}'")
    if not path.is_file() or sha256_file(path) != digest:
        raise SchemaError(f"{path}: checksum does not match {out_dir / MANIFEST}; rerun the stage")
    return read_table(path, schema)


def stage_digest(result: StageResult) -> str:
    """A hash standing for a stage's outputs, used as the input key of the next stage.

    The summary is left out: it carries wall times, which differ between identical runs."""
    return config_hash({k: v for k, v in result.manifest["outputs"].items() if k != SUMMARY})
