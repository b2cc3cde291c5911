"""The shipped default predictor is reproducible: rebuilt from the shared data with the
shipped config (``configs/pretrained.yaml``'s train stage), it scores within a stated tolerance
of the artifact in the package on a fixed dataset.

The rebuild ingests the nine labelled real drives and fits the shipped XGBoost entry on their
pooled training blocks (a few minutes), so it is kept out of ``make test`` (marker ``rebuild``)
and run by CI after it (``.ci/run``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gnss_outliers.features.model_ref import PRETRAINED_INDEX, pretrained_folder, pretrained_root
from gnss_outliers.models.base import load_model
from gnss_outliers.models.metrics import classification_metrics
from gnss_outliers.pipelines import training
from gnss_outliers.pipelines.config import load_experiment
from gnss_outliers.pipelines.context import make_context

pytestmark = [pytest.mark.real_data, pytest.mark.rebuild]

#: the entry rebuilt, and the fixed dataset it is scored on (its test block)
ENTRY, FIXED = "xgboost-invariant", "urbannav_hk2021_tst_ublox"
#: a rebuild's NLOS F1 and mean probability may differ from the shipped artifact's by this
#: much (XGBoost's histogram fits differ in the last bits between thread counts)
F1_TOLERANCE, PROBABILITY_TOLERANCE = 0.02, 0.02


def test_a_rebuild_scores_like_the_shipped_artifact(data_dir, tmp_path):
    index = json.loads((pretrained_root() / PRETRAINED_INDEX).read_text())
    assert ENTRY in index["models"], f"{ENTRY} is not shipped: {sorted(index['models'])}"
    cfg = load_experiment("pretrained").model_copy(update={"workspace": str(tmp_path)})
    ctx = make_context(cfg, data_dir=data_dir, workspace=tmp_path)
    pool = "+".join(cfg.datasets)
    kind = index["models"][ENTRY]["model_kind"]
    rebuilt = load_model(training.train_model(ctx, pool, kind)["artifact"])
    shipped = load_model(pretrained_folder(ENTRY))
    tables, _ = training.load_feature_tables(ctx, [FIXED])
    test = training.time_split(ctx, cfg.datasets).test_rows(tables[FIXED])
    y = test["is_nlos"].to_numpy(bool)
    p_new, p_old = rebuilt.predict_p_nlos(test), shipped.predict_p_nlos(test)
    f1_new = classification_metrics(y, rebuilt.predict(test))["nlos_f1"]
    f1_old = classification_metrics(y, shipped.predict(test))["nlos_f1"]
    assert abs(f1_new - f1_old) <= F1_TOLERANCE, (f1_new, f1_old)
    assert float(np.mean(np.abs(p_new - p_old))) <= PROBABILITY_TOLERANCE
