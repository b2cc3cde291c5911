"""Pretrained models out of the box: ``gnss-outliers models`` lists them (the default marked)
and the registered ones, ``--show`` prints a card, ``pretrained:default`` resolves through the
index, and ``predict`` on a user's drive with neither ground truth nor labels writes
predictions without a reference solution."""

from __future__ import annotations

import json

import numpy as np
import pytest
from feature_frames import synthetic_features

import gnss_outliers as go
from gnss_outliers.features import model_ref
from gnss_outliers.features.model_ref import parse_model_ref
from gnss_outliers.models.base import build_model
from gnss_outliers.pipelines import cli

CARD = {"name": "xgb-small", "model_kind": "xgboost", "feature_set": "invariant",
        "feature_set_description": "receiver-invariant", "feature_names": [],
        "observables": ["C/N0 per satellite"], "calibration": "platt",
        "decision_threshold": 0.4, "label_rule": "dataset", "n_train_rows": 10,
        "training": [{"dataset": "d", "receiver": "r", "place": "p", "city": "c",
                      "drive": "d", "licence": "MIT", "source": "s"}],
        "honest_protocol": {"cell": {"folds": {"d": {"nlos_f1": 0.6, "nlos_f1_seed_sd": 0.01,
                                                     "seeds": 3}},
                                     "mean_nlos_f1": 0.6, "sd_over_folds": 0.0,
                                     "mean_oracle_rule_nlos_f1": 0.62},
                            "distinct_folds": {"count": 1, "mean_nlos_f1": 0.6}},
        "known_failure_modes": ["phones"]}


@pytest.fixture()
def shipped(tmp_path, monkeypatch):
    """A package-data folder with one pretrained model and the index naming it default."""
    root = tmp_path / "pretrained"
    df = synthetic_features("d", n_epochs=150, n_sats=7, seed=4)
    model = build_model("xgboost", {"n_estimators": 10}).fit(df)
    model.save(root / "xgb-small", card=CARD)
    (root / "index.json").write_text(json.dumps({"default": "xgb-small"}))
    monkeypatch.setattr(model_ref, "pretrained_root", lambda: root)
    return root


def test_default_resolves_through_the_index(shipped):
    assert parse_model_ref("pretrained:default").path == shipped / "xgb-small"
    assert model_ref.available_pretrained() == ["default", "xgb-small"]
    with pytest.raises(go.ArtifactError, match="available: default, xgb-small"):
        parse_model_ref("pretrained:nope")


def test_models_lists_and_shows_the_card(shipped, tmp_path, capsys):
    rows = go.list_models(workspace=tmp_path / "ws")
    assert list(rows["reference"]) == ["pretrained:xgb-small"]
    assert bool(rows["default"].iloc[0]) and rows["ood_nlos_f1"].iloc[0] == pytest.approx(0.6)
    assert cli.main(["models", "--workspace", str(tmp_path / "ws")]) == 0
    out = capsys.readouterr().out
    assert "pretrained:xgb-small (default)" in out and "0.600" in out
    assert cli.main(["models", "--show", "default", "--workspace", str(tmp_path / "ws")]) == 0
    text = capsys.readouterr().out
    for part in ("xgb-small: xgboost", "licence: MIT", "cell: mean 0.600", "phones",
                 "C/N0 rule tuned on each target's own labels: 0.620"):
        assert part in text, part
    assert go.model_card("pretrained:default")["name"] == "xgb-small"
    assert cli.main(["models", "--show", "pretrained:nope"]) == 2
    assert "no such pretrained model" in capsys.readouterr().err


@pytest.mark.real_data
def test_predict_on_a_drive_without_truth_or_labels_needs_no_reference(shipped, data_dir,
                                                                      tmp_path):
    tst = data_dir / "urbannav_hk_tst_20190428"
    (tmp_path / "mine.yaml").write_text(
        "datasets:\n  raw_drive:\n    reader: rinex\n    files:\n"
        f"      obs: {tst / 'COM3_190428_124409.obs'}\n"
        f"      nav: [{tst / 'hksc1180.19n'}, {tst / 'hksc1180.19b'}]\n"
        "    constellations: [G, C]\n")
    ds = go.load_dataset("raw_drive", catalog=[tmp_path / "mine.yaml"],
                         workspace=tmp_path / "ws")
    preds = go.predict(ds, "pretrained:default")
    s = preds.attrs["summary"]
    assert not s["labelled"] and s["n_rows"] == len(preds) > 10000
    assert preds["p_nlos"].between(0, 1).all()
    assert np.array_equal(preds["is_nlos_pred"], preds["p_nlos"] >= s["decision_threshold"])
    assert "localizer_effect" not in s
    # no reference solution was computed for it
    assert not list((tmp_path / "ws").rglob("reference/manifest.json"))
