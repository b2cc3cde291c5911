"""The model artifact: one owner for its format, manifest, checksums, verification and loading.

An artifact is a folder::

    manifest.json   what the model is and how to feed it, and the sha256 of every other file
    model.onnx      graph from raw-unit inputs to outputs ``p_nlos`` and ``pr_error_pred_m``
    state.json      hyper-parameters and learned state as plain JSON
    <native files>  XGBoost JSON boosters, a torch ``state_dict`` or ``.npy`` arrays; never pickles

This module sits in the data layer so that both sides read the same rules: ``models/export.py``
writes artifacts (and restores trainable models from them) and ``estimation/predictor.py``
runs them with onnxruntime alone; neither defines a format of its own. :func:`open_artifact`
parses the manifest once, checks the format and its version, and verifies every listed file
against its sha256; the returned :class:`Artifact` carries the verified bytes, so nothing is
read twice and the ONNX session is built from the bytes that were hashed.

Manifest fields (written by ``models/export.py``): ``format``, ``format_version``,
``model_kind``, ``model_version``, ``package_version``, ``created_utc``, ``feature_set``,
``feature_names`` (input order), ``input`` (``layout`` of :data:`LAYOUT_INPUTS`,
``window_length``, ``max_gap_s``, ``onnx_inputs``), ``normalisation``, ``calibration``,
``label`` (column, rule, regression target, ``decision_threshold``), ``training_data_sha256``,
``n_train_rows``, ``metrics``, ``mlflow_run_id``, ``training`` (datasets, drives, the time
spans of each drive the model saw), ``card`` (a pretrained model's card:
``pipelines/pretrained.py``; optional), ``onnx`` (file, opsets, outputs), and the format, its
version and ``files`` (name -> sha256), filled in here.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from .errors import ArtifactError
from .lazy import lazy_module
from .strict_json import dumps_strict
from .tables import pid_alive

ort = lazy_module("onnxruntime")

ARTIFACT_FORMAT = "gnss_outliers.model_artifact"
ARTIFACT_FORMAT_VERSION = 1
MANIFEST = "manifest.json"
ONNX_FILE = "model.onnx"
STATE_FILE = "state.json"
#: files every artifact holds besides the manifest
REQUIRED_FILES = (ONNX_FILE, STATE_FILE)
#: the graph's outputs, in order
OUTPUT_NAMES = ("p_nlos", "pr_error_pred_m")
#: the graph's inputs per layout: (name, dtype, shape)
LAYOUT_INPUTS = {
    "table": [("features", "float32", ["N", "F"])],
    "track_window": [("x", "float32", ["N", "T", "F"]), ("mask", "bool", ["N", "T"])],
    "epoch_set": [("x", "float32", ["E", "S", "T", "F"]), ("mask", "bool", ["E", "S", "T"])],
}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def files_digest(listed: Mapping[str, str]) -> str:
    """A digest of an artifact's file checksums (the creation time is left out, so the same
    model exported twice keys the same cached runs)."""
    return hashlib.sha256(json.dumps(dict(listed), sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class Artifact:
    """A verified artifact folder: its parsed manifest and the bytes of every listed file."""

    path: Path
    manifest: dict
    files: Mapping[str, bytes] = field(repr=False)

    # ------------------------------------------------------------------ manifest fields
    @property
    def model_kind(self) -> str:
        return str(self.manifest["model_kind"])

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(self.manifest["feature_names"])

    @property
    def feature_set(self) -> str | None:
        """The registered feature set's name (None in artifacts written before sets had
        names; the reader then derives it from the columns)."""
        return self.manifest.get("feature_set")

    @property
    def layout(self) -> str:
        return str(self.manifest["input"]["layout"])

    @property
    def window_length(self) -> int:
        return int(self.manifest["input"]["window_length"])

    @property
    def max_gap_s(self) -> float:
        return float(self.manifest["input"]["max_gap_s"])

    @property
    def threshold(self) -> float | None:
        """The decision threshold tuned on the validation block (label.decision_threshold)."""
        v = (self.manifest.get("label") or {}).get("decision_threshold")
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

    @property
    def card(self) -> dict | None:
        """A pretrained model's card (training data, scores, failure modes), if it has one."""
        return self.manifest.get("card")

    @property
    def onnx_file(self) -> str:
        return str(self.manifest.get("onnx", {}).get("file", ONNX_FILE))

    @property
    def outputs(self) -> list[str]:
        return list(self.manifest.get("onnx", {}).get("outputs", OUTPUT_NAMES))

    @property
    def model_id(self) -> str:
        """``<kind>-<first 12 hex of the ONNX file's sha256>``."""
        return f"{self.model_kind}-{self.manifest['files'][self.onnx_file][:12]}"

    @property
    def digest(self) -> str:
        """:func:`files_digest` of this artifact."""
        return files_digest(self.manifest["files"])

    # ------------------------------------------------------------------ loading
    def session(self, intra_op_threads: int = 1):
        """An onnxruntime session (CPU) over the verified ONNX bytes."""
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = intra_op_threads
        opts.inter_op_num_threads = 1
        return ort.InferenceSession(self.files[self.onnx_file], opts,
                                    providers=["CPUExecutionProvider"])


def read_artifact_manifest(path) -> dict:
    """The parsed manifest of artifact folder ``path`` (format and version checked; the
    files are not verified: :func:`open_artifact` does that)."""
    path = Path(path)
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise ArtifactError(f"{path}: no {MANIFEST} (not a model artifact folder)")
    try:
        manifest = json.loads(mpath.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{mpath}: not a JSON object")
    if manifest.get("format") != ARTIFACT_FORMAT:
        raise ArtifactError(f"{mpath}: format {manifest.get('format')!r}, expected "
                            f"{ARTIFACT_FORMAT!r}")
    if manifest.get("format_version") != ARTIFACT_FORMAT_VERSION:
        raise ArtifactError(f"{mpath}: format version {manifest.get('format_version')}, this "
                            f"code reads {ARTIFACT_FORMAT_VERSION}")
    return manifest


def open_artifact(path) -> Artifact:
    """The verified artifact at ``path``: manifest parsed once, every listed file checked
    against its sha256 (a missing or altered file -> :class:`ArtifactError` naming it)."""
    if isinstance(path, Artifact):
        return path
    path = Path(path)
    manifest = read_artifact_manifest(path)
    listed = manifest.get("files")
    if not isinstance(listed, dict):
        raise ArtifactError(f"{path / MANIFEST}: no 'files' checksums")
    onnx_name = str(manifest.get("onnx", {}).get("file", ONNX_FILE))
    for required in dict.fromkeys((onnx_name, *REQUIRED_FILES)):
        if required not in listed:
            raise ArtifactError(f"{path / MANIFEST}: lists no '{required}' with a checksum")
    data = {}
    for name, digest in listed.items():
        f = path / name
        if not f.is_file():
            raise ArtifactError(f"{path}: file '{name}' listed in the manifest is missing")
        b = f.read_bytes()
        if sha256_bytes(b) != digest:
            raise ArtifactError(f"{path}: file '{name}' does not match its sha256 in the "
                                f"manifest (tampered or corrupted); refusing to load")
        data[name] = b
    return Artifact(path, manifest, data)


def is_artifact(path) -> bool:
    """Whether ``path`` is a complete, verified artifact folder."""
    try:
        open_artifact(path)
        return True
    except (ArtifactError, OSError):
        return False


def write_artifact(path, manifest: dict, files: Mapping[str, bytes],
                   overwrite: bool = True) -> Path:
    """Write an artifact folder at ``path``: ``files`` plus ``manifest`` completed with the
    format, its version and every file's sha256; under a temporary name beside the target,
    fsynced, then renamed into place (a reader never sees half a folder)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"artifact folder {path} exists")
    for name in files:
        if name == MANIFEST or "/" in name or name.startswith("."):
            raise ValueError(f"bad artifact file name '{name}'")
    missing = [r for r in REQUIRED_FILES if r not in files]
    if missing:
        raise ValueError(f"an artifact needs {missing}")
    manifest = {"format": ARTIFACT_FORMAT, "format_version": ARTIFACT_FORMAT_VERSION,
                **manifest,
                "files": {name: sha256_bytes(data) for name, data in sorted(files.items())}}
    all_files = {**files, MANIFEST: dumps_strict(manifest).encode()}
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_dead_writers_folders(path)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = path.with_name(f".{path.name}.tmp-{tag}")
    tmp.mkdir()
    try:
        for name, data in all_files.items():
            with open(tmp / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old-{tag}")
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _remove_dead_writers_folders(path: Path) -> None:
    """Delete ``.<name>.tmp-<pid>-<tag>`` / ``.old-`` folders left by a killed writer."""
    for p in path.parent.glob(f".{path.name}.*-*-*"):
        kind, _, rest = p.name[len(path.name) + 2:].partition("-")
        pid = rest.split("-", 1)[0]
        if kind in ("tmp", "old") and pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)
