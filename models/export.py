"""Data-only model artifacts: a folder with ``manifest.json``, ``model.onnx`` and native files.

Layout of an artifact folder::

    manifest.json   what the model is and how to feed it (below), sha256 of every other file
    model.onnx      graph from raw-unit inputs to outputs ``p_nlos`` and ``pr_error_pred_m``
    state.json      hyper-parameters and learned state as plain JSON
    <native files>  XGBoost JSON boosters, a torch ``state_dict`` (loaded with
                    ``weights_only=True``) or ``.npy`` arrays; never pickles

Manifest fields: ``format``, ``format_version``, ``model_kind``, ``model_version``,
``package_version``, ``created_utc``, ``feature_set`` (the registered set's name or
``custom``), ``feature_names`` (input order), ``input`` (``layout``
``table``/``track_window``/``epoch_set``, ``window_length``, ``max_gap_s``, ONNX input names,
shapes and dtypes), ``normalisation`` (per-feature mean/std fitted on training rows, applied
inside the graph, or null), ``calibration`` (method and parameters of the map from the
model's raw ``p_nlos`` to the calibrated one, fitted on the validation block, applied inside
the graph: ``models/calibration.py``), ``label`` (column, rule, regression target, decision threshold),
``training_data_sha256``, ``n_train_rows``, ``metrics``, ``mlflow_run_id`` (optional, set by
the caller), ``training`` (datasets, train set, the time spans the model saw; set by the
caller), ``card`` (a pretrained model's card, ``pipelines/pretrained.py``; optional), ``onnx``
(file, opsets, outputs) and ``files`` (name -> sha256).

The folder is written under a temporary name beside the target and renamed into place.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import os
import shutil
import uuid
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from gnss_outliers.features.errors import ArtifactError
from gnss_outliers.features.strict_json import dumps_strict, to_strict
from gnss_outliers.features.tables import pid_alive

from .calibration import Calibrator, calibrated_graph

ARTIFACT_FORMAT = "gnss_outliers.model_artifact"
ARTIFACT_FORMAT_VERSION = 1
OUTPUT_NAMES = ("p_nlos", "pr_error_pred_m")
ONNX_OPSET = 17
LAYOUT_INPUTS = {
    "table": [("features", "float32", ["N", "F"])],
    "track_window": [("x", "float32", ["N", "T", "F"]), ("mask", "bool", ["N", "T"])],
    "epoch_set": [("x", "float32", ["E", "S", "T", "F"]), ("mask", "bool", ["E", "S", "T"])],
}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _package_version() -> str:
    try:
        from gnss_outliers import __version__
        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


# ---------------------------------------------------------------------- npy bytes
def npy_bytes(arr: np.ndarray) -> bytes:
    """``.npy`` bytes of a numeric array (no object arrays)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr), allow_pickle=False)
    return buf.getvalue()


def npy_load(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


# ---------------------------------------------------------------------- writing
def export_artifact(model, path, metrics: dict | None = None, mlflow_run_id: str | None = None,
                    overwrite: bool = True, training: dict | None = None,
                    card: dict | None = None) -> Path:
    """Write ``model`` (fitted) as an artifact folder at ``path``; returns ``path``.
    ``training``: what the model was trained on (datasets, train set name, the time spans of
    its training and validation blocks), recorded in the manifest."""
    model.require_fitted()
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"artifact folder {path} exists")
    state, native = model.native_state()
    common = {k: to_strict(getattr(model, k)) for k in
              ("feature_names_", "threshold_", "training_data_sha256_", "label_rule_",
               "n_train_rows_")}
    common["calibrator_"] = model.calibrator_.to_state()
    files: dict[str, bytes] = {
        "state.json": dumps_strict({"params": model.params, "common": common,
                                    "state": state}).encode(),
        "model.onnx": calibrated_graph(model.onnx_model(),
                                       model.calibrator_).SerializeToString(),
    }
    for name, data in native.items():
        if name in files or name == "manifest.json" or "/" in name:
            raise ValueError(f"bad native file name '{name}'")
        files[name] = data
    onnx_proto = onnx.load_from_string(files["model.onnx"])
    onnx.checker.check_model(onnx_proto)
    manifest = {
        "format": ARTIFACT_FORMAT,
        "format_version": ARTIFACT_FORMAT_VERSION,
        "model_kind": model.kind,
        "model_version": model.version,
        "package_version": _package_version(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "feature_set": model.params["feature_set"],
        "feature_names": list(model.feature_names_),
        "input": {
            "layout": model.layout,
            "window_length": int(model.window_length()),
            "max_gap_s": float(model.params.get("max_gap_s", 0.0)),
            "onnx_inputs": [{"name": n, "dtype": d, "shape": s}
                            for n, d, s in LAYOUT_INPUTS[model.layout]],
        },
        "normalisation": model.normalisation(),
        "calibration": {**model.calibrator_.to_state(), "fitted_on": "validation block",
                        "applied_in": "onnx_graph"},
        "label": {"column": "is_nlos", "rule": model.label_rule_,
                  "regression_target": "pr_error_m", "decision_threshold": model.threshold_},
        "training_data_sha256": model.training_data_sha256_,
        "n_train_rows": model.n_train_rows_,
        "metrics": to_strict(metrics or {}),
        "mlflow_run_id": mlflow_run_id,
        "training": to_strict(training or {}),
        **({"card": to_strict(card)} if card else {}),
        "onnx": {"file": "model.onnx", "outputs": list(OUTPUT_NAMES),
                 "opsets": {o.domain or "ai.onnx": o.version for o in onnx_proto.opset_import}},
        "files": {name: sha256_bytes(data) for name, data in sorted(files.items())},
    }
    files["manifest.json"] = dumps_strict(manifest).encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_dead_writers_folders(path)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = path.with_name(f".{path.name}.tmp-{tag}")
    tmp.mkdir()
    try:
        for name, data in files.items():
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
    """Delete ``.<name>.tmp-<pid>-<tag>`` / ``.old-`` folders left by a killed exporter."""
    for p in path.parent.glob(f".{path.name}.*-*-*"):
        kind, _, rest = p.name[len(path.name) + 2:].partition("-")
        pid = rest.split("-", 1)[0]
        if kind in ("tmp", "old") and pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


# ---------------------------------------------------------------------- reading
def read_manifest(path) -> dict:
    p = Path(path) / "manifest.json"
    if not p.is_file():
        raise ArtifactError(f"{path}: no manifest.json (not a model artifact folder)")
    m = json.loads(p.read_text())
    if m.get("format") != ARTIFACT_FORMAT:
        raise ArtifactError(f"{p}: format {m.get('format')!r}, expected {ARTIFACT_FORMAT!r}")
    if m.get("format_version") != ARTIFACT_FORMAT_VERSION:
        raise ArtifactError(f"{p}: format version {m.get('format_version')}, this code reads "
                            f"{ARTIFACT_FORMAT_VERSION}")
    return m


def read_verified(path) -> tuple[dict, dict[str, bytes]]:
    """The manifest and every listed file's bytes, each checked against its sha256."""
    path = Path(path)
    m = read_manifest(path)
    out = {}
    for name, digest in m.get("files", {}).items():
        f = path / name
        if not f.is_file():
            raise ArtifactError(f"{path}: file '{name}' listed in the manifest is missing")
        data = f.read_bytes()
        if sha256_bytes(data) != digest:
            raise ArtifactError(f"{path}: file '{name}' does not match its sha256 in the "
                                f"manifest (tampered or corrupted); refusing to load")
        out[name] = data
    for required in ("model.onnx", "state.json"):
        if required not in out:
            raise ArtifactError(f"{path}: manifest lists no '{required}'")
    return m, out


def load_artifact(cls, path):
    """Restore a model of class ``cls`` from an artifact folder (checksums verified)."""
    m, files = read_verified(path)
    if m["model_kind"] != cls.kind:
        raise ArtifactError(f"{path}: holds a '{m['model_kind']}' model, not '{cls.kind}'")
    state = json.loads(files.pop("state.json"))
    model = cls(state["params"])
    c = state["common"]
    model.feature_names_ = tuple(c["feature_names_"])
    model.threshold_ = float(c["threshold_"])
    model.training_data_sha256_ = c["training_data_sha256_"]
    model.label_rule_ = c["label_rule_"]
    model.n_train_rows_ = int(c["n_train_rows_"])
    model.calibrator_ = Calibrator.from_state(c.get("calibrator_"))
    files.pop("model.onnx")
    model.restore_native(state["state"], files)
    return model


# ---------------------------------------------------------------------- graph helpers
class GraphBuilder:
    """A few lines of sugar over ``onnx.helper`` for hand-written graphs."""

    def __init__(self, prefix: str = "g"):
        self.nodes, self.inits, self._n, self.prefix = [], [], 0, prefix

    def _name(self, hint):
        self._n += 1
        return f"{self.prefix}_{hint}_{self._n}"

    def const(self, value, dtype=np.float64, hint="c"):
        name = self._name(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type, *inputs, hint=None, out=None, **attrs):
        name = out or self._name(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [name], **attrs))
        return name

    def model(self, inputs, outputs, extra_opsets=()):
        graph = helper.make_graph(self.nodes, self.prefix, inputs, outputs, self.inits)
        opsets = [helper.make_opsetid("", ONNX_OPSET), *extra_opsets]
        m = helper.make_model(graph, opset_imports=opsets, producer_name="gnss_outliers")
        m.ir_version = 8
        return m


def table_io(n_features: int):
    """Graph inputs/outputs of the ``table`` layout."""
    inputs = [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["N", n_features])]
    outputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N"]) for n in OUTPUT_NAMES]
    return inputs, outputs


def merge_tree_graphs(clf: onnx.ModelProto, clf_out: str, reg: onnx.ModelProto, reg_out: str,
                      n_features: int, input_name: str = "features") -> onnx.ModelProto:
    """One graph with input ``features`` running a converted classifier (its probability
    tensor ``clf_out``, column 1 = NLOS) and regressor (``reg_out``) side by side."""
    nodes, inits = [], []
    opsets: dict[str, int] = {}
    for pre, m in (("clf", clf), ("reg", reg)):
        for o in m.opset_import:
            opsets[o.domain] = max(opsets.get(o.domain, 0), o.version)
        g = m.graph
        keep = {input_name}
        ren = lambda s: s if (s in keep or s == "") else f"{pre}_{s}"  # noqa: E731
        for init in g.initializer:
            t = onnx.TensorProto()
            t.CopyFrom(init)
            t.name = ren(init.name)
            inits.append(t)
        for nd in g.node:
            n2 = onnx.NodeProto()
            n2.CopyFrom(nd)
            n2.name = ren(nd.name) if nd.name else ""
            n2.input[:] = [ren(s) for s in nd.input]
            n2.output[:] = [ren(s) for s in nd.output]
            nodes.append(n2)
    b = GraphBuilder("merge")
    col = b.const(np.array([1], np.int64), np.int64, "col")
    p2 = b.op("Gather", f"clf_{clf_out}", col, axis=1)
    p2 = b.op("Cast", p2, to=TensorProto.FLOAT)
    shape = b.const(np.array([-1], np.int64), np.int64, "shape")
    b.op("Reshape", p2, shape, out=OUTPUT_NAMES[0])
    r = b.op("Cast", f"reg_{reg_out}", to=TensorProto.FLOAT)
    b.op("Reshape", r, shape, out=OUTPUT_NAMES[1])
    inputs, outputs = table_io(n_features)
    graph = helper.make_graph(nodes + b.nodes, "trees", inputs, outputs, inits + b.inits)
    opsets[""] = max(opsets.get("", 0), 13)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid(d, v)
                                                for d, v in opsets.items()],
                          producer_name="gnss_outliers")
    m.ir_version = 8
    return m
