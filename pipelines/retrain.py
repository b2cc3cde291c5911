"""``gnss-outliers retrain CONFIG``: scheduled, unattended retraining with champion/challenger.

Meant for cron or a systemd timer (``docs/scheduling.md``):

1. takes the experiment's lock (``<workspace>/<experiment>/retrain.lock``, a ``filelock``
   file lock, waiting at most ``lock_timeout_s``); if another run holds it the command exits
   with code 3 and says which lock file it is;
2. runs ingest -> reference -> features -> train through the runner, so only the stages
   whose inputs changed are recomputed (a new raw file, a changed setting);
3. every model that was retrained is a new version of ``{experiment}-{model}-{train_set}``
   with the alias ``challenger``. Challenger and champion are scored on **the same
   evaluation data, which neither was trained on**: the test (last) time block of every
   dataset recorded on one of the train set's drives (siblings included) plus every row of
   the experiment's datasets of other drives (``promotion.evaluation``), less every row inside
   the time spans of a drive either model saw in its training or validation blocks (recorded
   in each artifact's manifest). The challenger
   becomes ``promotion.alias`` (``champion``) only if it beats the champion by the margin
   ``promotion.min_improvement``. A model with no champion yet becomes the first champion —
   with ``promotion.baseline`` (a model reference, e.g. ``pretrained:default``) only if it
   beats that model by the same rule on the data neither saw;
4. logs every decision (promoted, refused, first champion, unchanged) to MLflow as a run with
   both scores, the evaluation data's digest and row count, tags and params; the closed loop
   runs afterwards when ``stages.localize.datasets`` is set.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import filelock
import numpy as np
import pandas as pd

from gnss_outliers.features.artifact import read_artifact_manifest
from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.splits import TimeSplit, TrainSet, dataset_drives, unseen_rows
from gnss_outliers.features.strict_json import to_strict
from gnss_outliers.features.tables import atomic_write_json
from gnss_outliers.models.base import frame_sha256, load_model
from gnss_outliers.models.metrics import average_precision, evaluate

from . import closed_loop, experiment, training
from . import model_registry as registry
from .config import Promotion
from .context import PipelineContext
from .errors import ConfigError, LockedError
from .executor import run_units
from .tracking import tracked_run

log = logging.getLogger("gnss_outliers")

CHALLENGER_ALIAS = "challenger"
LOCK_NAME = "retrain.lock"


def lock_path(ctx: PipelineContext) -> Path:
    return ctx.experiment_dir / LOCK_NAME


def acquire_lock(ctx: PipelineContext):
    """The experiment's FileLock, acquired; raises ``cli.LockedError`` if another run holds it
    for longer than ``lock_timeout_s``."""
    cfg = ctx.config
    path = lock_path(ctx)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = filelock.FileLock(str(path), timeout=cfg.lock_timeout_s)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise LockedError(f"another retrain of experiment '{cfg.experiment}' is running "
                          f"(lock {path} held; waited {cfg.lock_timeout_s:g} s); "
                          f"nothing done") from None
    return lock


# --------------------------------------------------------------------------- the decision

@dataclass(frozen=True)
class Decision:
    """What happened to one challenger, and the data both were scored on."""

    action: str                 # 'promoted', 'refused', 'first_champion', 'unchanged'
    challenger_score: float
    champion_score: float | None
    reason: str
    evaluation_rows: int = 0
    evaluation_digest: str = ""


def decide(challenger: float, champion: float | None, rule: Promotion) -> Decision:
    """Apply the promotion rule (module docstring) to two scores."""
    if not (challenger is not None and math.isfinite(challenger)):
        return Decision("refused", challenger, champion, f"challenger {rule.metric} is not finite")
    if champion is None or not math.isfinite(champion):
        return Decision("first_champion", challenger, champion,
                        f"no scored champion; challenger {rule.metric} = {challenger:.4f}")
    gain = (challenger - champion) if rule.higher_is_better else (champion - challenger)
    cmp = ">=" if rule.higher_is_better else "<="
    if gain >= rule.min_improvement:
        return Decision("promoted", challenger, champion,
                        f"challenger {rule.metric} {challenger:.4f} vs champion {champion:.4f}: "
                        f"gain {gain:+.4f} >= {rule.min_improvement:g}")
    return Decision("refused", challenger, champion,
                    f"challenger {rule.metric} {challenger:.4f} vs champion {champion:.4f}: "
                    f"gain {gain:+.4f} < {rule.min_improvement:g} (needs {cmp})")


def seen_by_drive(manifest: dict, drives: dict[str, str]) -> dict[str, list]:
    """The spans a model's artifact says it trained on, per drive (older artifacts keyed
    them by dataset: mapped to the dataset's drive, so a sibling's rows count as seen)."""
    seen = manifest.get("training") or {}
    if "seen_drive_spans_gps_s" in seen:
        return dict(seen["seen_drive_spans_gps_s"])
    out: dict[str, list] = {}
    for name, spans in (seen.get("seen_spans_gps_s") or {}).items():
        out.setdefault(drives.get(name, name), []).extend(spans)
    return out


def evaluation_data(tables: dict[str, pd.DataFrame], train_set: str, split: TimeSplit,
                    where: str, manifests: list[dict]) -> pd.DataFrame:
    """The rows both models are scored on (module docstring, step 3): the test blocks of the
    datasets on the train set's drives and/or every dataset of another drive, less every
    span any of ``manifests`` saw (``features.splits.unseen_rows``)."""
    drives = dataset_drives(tables)
    return unseen_rows(tables, TrainSet.parse(train_set), split, where,
                       [seen_by_drive(m, drives) for m in manifests])


def score_artifact(artifact: Path, metric: str, data: pd.DataFrame) -> float:
    """``metric`` (a key of ``models.metrics.evaluate``, or ``nlos_pr_auc``) of an exported
    model on ``data`` at the model's own tuned threshold; NaN without data."""
    if data.empty:
        return float("nan")
    model = load_model(artifact)
    p, e = model.predict_outputs(data)
    y = data["is_nlos"].to_numpy(bool)
    m = evaluate(y, p, data["pr_error_m"].to_numpy(np.float64), e, threshold=model.threshold_)
    m["nlos_pr_auc"] = average_precision(y, p)
    if metric not in m:
        raise ConfigError(f"promotion.metric '{metric}' is not a metric; known: {sorted(m)}")
    return float(m[metric])


def frame_key(df: pd.DataFrame) -> str:
    """A short digest of the rows a decision scored on (keys and labels)."""
    return frame_sha256(df, ["dataset", "time_gps_s", "sv_id", "is_nlos"])[:16] if len(df) \
        else "empty"


@dataclass(frozen=True)
class Candidate:
    """A freshly registered version waiting for its promotion decision."""

    name: str
    version: str
    artifact: str
    train_set: str


def _score_unit(artifact: str, metric: str, train_set: str, split: TimeSplit, where: str,
                pair: tuple[str, ...], tables: dict[str, pd.DataFrame]) -> tuple[float, int, str]:
    """One score, in whichever worker the executor chose (the tables are shipped once): the
    model ``artifact`` on the evaluation data of the models in ``pair`` (neither saw it);
    also the row count and digest of that data."""
    data = evaluation_data(tables, train_set, split, where,
                           [read_artifact_manifest(a) for a in pair])
    return score_artifact(Path(artifact), metric, data), len(data), frame_key(data)


def promote_all(ctx: PipelineContext, candidates: list[Candidate],
                tables: dict[str, pd.DataFrame]) -> list[Decision]:
    """Alias each candidate as challenger, score it and the champion it faces on the same
    evaluation data (module docstring), and move the champion alias when the rule says so;
    in order, so a candidate faces the champion that the ones before it (under the same name)
    left.

    Every score a decision may need is computed first, in one fan-out through the executor:
    each challenger against each champion it may face (the one before this round, or an
    earlier challenger of the same name), both scored on the data neither of the two saw."""
    cfg, uri = ctx.config, ctx.tracking_uri()
    rule = cfg.promotion
    # what a model without a champion faces: the configured baseline, else nothing
    baseline = str(registry.resolve_model(ctx, rule.baseline).path) if rule.baseline else None
    champions: dict[str, tuple[str | None, str | None]] = {}
    for c in candidates:
        if c.name not in champions:
            v = registry.get_alias_version(c.name, rule.alias, uri)
            d = (str(registry.resolve_model(ctx, f"models:/{c.name}@{rule.alias}").path)
                 if v else None)
            champions[c.name] = (v, d)
    needed: list[tuple[str, str, tuple[str, ...]]] = []
    for k, c in enumerate(candidates):
        opponents = ([champions[c.name][1]] if champions[c.name][1]
                     else [baseline] if baseline else [])
        opponents += [e.artifact for e in candidates[:k] if e.name == c.name]
        needed.append((c.artifact, c.train_set, (c.artifact,)))
        for o in opponents:
            needed += [(c.artifact, c.train_set, (c.artifact, o)),
                       (o, c.train_set, (c.artifact, o))]
    needed = list(dict.fromkeys(needed))
    # the tables' own epochs cut the drives; whatever either model saw is dropped anyway
    st = cfg.stages.train
    split = TimeSplit.from_frames(tables.values(), st.split, st.guard_s)
    scores = dict(zip(needed, run_units(
        _score_unit, [(a, rule.metric, t, split, rule.evaluation, pair) for a, t, pair in needed],
        cfg.parallel, shared=tables, desc="retrain scoring", noun="scores", kept=False)))
    decisions = []
    for c in candidates:
        registry.set_alias(c.name, c.version, CHALLENGER_ALIAS, uri)
        champ_version, champ_dir = champions[c.name]
        if champ_version is not None and champ_version != str(c.version):
            pair = (c.artifact, champ_dir)
            (s_new, rows, digest), s_old = scores[(c.artifact, c.train_set, pair)], \
                scores[(champ_dir, c.train_set, pair)][0]
        elif champ_version is None and baseline is not None:
            pair = (c.artifact, baseline)
            (s_new, rows, digest), s_old = scores[(c.artifact, c.train_set, pair)], \
                scores[(baseline, c.train_set, pair)][0]
        else:
            (s_new, rows, digest), s_old = scores[(c.artifact, c.train_set, (c.artifact,))], None
        d = decide(s_new, s_old, rule)
        reason = (f"no champion yet, against the baseline {rule.baseline}: {d.reason}"
                  if champ_version is None and baseline is not None else d.reason)
        d = Decision(d.action, d.challenger_score, d.champion_score, reason, rows, digest)
        if d.action in ("promoted", "first_champion"):
            registry.set_alias(c.name, c.version, rule.alias, uri)
            champions[c.name] = (str(c.version), c.artifact)
        decisions.append(d)
    return decisions


def promote_if_better(ctx: PipelineContext, name: str, version: str, artifact: Path,
                      train_set: str, tables: dict[str, pd.DataFrame]) -> Decision:
    """:func:`promote_all` for one new ``version`` of ``name``."""
    return promote_all(ctx, [Candidate(name, str(version), str(artifact), train_set)],
                       tables)[0]


def _log_decision(ctx: PipelineContext, name: str, version: str | None,
                  champion_before: str | None, champion_after: str | None, train_set: str,
                  kind: str, d: Decision) -> str:
    cfg = ctx.config
    with tracked_run(ctx.mlflow_experiment, ctx.tracking_uri(), ctx.workspace,
                     f"retrain-{kind}-{train_set}",
                     tags={"stage": "retrain", "decision": d.action, "registered_model": name,
                           "challenger_version": str(version),
                           "champion_version_before": str(champion_before),
                           "champion_version_after": str(champion_after)}) as mlflow:
        mlflow.log_params({"promotion.metric": cfg.promotion.metric,
                           "promotion.evaluation": cfg.promotion.evaluation,
                           "promotion.higher_is_better": cfg.promotion.higher_is_better,
                           "promotion.min_improvement": cfg.promotion.min_improvement,
                           "promotion.alias": cfg.promotion.alias, "train_set": train_set,
                           "model_kind": kind, "evaluation_rows": d.evaluation_rows,
                           "evaluation_digest": d.evaluation_digest, "reason": d.reason[:500]})
        m = {}
        if d.challenger_score is not None and math.isfinite(d.challenger_score):
            m["challenger_score"] = d.challenger_score
        if d.champion_score is not None and math.isfinite(d.champion_score):
            m["champion_score"] = d.champion_score
        if m:
            mlflow.log_metrics(m)
        return mlflow.active_run().info.run_id


# --------------------------------------------------------------------------- the command

def retrain(ctx: PipelineContext) -> dict:
    """One unattended retraining round (module docstring); the caller holds the lock."""
    cfg, uri = ctx.config, ctx.tracking_uri()
    t0 = time.perf_counter()
    training.check_model_params(ctx)
    experiment.prepare_datasets(ctx)
    trained = experiment.train_all(ctx)
    tables, _ = training.load_feature_tables(ctx, list(cfg.datasets))
    entries = []
    for t in trained:
        name = (t.get("mlflow") or {}).get("registered_model")
        version = (t.get("mlflow") or {}).get("version")
        if name is None or version is None:
            if not cfg.stages.train.register_models:
                raise ConfigError("retrain needs stages.train.register_models: true")
            raise MissingDataError(f"{t['kind']} on {t['train_set']}: the train stage "
                                   f"recorded no registry version")
        entries.append((t, name, str(version),
                        registry.get_alias_version(name, cfg.promotion.alias, uri)))
    # a version whose inputs did not change stays as it is once a champion exists; without
    # one (a first run that registered no alias) it is scored and becomes the first
    fresh = iter(promote_all(ctx, [Candidate(name, version, str(t["artifact"]), t["train_set"])
                                   for t, name, version, before in entries
                                   if not (t["cached"] and before is not None)], tables))
    decisions = []
    for t, name, version, before in entries:
        if t["cached"] and before is not None:
            d = Decision("unchanged", float("nan"), None,
                         f"inputs unchanged; version {version} stays as it is "
                         f"(champion: version {before})")
        else:
            d = next(fresh)
        after = registry.get_alias_version(name, cfg.promotion.alias, uri)
        run_id = _log_decision(ctx, name, version, before, after, t["train_set"], t["kind"], d)
        log.info("retrain %s on %s: %s (%s)", t["kind"], t["train_set"], d.action, d.reason)
        decisions.append({"model": name, "kind": t["kind"], "train_set": t["train_set"],
                          "version": version, "champion_before": before,
                          "champion_after": after, "action": d.action, "reason": d.reason,
                          "challenger_score": d.challenger_score,
                          "champion_score": d.champion_score,
                          "evaluation_rows": d.evaluation_rows,
                          "evaluation_digest": d.evaluation_digest, "mlflow_run_id": run_id})
    loop = None
    if cfg.stages.localize.datasets:
        loop = closed_loop.closed_loop(ctx, trained)
    summary = {"experiment": cfg.experiment, "decisions": decisions,
               "closed_loop": loop["out_dir"] if loop else None,
               "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_json(ctx.experiment_dir / "retrain_summary.json",
                      to_strict(summary))
    lines = [f"retrain {cfg.experiment}: {len(decisions)} model(s), "
             f"{summary['wall_s']:.1f} s"]
    for x in decisions:
        lines.append(f"  {x['kind']:<14} {x['train_set']:<28} v{x['version']}: {x['action']}"
                     f" - {x['reason']}")
    return {**to_strict(summary), "_text": "\n".join(lines)}
