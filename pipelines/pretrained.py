"""Pretrained outlier predictors: trained on every labelled drive of an experiment, each with a
model card, written as ordinary artifact folders (ONNX + manifest, checksummed) that a
package ships as data (``gnss_outliers/pretrained/<NAME>/``) and ``pretrained:NAME`` names.

``gnss-outliers run configs/pretrained.yaml`` rebuilds them: the train stage fits every
entry of ``stages.pretrained.models`` on the pooled ``train_set`` (each drive cut by time, the
validation block calibrating and tuning the threshold), the evaluate stage scores the same
configurations on the honest protocol (out-of-distribution folds that never train on a test
drive: ``pipelines/folds.py``), and this stage writes each artifact with its **model card**
in the manifest (``card``): the training datasets with their receivers, drives and
licences, the feature set and the observables it needs, the calibration, the decision
threshold, the protocol's scores per receiver / place / city / cell fold with their spreads,
and the known failure modes. ``default`` names the entry ``pretrained:default`` resolves to:
an entry, or ``auto`` — the one with the best mean out-of-distribution NLOS F1 over the
protocol's distinct folds. ``index.json`` beside the folders lists them and the alias
(``features/model_ref.py`` resolves ``pretrained:default`` through it).
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.artifact import read_artifact_manifest
from gnss_outliers.features.feature_sets import feature_set
from gnss_outliers.features.model_ref import PRETRAINED_INDEX
from gnss_outliers.features.splits import TrainSet
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.features.tables import atomic_write_json
from gnss_outliers.models.base import load_model

from .config import load_experiment
from .context import PipelineContext
from .errors import ConfigError
from .folds import AXES, ORACLE, distinct_folds, pooled_ood
from . import crosseval

log = logging.getLogger("gnss_outliers")

#: raw observables each feature column is computed from (what a user's drive must log)
OBSERVABLES = {
    "el_deg": "satellite elevation (navigation data and a receiver position)",
    "az_deg": "satellite azimuth (navigation data and a receiver position)",
    "cn0_dbhz": "C/N0 per satellite",
    "residual_ls_m": "pseudoranges (a per-epoch WLS residual)",
    "rss_ls_m": "pseudoranges (a windowed WLS residual sum of squares)",
    "cn0_rel_dbhz": "C/N0 per satellite with its elevation (the receiver's own envelope)",
    "residual_z": "pseudoranges (WLS residuals over the epoch's spread)",
    "rss_z": "pseudoranges (windowed WLS residuals over the epoch's spread)",
    "cn0_change_dbhz": "C/N0 per satellite over time",
    "residual_change_z": "pseudoranges over time",
    "track_age_s": "epoch times of each satellite's track",
    "sats_in_view_frac": "satellites tracked per epoch",
    "across_track": "receiver positions over time (direction of travel)",
    "code_doppler_mps": "Doppler (0 where not logged)",
}


def train_set_of(ctx: PipelineContext) -> TrainSet:
    """The pooled datasets the pretrained models learn from."""
    st = ctx.config.stages.pretrained
    return TrainSet.parse(st.train_set or ctx.config.datasets)


def protocol_scores(folds: pd.DataFrame, kind: str, fs: str) -> dict:
    """The honest protocol's out-of-distribution scores of (``kind``, feature set ``fs``):
    per axis, every fold's NLOS F1 (mean over seeds, with its spread), PR-AUC, ECE and the
    oracle rule's F1 beside it, and the axis mean with its spread over the folds."""
    pooled = pooled_ood(folds)
    mine = pooled[(pooled["model"] == kind) & (pooled["feature_set"] == fs)]
    oracle = pooled[pooled["model"] == ORACLE].set_index(["axis", "held_out"])["f1"]
    rule = pooled[pooled["model"] == "cn0_threshold"].set_index(["axis", "held_out"])["f1"]
    out = {}
    for axis in AXES:
        g = mine[mine["axis"] == axis]
        if g.empty:
            continue
        rows = {}
        for r in g.itertuples():
            rows[r.held_out] = {
                "held_out_datasets": r.held_out_datasets, "train_datasets": r.train_datasets,
                "nlos_f1": r.f1, "nlos_f1_seed_sd": r.f1_seed_std, "seeds": int(r.n_seeds),
                "nlos_f1_adaptive": r.f1_adaptive, "pr_auc": r.pr_auc, "ece": r.ece,
                "oracle_rule_nlos_f1": oracle.get((axis, r.held_out), np.nan),
                "training_fold_rule_nlos_f1": rule.get((axis, r.held_out), np.nan)}
        f1 = g["f1"].to_numpy(np.float64)
        out[axis] = {"folds": rows, "mean_nlos_f1": float(np.mean(f1)),
                     "sd_over_folds": float(np.std(f1)),
                     "mean_oracle_rule_nlos_f1": float(np.nanmean(
                         [oracle.get((axis, h), np.nan) for h in g["held_out"]]))}
    d = distinct_folds(mine)
    out["distinct_folds"] = {"count": int(len(d)), "mean_nlos_f1": float(d["f1"].mean())
                             if len(d) else np.nan}
    return to_strict(out)


def choose_default(cards: dict[str, dict], rule: str) -> tuple[str, str]:
    """``(name, why)``: the entry ``pretrained:default`` points at."""
    if rule != "auto":
        if rule not in cards:
            raise ConfigError(f"stages.pretrained.default: '{rule}' is not an entry "
                              f"(entries: {sorted(cards)})")
        return rule, "named in the config"
    scored = {n: c["honest_protocol"]["distinct_folds"]["mean_nlos_f1"] for n, c in cards.items()
              if c["honest_protocol"].get("distinct_folds", {}).get("mean_nlos_f1") is not None}
    if not scored:
        raise ConfigError("stages.pretrained.default: auto needs the protocol's folds "
                          "(stages.evaluate.leave_one_out) for the entries")
    best = max(scored, key=scored.get)
    return best, (f"best mean out-of-distribution NLOS F1 over the protocol's distinct folds "
                  f"({scored[best]:.3f}; "
                  + ", ".join(f"{n} {v:.3f}" for n, v in sorted(scored.items())) + ")")


def model_card(ctx: PipelineContext, name: str, manifest: dict, folds: pd.DataFrame | None,
               failure_modes) -> dict:
    """The card of one pretrained entry (module docstring)."""
    cat = ctx.catalog
    ts = train_set_of(ctx)
    fs = manifest["feature_set"]
    return to_strict({
        "name": name, "model_kind": manifest["model_kind"], "feature_set": fs,
        "feature_names": manifest["feature_names"],
        "observables": sorted({OBSERVABLES.get(c, c) for c in manifest["feature_names"]}),
        "training": [{"dataset": n, **cat.properties(n),
                      "licence": cat.entry(n).licence or "see source",
                      "source": cat.entry(n).source.strip()} for n in ts],
        "calibration": manifest["calibration"].get("method"),
        "decision_threshold": manifest["label"]["decision_threshold"],
        "label_rule": manifest["label"]["rule"],
        "n_train_rows": manifest["n_train_rows"],
        "honest_protocol": (protocol_scores(folds, manifest["model_kind"], fs)
                            if folds is not None else {}),
        "known_failure_modes": list(failure_modes),
        "feature_set_description": feature_set(fs).description if fs != "custom" else fs,
    })


def protocol_folds(ctx: PipelineContext, own_folds: Path | None) -> Path | None:
    """The ``folds.csv`` that scores the entries: the evaluate stage of
    ``stages.pretrained.protocol`` (run, or reused from the workspace) when set — after
    checking that it trained these models with these parameters and splits — else this
    experiment's own."""
    st = ctx.config.stages.pretrained
    if not st.protocol:
        return own_folds
    pcfg = load_experiment(st.protocol, ctx.catalog)
    mine, theirs = ctx.config.stages.train, pcfg.stages.train
    for e in st.models.values():
        if mine.params.get(e.model, {}) != theirs.params.get(e.model, {}):
            raise ConfigError(f"stages.pretrained.protocol: {st.protocol} trains '{e.model}' "
                              f"with {theirs.params.get(e.model, {})}, this config with "
                              f"{mine.params.get(e.model, {})}: its scores would describe "
                              f"another model")
    if (mine.split, mine.guard_s) != (theirs.split, theirs.guard_s):
        raise ConfigError(f"stages.pretrained.protocol: {st.protocol} splits "
                          f"{list(theirs.split)} / {theirs.guard_s} s, this config "
                          f"{list(mine.split)} / {mine.guard_s} s")
    if not pcfg.stages.evaluate.leave_one_out:
        raise ConfigError(f"stages.pretrained.protocol: {st.protocol} runs no "
                          f"out-of-distribution folds (stages.evaluate.leave_one_out)")
    ev = crosseval.evaluate(ctx.with_config(pcfg))
    return Path(ev["out_dir"]) / "folds.csv"


def build_pretrained(ctx: PipelineContext, trained: list[dict], folds_csv: Path | None,
                     out_dir: Path | None = None) -> dict:
    """Write every pretrained entry (from the train stage's artifacts on the pooled train
    set) with its card into ``out_dir`` (default ``<experiment>/pretrained``) and the
    ``index.json`` naming the default; returns the index."""
    st = ctx.config.stages.pretrained
    ts = train_set_of(ctx)
    out_dir = Path(out_dir or st.out or ctx.experiment_dir / "pretrained")
    folds_csv = protocol_folds(ctx, folds_csv)
    folds = pd.read_csv(folds_csv) if folds_csv is not None and folds_csv.is_file() else None
    by_kind = {t["kind"]: t for t in trained if TrainSet.parse(t["train_set"]) == ts}
    cards, written = {}, {}
    for name, entry in st.models.items():
        if entry.model not in by_kind:
            raise ConfigError(f"stages.pretrained.models.{name}: '{entry.model}' was not "
                              f"trained on {ts.name} (add it to stages.train.models)")
        src = Path(by_kind[entry.model]["artifact"])
        model = load_model(src)
        manifest = read_artifact_manifest(src)
        card = model_card(ctx, name, manifest, folds, entry.failure_modes)
        cards[name] = card
        written[name] = model.save(out_dir / name, metrics=manifest.get("metrics"),
                                   training=manifest.get("training"), card=card)
    default, why = choose_default(cards, st.default)
    index = {"default": default, "default_chosen": why, "train_set": ts.name,
             "models": {n: {"folder": n, "model_kind": c["model_kind"],
                            "feature_set": c["feature_set"]} for n, c in cards.items()}}
    atomic_write_json(out_dir / PRETRAINED_INDEX, to_strict(index))
    for stale in (p for p in out_dir.iterdir() if p.is_dir() and p.name not in cards):
        shutil.rmtree(stale)
    log.info("pretrained: %s into %s (default: %s)", ", ".join(cards), out_dir, default)
    return {**index, "out_dir": str(out_dir)}
