"""The predict stage: an exported model (any reference, ``pretrained:NAME`` included) on a
dataset.

A dataset with something to score against (ground truth, or its own NLOS labels) is read
through the features stage, so the scores use its labels; a user's drive with neither (raw
RINEX, say) needs no reference solution: the model's inputs are computed from its
observations and WLS fixes alone (``localize.model_predictions``, the same causal features).
Nothing is trained and nothing is downloaded.

Outputs (``<experiment>/<dataset>/predict/<model>`` by default, or ``--out``):
``predictions.parquet`` — ``time_gps_s``, ``sv_id``, ``p_nlos``, ``is_nlos_pred`` (the model's
decision at its own tuned threshold), ``pr_error_pred_m``, ``model_id`` — and ``summary.json``
with ``n_rows``, ``labelled``, and where the dataset has labels the label rules of the rows,
``nlos_f1`` / ``nlos_precision`` / ``nlos_recall`` at that threshold, PR-AUC, and the RMSE of
the predicted error against the reference solution's ``pr_error_m``; with ground truth also
``localizer_effect``: the online 2-D error of the localizer's default variant alone and with
the model's predictions (the pre-registered strategy of ``stages.localize.preregistered``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features import schemas as S
from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.estimation.registry import DEFAULT_VARIANT
from gnss_outliers.features.model_ref import ModelRef, parse_model_ref
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.models.metrics import (average_precision, classification_metrics,
                                          regression_metrics)

from .context import PipelineContext
from .model_registry import resolve_model
from .runner import StageOutput, StageResult, run_stage, stage_digest
from .stages import dataset_context, features, ingest

predictor = lazy_module("gnss_outliers.estimation.predictor")
#: the localize stage: the model's inputs from raw observations, and the localizer's effect
localize = lazy_module("gnss_outliers.pipelines.localize")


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


def has_labels(ing: StageResult) -> bool:
    """Whether an ingested dataset has something to score predictions against: ground truth
    (the reference solution's errors) or its own NLOS labels."""
    if "ground_truth.parquet" in ing.manifest["outputs"]:
        return True
    obs = ing.table("observations", S.OBSERVATIONS)
    return "nlos" in obs.columns and bool((obs["nlos"] >= 0).any())


def localizer_effect(ctx: PipelineContext, dataset: str, ref: ModelRef) -> dict:
    """The online 2-D error of the localizer's default variant on ``dataset`` alone and with
    the model's predictions (the pre-registered strategy), through the localize stage."""
    st = ctx.config.stages.localize.preregistered
    dctx = dataset_context(ctx, dataset)
    base = localize.localize(dctx, localize.LocalizeJob(dataset, DEFAULT_VARIANT))
    closed = localize.localize(dctx, localize.LocalizeJob(
        dataset, DEFAULT_VARIANT, st.strategy, model=ref.text, model_label=ref.label))
    row = lambda r: {k: r.summary["row"].get(k) for k in ("err2d_mean_m", "err2d_p95_m",
                                                          "availability", "solve_ms_mean")}
    a, b = row(base), row(closed)
    gain = (a["err2d_mean_m"] - b["err2d_mean_m"]) if None not in (
        a["err2d_mean_m"], b["err2d_mean_m"]) else None
    return {"variant": DEFAULT_VARIANT, "strategy": st.strategy, "online": True,
            "without_model": a, "with_model": b, "err2d_mean_gain_m": gain}


def predict(ctx: PipelineContext, dataset: str, model_ref: str | Path | ModelRef,
            out_dir: str | Path | None = None, force: bool = False,
            effect: bool = True) -> StageResult:
    """The model ``model_ref`` (any model reference: ``features/model_ref.py``) on
    ``dataset`` (module docstring); ``effect``: with ground truth, also run the localizer
    with and without it."""
    ref = parse_model_ref(model_ref)
    dctx = dataset_context(ctx, dataset)
    ing = ingest(dctx)
    labelled = has_labels(ing)
    upstream = features(dctx) if labelled else ing
    artifact = resolve_model(ctx, ref)
    out = Path(out_dir) if out_dir else (ctx.experiment_dir / dataset / "predict"
                                         / ref.folder_name)
    with_truth = effect and "ground_truth.parquet" in ing.manifest["outputs"]
    key = {"upstream": stage_digest(upstream), "labelled": labelled, "model": artifact.digest,
           "effect": with_truth,
           "localize": ctx.config.stages.localize.model_dump(mode="json") if with_truth
           else None}

    def compute() -> StageOutput:
        ap = predictor.ArtifactPredictor(artifact)
        head = {"dataset": dataset, "model": ref.text, "model_id": ap.model_id,
                "model_kind": ap.model_kind, "decision_threshold": ap.threshold,
                "feature_set": ap.feature_set, "feature_names": list(ap.feature_names),
                "labelled": labelled}
        if labelled:
            feats = upstream.table("features", S.FEATURES)
            p, e = ap.predict(feats)
            preds = predictor.predictions_frame(feats, p, e, ap.model_id)
            summary = {**head, **score_predictions(feats, p, e, ap.threshold)}
        else:
            preds = localize.model_predictions(artifact, ing.table("observations",
                                                                   S.OBSERVATIONS),
                                               online=False, positions=ing.table("wls", S.WLS))
            summary = {**head, "n_rows": int(len(preds)),
                       "epochs": int(preds["time_gps_s"].nunique()),
                       "nlos_fraction_predicted": float(np.mean(preds["p_nlos"] >= ap.threshold))
                       if len(preds) else None}
        preds["is_nlos_pred"] = preds["p_nlos"].to_numpy() >= ap.threshold
        if with_truth:
            summary["localizer_effect"] = localizer_effect(ctx, dataset, ref)
        return StageOutput({"predictions": (preds, S.PREDICTIONS)}, to_strict(summary))

    return run_stage("predict", out, key, compute, force=force,
                     provenance={"dataset": dataset})
