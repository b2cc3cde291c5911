"""The predict stage: an exported model scored on any dataset's feature table.

Outputs (``<experiment>/<dataset>/predict/<model>`` by default, or ``--out``):
``predictions.parquet`` — ``time_gps_s``, ``sv_id``, ``p_nlos``, ``is_nlos_pred`` (the model's
decision at its own tuned threshold), ``pr_error_pred_m``, ``model_id`` — and ``summary.json``
with ``n_rows``, the label rules of the rows and, where the dataset has labels,
``nlos_f1`` / ``nlos_precision`` / ``nlos_recall`` at that threshold, PR-AUC, and the RMSE of
the predicted error against the reference solution's ``pr_error_m``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features import schemas as S
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.model_ref import ModelRef, parse_model_ref
from gnss_outliers.models.metrics import (average_precision, classification_metrics,
                                          regression_metrics)

from .context import PipelineContext
from .model_registry import resolve_model
from .runner import StageOutput, StageResult, run_stage, stage_digest
from .stages import dataset_context, features

predictor = lazy_module("gnss_outliers.estimation.predictor")


def score_predictions(feats: pd.DataFrame, p: np.ndarray, e: np.ndarray,
                      threshold: float) -> dict:
    """Scores of predictions against a features table's labels (NLOS at ``threshold``)."""
    y = feats["is_nlos"].to_numpy(bool)
    out = {"n_rows": int(len(feats)),
           "label_rules": {str(k): int(v) for k, v in
                           feats["label_rule"].value_counts().sort_index().items()},
           "nlos_fraction": float(y.mean()) if len(y) else None}
    if len(feats) and len(np.unique(y)) == 2:
        c = classification_metrics(y, p >= threshold)
        out.update({k: c[k] for k in ("nlos_f1", "nlos_precision", "nlos_recall", "accuracy")})
        out["nlos_pr_auc"] = average_precision(y, p)
    err = feats["pr_error_m"].to_numpy(np.float64)
    ok = np.isfinite(err)
    if ok.any():
        r = regression_metrics(err[ok], e[ok])
        out["error_rmse_m"], out["error_mae_m"] = r["rmse_m"], r["mae_m"]
    return out


def predict(ctx: PipelineContext, dataset: str, model_ref: str | Path | ModelRef,
            out_dir: str | Path | None = None, force: bool = False) -> StageResult:
    """Score the model ``model_ref`` (any model reference: ``features/model_ref.py``) on
    ``dataset``."""
    ref = parse_model_ref(model_ref)
    dctx = dataset_context(ctx, dataset)
    feat_res = features(dctx)
    artifact = resolve_model(ctx, ref)
    out = Path(out_dir) if out_dir else (ctx.experiment_dir / dataset / "predict"
                                         / ref.folder_name)
    key = {"features": stage_digest(feat_res), "model": artifact.digest}

    def compute() -> StageOutput:
        feats = feat_res.table("features", S.FEATURES)
        ap = predictor.ArtifactPredictor(artifact)
        p, e = ap.predict(feats)
        preds = predictor.predictions_frame(feats, p, e, ap.model_id)
        preds["is_nlos_pred"] = p >= ap.threshold
        summary = {"dataset": dataset, "model": ref.text, "model_id": ap.model_id,
                   "model_kind": ap.model_kind, "decision_threshold": ap.threshold,
                   "feature_set": ap.feature_set, "feature_names": list(ap.feature_names),
                   **score_predictions(feats, p, e, ap.threshold)}
        return StageOutput({"predictions": (preds, S.PREDICTIONS)}, summary)

    return run_stage("predict", out, key, compute, force=force,
                     provenance={"dataset": dataset})
