"""Writing model artifacts, restoring trainable models from them, and ONNX graph helpers.

The artifact's format, manifest, checksums, verification and loading belong to
``features/artifact.py`` (read by this module and by the estimator alike); here a fitted model
is turned into the files and model-specific manifest fields (``model_kind``,
``feature_names``, ``input``, ``normalisation``, ``calibration``, ``label``, ``training``, ...;
listed there) and a model is restored from a verified :class:`~features.artifact.Artifact`.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from gnss_outliers import __version__
from gnss_outliers.features.artifact import (LAYOUT_INPUTS, ONNX_FILE, OUTPUT_NAMES,
                                             STATE_FILE, Artifact, open_artifact,
                                             write_artifact)
from gnss_outliers.features.errors import ArtifactError
from gnss_outliers.features.strict_json import dumps_strict, to_strict

from .calibration import Calibrator, calibrated_graph

ONNX_OPSET = 17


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
        STATE_FILE: dumps_strict({"params": model.params, "common": common,
                                  "state": state}).encode(),
        ONNX_FILE: calibrated_graph(model.onnx_model(), model.calibrator_).SerializeToString(),
    }
    for name, data in native.items():
        if name in files:
            raise ValueError(f"bad native file name '{name}'")
        files[name] = data
    onnx_proto = onnx.load_from_string(files[ONNX_FILE])
    onnx.checker.check_model(onnx_proto)
    manifest = {
        "model_kind": model.kind,
        "model_version": model.version,
        "package_version": __version__,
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
        "onnx": {"file": ONNX_FILE, "outputs": list(OUTPUT_NAMES),
                 "opsets": {o.domain or "ai.onnx": o.version for o in onnx_proto.opset_import}},
    }
    return write_artifact(path, manifest, files, overwrite=overwrite)


# ---------------------------------------------------------------------- reading
def load_artifact(cls, artifact: Artifact | str | Path):
    """Restore a model of class ``cls`` from an artifact (a verified :class:`Artifact` or a
    folder, verified here)."""
    art = open_artifact(artifact)
    if art.model_kind != cls.kind:
        raise ArtifactError(f"{art.path}: holds a '{art.model_kind}' model, not '{cls.kind}'")
    files = dict(art.files)
    state = json.loads(files.pop(STATE_FILE))
    model = cls(**state["params"])
    c = state["common"]
    model.feature_names_ = tuple(c["feature_names_"])
    model.threshold_ = float(c["threshold_"])
    model.training_data_sha256_ = c["training_data_sha256_"]
    model.label_rule_ = c["label_rule_"]
    model.n_train_rows_ = int(c["n_train_rows_"])
    model.calibrator_ = Calibrator.from_state(c.get("calibrator_"))
    files.pop(art.onnx_file)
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
