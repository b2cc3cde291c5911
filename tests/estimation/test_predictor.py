"""The onnxruntime predictor: parity with the native models, integrity checks, isolation from
the training stack, online (epoch-by-epoch) prediction and the output formats."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
from _synth_features import FAST_PARAMS, make_features, split_frames  # noqa: E402

from gnss_outliers.estimation.predictor import (ArtifactPredictor,  # noqa: E402
                                                OnlinePredictor, gnssfgo_csv,
                                                predictions_frame)
from gnss_outliers.features.errors import ArtifactError  # noqa: E402
from gnss_outliers.models.base import build_model  # noqa: E402
from gnss_outliers.models.registry import MODEL_KINDS  # noqa: E402


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    train, val, test = split_frames(make_features(n_epochs=150, n_sats=10, seed=11,
                                                  n_sequences=2))
    root = tmp_path_factory.mktemp("artifacts")
    out = {}
    for kind in MODEL_KINDS:
        m = build_model(kind, FAST_PARAMS[kind]).fit(train, val)
        out[kind] = (m, m.save(root / kind))
    return out, test


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_onnx_matches_native(kind, artifacts):
    models, test = artifacts
    m, path = models[kind]
    p_ref, e_ref = m.predict_outputs(test)
    pred = ArtifactPredictor(path)
    p, e = pred.predict(test)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-5)
    # float32 graph outputs: 1e-5 relative to the error's size in metres
    assert np.all(np.abs(e - e_ref) <= 1e-5 * np.maximum(1.0, np.abs(e_ref)))
    assert pred.threshold == pytest.approx(m.threshold_)
    assert pred.feature_names == m.feature_names_


@pytest.mark.parametrize("kind", ["xgboost", "lstm", "te_lstm"])
def test_online_equals_offline(kind, artifacts):
    models, test = artifacts
    _, path = models[kind]
    pred = ArtifactPredictor(path)
    seq = test[test.sequence == test.sequence.iloc[0]].sort_values(["time_gps_s", "sv_id"])
    p_off, e_off = pred.predict(seq)
    online = OnlinePredictor(pred)
    p_on, e_on = np.empty(len(seq)), np.empty(len(seq))
    pos = 0
    for t, ep in seq.groupby("time_gps_s", sort=True):
        p, e = online.update(t, ep.sv_id.tolist(), ep[list(pred.feature_names)].to_numpy())
        p_on[pos:pos + len(ep)], e_on[pos:pos + len(ep)] = p, e
        pos += len(ep)
    np.testing.assert_allclose(p_on, p_off, atol=1e-5)
    np.testing.assert_allclose(e_on, e_off, atol=1e-4, rtol=1e-5)


def test_tampered_and_missing_files_refused(artifacts, tmp_path):
    import shutil
    models, _ = artifacts
    src = models["xgboost"][1]
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    raw = bytearray((bad / "model.onnx").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (bad / "model.onnx").write_bytes(bytes(raw))
    with pytest.raises(ArtifactError, match="'model.onnx'"):
        ArtifactPredictor(bad)
    shutil.rmtree(bad)
    shutil.copytree(src, bad)
    (bad / "xgb_regressor.json").write_text("{}")
    with pytest.raises(ArtifactError, match="xgb_regressor.json"):
        ArtifactPredictor(bad)
    (bad / "xgb_regressor.json").unlink()
    with pytest.raises(ArtifactError, match="missing"):
        ArtifactPredictor(bad)
    shutil.rmtree(bad)
    shutil.copytree(src, bad)
    man = json.loads((bad / "manifest.json").read_text())
    man["files"].pop("model.onnx")
    (bad / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ArtifactError, match="model.onnx"):
        ArtifactPredictor(bad)
    from gnss_outliers.models.base import load_model
    shutil.rmtree(bad)
    shutil.copytree(models["lstm"][1], bad)
    (bad / "state_dict.pt").write_bytes(b"x" + (bad / "state_dict.pt").read_bytes())
    with pytest.raises(ArtifactError, match="state_dict.pt"):
        load_model(bad)


@pytest.mark.parametrize("fault", ["format_version", "no_state", "bad_json"])
def test_both_readers_keep_one_set_of_rules(fault, artifacts, tmp_path):
    """The estimator and the model loader read artifacts through one owner
    (``features/artifact.py``): each fault is refused by both, with the same message."""
    import shutil

    from gnss_outliers.models.base import load_model
    models, _ = artifacts
    bad = tmp_path / "bad"
    shutil.copytree(models["xgboost"][1], bad)
    man = json.loads((bad / "manifest.json").read_text())
    if fault == "format_version":
        man["format_version"] = 99
        (bad / "manifest.json").write_text(json.dumps(man))
        want = "format version 99"
    elif fault == "no_state":
        man["files"].pop("state.json")
        (bad / "manifest.json").write_text(json.dumps(man))
        want = "state.json"
    else:
        (bad / "manifest.json").write_text("{not json")
        want = "not valid JSON"
    msgs = []
    for reader in (ArtifactPredictor, load_model):
        with pytest.raises(ArtifactError, match=want) as exc:
            reader(bad)
        msgs.append(str(exc.value))
    assert msgs[0] == msgs[1]


def test_manifest_parsed_once_per_load(artifacts, monkeypatch):
    from gnss_outliers.features import artifact as A
    from gnss_outliers.models.base import load_model
    models, _ = artifacts
    calls = []
    real = A.read_artifact_manifest
    monkeypatch.setattr(A, "read_artifact_manifest", lambda p: calls.append(p) or real(p))
    art = A.open_artifact(models["xgboost"][1])
    ArtifactPredictor(art)
    load_model(art)
    assert len(calls) == 1


def test_predictor_does_not_import_training_stack(artifacts, tmp_path):
    models, test = artifacts
    test.to_csv(tmp_path / "f.csv", index=False)
    code = f"""
import sys, pandas as pd
from gnss_outliers.estimation.predictor import ArtifactPredictor, OnlinePredictor
df = pd.read_csv({str(tmp_path / 'f.csv')!r})
for path in {[str(models[k][1]) for k in MODEL_KINDS]!r}:
    p, e = ArtifactPredictor(path).predict(df)
    assert len(p) == len(df)
banned = [m for m in ("torch", "sklearn", "xgboost", "lightning", "mlflow", "onnxmltools",
                      "skl2onnx") if m in sys.modules]
print("BANNED", banned)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "BANNED []" in r.stdout, r.stdout


def test_feature_mismatch_refused(artifacts):
    models, test = artifacts
    pred = ArtifactPredictor(models["svm"][1])
    col = pred.feature_names[-1]
    with pytest.raises(ValueError, match=col):
        pred.predict(test.drop(columns=[col]))


def test_predictions_frame_and_gnssfgo_csv():
    feats = pd.DataFrame({"time_gps_s": [2000 * 604800 + 10.0, 2000 * 604800 + 10.0,
                                         2000 * 604800 + 9.0],
                          "sv_id": ["G05", "C14", "G05"]})
    pf = predictions_frame(feats, [0.9, 0.2, 0.5], [30.0, 1.0, 2.0], "xgboost-abc")
    assert list(pf.columns) == ["time_gps_s", "sv_id", "p_nlos", "pr_error_pred_m", "model_id"]
    assert (pf.model_id == "xgboost-abc").all()
    csv = gnssfgo_csv(pf, threshold=0.5)
    assert csv.splitlines() == ["tow,prn,isLOS", "9.000,G05,0", "10.000,C14,1", "10.000,G05,0"]
    assert gnssfgo_csv(pf, 0.95, prn_style="number").splitlines()[1] == "9.000,5,1"
    with pytest.raises(ValueError):
        predictions_frame(feats, [0.1], [0.0], "m")
