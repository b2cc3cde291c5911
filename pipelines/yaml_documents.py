"""YAML documents, parsed once per text: the parsed value kept as JSON in the user's cache.

Every command reads the dataset catalog and most read a config. Importing PyYAML and parsing
the catalog with libyaml takes 20-30 ms, some 5 % of a whole ``gnss-outliers ingest``
(``benchmarks/bench_startup.py``); reading the same document back from JSON takes under a
millisecond. So, as Python keeps a module's byte code, :func:`parse_yaml` keeps what a text
parsed to in ``<user cache>/yaml/<digest>.json``. The digest covers the text and the PyYAML
installation (its file's size and modification time), so an edited file or another PyYAML
parses afresh.

Only documents that JSON holds exactly are kept: mappings with string keys, lists, strings,
integers, floats, booleans and null. A document with anything else (a date, binary data, an
integer key) is parsed every time. Invalid YAML is never kept, so its error always comes from
PyYAML with its line. A cache that cannot be written (a read-only home) or an entry that does
not read back as JSON costs only the parse.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import json
import logging
import os
from pathlib import Path
from typing import Any

from gnss_outliers.features.lazy import lazy_module

from .user_cache import user_cache_dir

# loaded only for a text not parsed before (or a document JSON cannot hold)
yaml = lazy_module("yaml")

log = logging.getLogger("gnss_outliers")

#: bumped when what an entry holds changes
CACHE_FORMAT = b"gnss-outliers parsed yaml 1"


class YamlSyntaxError(ValueError):
    """A text that is not valid YAML: PyYAML's problem and its 1-based line (None where
    PyYAML names none)."""

    def __init__(self, problem: str, line: int | None):
        super().__init__(f"line {line}: {problem}" if line else problem)
        self.problem = problem
        self.line = line


def yaml_cache_dir() -> Path:
    """Where the parsed documents are kept."""
    return user_cache_dir() / "yaml"


@functools.lru_cache(maxsize=1)
def _pyyaml_identity() -> bytes:
    """The installed PyYAML, as the path, size and modification time of its package file
    (found without importing it; once per process, for the catalog and the config alike)."""
    spec = importlib.util.find_spec("yaml")
    origin = spec.origin if spec is not None and spec.origin else ""
    try:
        st = os.stat(origin)
    except OSError:
        return origin.encode()
    return f"{origin}\0{st.st_size}\0{st.st_mtime_ns}".encode()


def document_digest(text: str) -> str:
    """The cache key of ``text``: its bytes with the cache format and PyYAML's identity."""
    h = hashlib.sha256(CACHE_FORMAT)
    h.update(b"\0")
    h.update(_pyyaml_identity())
    h.update(b"\0")
    h.update(text.encode("utf-8", "surrogatepass"))
    return h.hexdigest()


def json_exact(value: Any) -> bool:
    """Whether JSON gives ``value`` back with the same types and values."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return True
    if isinstance(value, list):
        return all(json_exact(v) for v in value)
    if isinstance(value, dict):
        return all(type(k) is str and json_exact(v) for k, v in value.items())
    return False


def parse_yaml(text: str) -> Any:
    """What the YAML ``text`` holds (PyYAML's safe loader, libyaml's where PyYAML has it).
    Raises :class:`YamlSyntaxError` for invalid YAML."""
    path = yaml_cache_dir() / f"{document_digest(text)}.json"
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError):
        pass
    try:
        document = yaml.load(text, Loader=safe_loader())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise YamlSyntaxError(str(getattr(exc, "problem", None) or exc),
                              mark.line + 1 if mark else None) from None
    if json_exact(document):
        _keep(path, document)
    return document


def safe_loader() -> type:
    """libyaml's safe loader where PyYAML was built with it (the same documents and error
    marks, about ten times faster on the catalog), else the pure-Python one."""
    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _keep(path: Path, document: Any) -> None:
    """Write ``document`` to ``path`` whole or not at all (a file per process, then a rename);
    a cache that cannot be written is left as it is."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(document, ensure_ascii=False), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        log.debug("parsed YAML not cached at %s: %s", path, exc)
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
