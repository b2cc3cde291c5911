"""``gnss-outliers retrain CONFIG``: scheduled, unattended retraining with champion/challenger.

Meant for cron or a systemd timer (``docs/scheduling.md``):

1. takes the experiment's lock (``<artifacts>/<experiment>/retrain.lock``, a ``filelock``
   file lock, waiting at most ``lock_timeout_s``); if another run holds it the command exits
   with code 3 and says which lock file it is;
2. runs ingest -> reference -> features -> train through the runner, so only the stages
   whose inputs changed are recomputed (a new raw file, a changed setting);
3. every model that was actually retrained is a new registry version: it gets the alias
   ``challenger``; its out-of-distribution score (``promotion.metric``, e.g.
   ``nlos_f1_ood``: NLOS F1 on every dataset outside its train set) and the current
   champion's score on the same data decide: the challenger becomes ``promotion.alias``
   (``champion``) only if it is not worse by the promotion rule (below);
4. logs every decision (promoted, refused, first champion, unchanged) to MLflow as a run with
   tags and params; the closed loop runs afterwards when ``stages.localize.datasets`` is set.

Promotion rule: with s_c the challenger's and s_o the champion's score, promote when
``s_c - s_o >= min_improvement`` (higher_is_better) or ``s_o - s_c >= min_improvement``
(lower is better); with min_improvement = 0 a tie promotes. No champion yet: promote.
A metric ending in ``_ood`` scores on the datasets outside the train set (all their rows);
``_test`` scores on the train set's own held-out test block; the stem (``nlos_f1``,
``accuracy``, ``error_mae_m``, ...) is a key of ``models.metrics.evaluate``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gnss_outliers.features.errors import MissingDataError
from gnss_outliers.features.tables import atomic_write_json

from .config import ConfigError, ExperimentConfig, Promotion, load_experiment, resolve_data_dir
from .executor import run_units

log = logging.getLogger("gnss_outliers")

CHALLENGER_ALIAS = "challenger"
LOCK_NAME = "retrain.lock"


def lock_path(cfg: ExperimentConfig) -> Path:
    return Path(cfg.artifacts_dir) / cfg.experiment / LOCK_NAME


def acquire_lock(cfg: ExperimentConfig):
    """The experiment's FileLock, acquired; raises ``cli.LockedError`` if another run holds it
    for longer than ``lock_timeout_s``."""
    from filelock import FileLock, Timeout

    from .cli import LockedError
    path = lock_path(cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path), timeout=cfg.lock_timeout_s)
    try:
        lock.acquire()
    except Timeout:
        raise LockedError(f"another retrain of experiment '{cfg.experiment}' is running "
                          f"(lock {path} held; waited {cfg.lock_timeout_s:g} s); "
                          f"nothing done") from None
    return lock


# --------------------------------------------------------------------------- the decision

@dataclass(frozen=True)
class Decision:
    """What happened to one challenger."""

    action: str                 # 'promoted', 'refused', 'first_champion', 'unchanged'
    challenger_score: float
    champion_score: float | None
    reason: str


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


def _metric_stem(metric: str) -> tuple[str, str]:
    for suffix in ("_ood", "_test"):
        if metric.endswith(suffix):
            return metric[: -len(suffix)], suffix[1:]
    return metric, "ood"


def score_artifact(artifact: Path, metric: str, train_set: str,
                   tables: dict[str, pd.DataFrame], split) -> float:
    """``metric`` of an exported model on the evaluation data of ``train_set``: for ``_ood``
    every dataset of ``tables`` outside the train set (pooled), for ``_test`` the held-out
    block of its own datasets. NaN when there is no such data."""
    from gnss_outliers.models.base import load_model, time_block_split
    from gnss_outliers.models.metrics import evaluate
    stem, where = _metric_stem(metric)
    inside = set(train_set.split("+"))
    if where == "ood":
        parts = [df for n, df in tables.items() if n not in inside]
    else:
        parts = [time_block_split(df, tuple(split))[-1] for n, df in tables.items()
                 if n in inside]
    parts = [p for p in parts if len(p)]
    if not parts:
        return float("nan")
    df = pd.concat(parts, ignore_index=True).sort_values(["dataset", "time_gps_s", "sv_id"],
                                                          kind="stable", ignore_index=True)
    model = load_model(artifact)
    p, e = model.predict(df)
    m = evaluate(df["is_nlos"].to_numpy(bool), p, df["pr_error_m"].to_numpy(np.float64), e,
                 threshold=model.threshold_)
    if stem not in m:
        raise ConfigError(f"promotion.metric '{metric}': '{stem}' is not a metric; known: "
                          f"{sorted(m)}")
    return float(m[stem])


@dataclass(frozen=True)
class Candidate:
    """A freshly registered version waiting for its promotion decision."""

    name: str
    version: str
    artifact: str
    train_set: str


def _score_unit(artifact: str, metric: str, train_set: str, split: tuple,
                tables: dict[str, pd.DataFrame]) -> float:
    """One score, in whichever worker the executor chose (the tables are shipped once)."""
    return score_artifact(Path(artifact), metric, train_set, tables, split)


def promote_all(cfg: ExperimentConfig, candidates: list[Candidate],
                tables: dict[str, pd.DataFrame], uri: str) -> list[Decision]:
    """Alias each candidate as challenger, score it and the champion it faces on the same
    data, and move the champion alias when the rule says so; in order, so a candidate faces
    the champion that the ones before it (under the same name) left.

    Every score that any decision may need (each challenger, and each possible champion:
    the one before this round or an earlier challenger of the same name, on the candidate's
    evaluation data) is computed first, in one fan-out through the executor."""
    from . import training
    rule = cfg.promotion
    champions: dict[str, tuple[str | None, str | None]] = {}
    for c in candidates:
        if c.name not in champions:
            v = training.get_alias_version(c.name, rule.alias, uri)
            d = (str(training.resolve_model_uri(f"models:/{c.name}@{rule.alias}", uri,
                                                cache_dir=Path(cfg.artifacts_dir)
                                                / "model_cache")) if v else None)
            champions[c.name] = (v, d)
    needed: list[tuple[str, str]] = []
    for k, c in enumerate(candidates):
        needed.append((c.artifact, c.train_set))
        if champions[c.name][1] is not None:
            needed.append((champions[c.name][1], c.train_set))
        needed += [(e.artifact, c.train_set) for e in candidates[:k] if e.name == c.name]
    needed = list(dict.fromkeys(needed))
    split = tuple(cfg.stages.train.split)
    scores = dict(zip(needed, run_units(
        _score_unit, [(a, rule.metric, t, split) for a, t in needed], cfg.parallel,
        shared=tables, desc="retrain scoring", noun="scores", kept=False)))
    decisions = []
    for c in candidates:
        training.set_alias(c.name, c.version, CHALLENGER_ALIAS, uri)
        champ_version, champ_dir = champions[c.name]
        s_old = (scores[(champ_dir, c.train_set)]
                 if champ_version is not None and champ_version != str(c.version) else None)
        d = decide(scores[(c.artifact, c.train_set)], s_old, rule)
        if d.action in ("promoted", "first_champion"):
            training.set_alias(c.name, c.version, rule.alias, uri)
            champions[c.name] = (str(c.version), c.artifact)
        decisions.append(d)
    return decisions


def promote_if_better(cfg: ExperimentConfig, name: str, version: str, artifact: Path,
                      train_set: str, tables: dict[str, pd.DataFrame], uri: str) -> Decision:
    """:func:`promote_all` for one new ``version`` of ``name``."""
    return promote_all(cfg, [Candidate(name, str(version), str(artifact), train_set)],
                       tables, uri)[0]


def _log_decision(cfg: ExperimentConfig, uri: str, name: str, version: str | None,
                  champion_before: str | None, champion_after: str | None, train_set: str,
                  kind: str, d: Decision) -> str:
    from .tracking import tracked_run
    with tracked_run(cfg.tracking.experiment or cfg.experiment, uri, cfg.artifacts_dir,
                     f"retrain-{kind}-{train_set}",
                     tags={"stage": "retrain", "decision": d.action, "registered_model": name,
                           "challenger_version": str(version),
                           "champion_version_before": str(champion_before),
                           "champion_version_after": str(champion_after)}) as mlflow:
        mlflow.log_params({"promotion.metric": cfg.promotion.metric,
                           "promotion.higher_is_better": cfg.promotion.higher_is_better,
                           "promotion.min_improvement": cfg.promotion.min_improvement,
                           "promotion.alias": cfg.promotion.alias, "train_set": train_set,
                           "model_kind": kind, "reason": d.reason[:500]})
        m = {}
        if d.challenger_score is not None and math.isfinite(d.challenger_score):
            m["challenger_score"] = d.challenger_score
        if d.champion_score is not None and math.isfinite(d.champion_score):
            m["champion_score"] = d.champion_score
        if m:
            mlflow.log_metrics(m)
        return mlflow.active_run().info.run_id


# --------------------------------------------------------------------------- the command

def retrain(config_path: str | Path, data_dir: Path | None = None) -> dict:
    """One unattended retraining round (module docstring); the caller holds the lock."""
    from . import experiment, training
    from .tracking import tracking_uri
    cfg = load_experiment(config_path)
    data_dir = data_dir or resolve_data_dir()
    uri = tracking_uri(cfg.tracking.uri, cfg.artifacts_dir)
    t0 = time.perf_counter()
    experiment.prepare_datasets(cfg, data_dir)
    trained = experiment.train_all(cfg, data_dir)
    tables, _ = training.load_feature_tables(cfg, list(cfg.datasets), data_dir)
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
                        training.get_alias_version(name, cfg.promotion.alias, uri)))
    fresh = iter(promote_all(cfg, [Candidate(name, version, str(t["artifact"]), t["train_set"])
                                   for t, name, version, _ in entries if not t["cached"]],
                             tables, uri))
    decisions = []
    for t, name, version, before in entries:
        if t["cached"]:
            d = Decision("unchanged", float("nan"), None,
                         f"inputs unchanged; version {version} stays as it is")
        else:
            d = next(fresh)
        after = training.get_alias_version(name, cfg.promotion.alias, uri)
        run_id = _log_decision(cfg, uri, name, version, before, after, t["train_set"],
                               t["kind"], d)
        log.info("retrain %s on %s: %s (%s)", t["kind"], t["train_set"], d.action, d.reason)
        decisions.append({"model": name, "kind": t["kind"], "train_set": t["train_set"],
                          "version": version, "champion_before": before,
                          "champion_after": after, "action": d.action, "reason": d.reason,
                          "challenger_score": d.challenger_score,
                          "champion_score": d.champion_score, "mlflow_run_id": run_id})
    loop = None
    if cfg.stages.localize.datasets:
        from . import closed_loop
        loop = closed_loop.closed_loop(cfg, data_dir, trained)
    summary = {"experiment": cfg.experiment, "decisions": decisions,
               "closed_loop": loop["out_dir"] if loop else None,
               "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_json(Path(cfg.artifacts_dir) / cfg.experiment / "retrain_summary.json",
                      _json_safe(summary))
    lines = [f"retrain {cfg.experiment}: {len(decisions)} model(s), "
             f"{summary['wall_s']:.1f} s"]
    for x in decisions:
        lines.append(f"  {x['kind']:<14} {x['train_set']:<28} v{x['version']}: {x['action']}"
                     f" - {x['reason']}")
    return {**_json_safe(summary), "_text": "\n".join(lines)}


def _json_safe(obj):
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run_retrain_command(args) -> dict:
    cfg = load_experiment(args.config)
    lock = acquire_lock(cfg)
    try:
        return retrain(args.config, resolve_data_dir(args.data_dir))
    finally:
        lock.release()
