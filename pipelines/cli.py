"""The ``gnss-outliers`` command line: a thin layer over the Python API that only formats.

Per-dataset commands take ``--dataset NAME`` (a catalog name); experiment commands take a
config (a YAML path, or a built-in name such as ``demo``). Every stage writes Parquet tables,
``summary.json`` and ``manifest.json`` into its folder under the workspace and prints its
summary. Exit codes: 0 ok, 2 bad input, config or option, 3 another run holds the lock,
130 / 143 stopped by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import atexit
import logging
import os
import sys

from gnss_outliers import __version__
from gnss_outliers.estimation import registry as noise_registry
from gnss_outliers.features.errors import (ArtifactError, InputFileError, MissingDataError,
                                           SchemaError)
from gnss_outliers.models.registry import DEFAULT_MODEL, MODELS

from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.strict_json import dumps_strict

from . import interrupts
from .errors import ConfigError, LockedError

# a command loads only the modules it runs (``ingest`` never loads MLflow, GTSAM or torch)
api = lazy_module("gnss_outliers.api")
context = lazy_module("gnss_outliers.pipelines.context")
crosseval = lazy_module("gnss_outliers.pipelines.crosseval")
experiment = lazy_module("gnss_outliers.pipelines.experiment")
localize = lazy_module("gnss_outliers.pipelines.localize")
prediction = lazy_module("gnss_outliers.pipelines.prediction")
retrain = lazy_module("gnss_outliers.pipelines.retrain")
runner = lazy_module("gnss_outliers.pipelines.runner")
stages = lazy_module("gnss_outliers.pipelines.stages")
training = lazy_module("gnss_outliers.pipelines.training")

EXIT_BAD_INPUT = 2
EXIT_LOCKED = 3


DATA_DIR_HELP = ("real data root; files of the catalog are looked up under it (default: "
                 "$GNSS_OUTLIERS_DATA, else the shared data folder beside a source checkout, "
                 "else ./data)")


MODEL_REF_HELP = ("artifact folder, models:/NAME@ALIAS, models:/NAME/VERSION or "
                  "pretrained:NAME (shipped with the package)")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    pass


def _common(p: argparse.ArgumentParser) -> None:
    """Options every command takes."""
    p.add_argument("--data-dir", default=None, metavar="DIR", help=DATA_DIR_HELP)
    p.add_argument("--catalog", action="append", default=[], metavar="FILE",
                   help="a dataset catalog (YAML) merged over the built-in one; repeatable "
                        "(also $GNSS_OUTLIERS_CATALOG, a path list)")
    p.add_argument("--workspace", default=None, metavar="DIR",
                   help="root of every output and of the MLflow store (default: "
                        "$GNSS_OUTLIERS_WORKSPACE, else the config's 'workspace', else "
                        "./artifacts)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def _stage_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--config", default="default", metavar="CONFIG",
                   help="experiment config whose stage settings apply: a YAML file or a "
                        "built-in name (default: %(default)s)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"folder for this command's {what} (default: in the workspace); "
                        "upstream stages stay in the workspace")
    p.add_argument("--force", action="store_true", help="recompute even if inputs are unchanged")


def _sub(sub, name: str, helptext: str, example: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=helptext, description=helptext, formatter_class=_Formatter,
                       epilog=f"example:\n  {example}")
    _common(p)
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="gnss-outliers", formatter_class=_Formatter,
        description="Learned GNSS outlier prediction and robust factor-graph localization.",
        epilog="examples:\n  gnss-outliers datasets\n"
               "  gnss-outliers features --dataset synthetic_dense\n"
               "  gnss-outliers run demo\n"
               "run 'gnss-outliers COMMAND --help' for a command's options")
    ap.add_argument("--version", action="version", version=f"gnss-outliers {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _sub(sub, "datasets", "list the catalog's datasets and whether their files are present",
             "gnss-outliers datasets --catalog my.yaml --data-dir /data/gnss")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")

    p = _sub(sub, "models", "list the pretrained and registered models any --model can name",
             "gnss-outliers models --show pretrained:default")
    p.add_argument("--show", default=None, metavar="REF",
                   help="print one model's card (a pretrained name, pretrained:NAME, "
                        "models:/NAME@ALIAS or an artifact folder)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")

    for name, helptext, what in (
            ("ingest", "read raw files: observations, ground truth, odometry, WLS", "tables"),
            ("reference", "GTSAM reference solution, pseudorange errors and NLOS labels",
             "tables"),
            ("features", "labelled per-satellite feature table", "table")):
        p = _sub(sub, name, helptext, f"gnss-outliers {name} --dataset urbannav_hk_tst")
        p.add_argument("--dataset", required=True, metavar="NAME", help="catalog name")
        _stage_options(p, what)

    p = _sub(sub, "train", "train one model on one or more datasets' feature tables (pooled)",
             "gnss-outliers train --dataset urbannav_hk_tst,smartloc_berlin --model xgboost")
    p.add_argument("--dataset", required=True, metavar="A[,B...]",
                   help="catalog name(s); several (comma- or '+'-separated) are pooled, each "
                        "split by its own time blocks")
    p.add_argument("--model", default=DEFAULT_MODEL, choices=tuple(MODELS), metavar="KIND",
                   help="one of: " + ", ".join(MODELS) + " (default: %(default)s)")
    _stage_options(p, "stage folder and model artifact")

    p = _sub(sub, "predict", "score an exported model on a dataset",
             "gnss-outliers predict --dataset smartloc_berlin --model "
             "models:/demo-xgboost-synthetic_dense@champion --out preds/")
    p.add_argument("--dataset", required=True, metavar="NAME", help="catalog name")
    p.add_argument("--model", required=True, metavar="REF",
                   help=MODEL_REF_HELP)
    _stage_options(p, "predictions.parquet and summary.json")

    p = _sub(sub, "localize", "run one localizer variant on a dataset (closed loop with a model)",
             "gnss-outliers localize --dataset synthetic_dense --variant cauchy_95 "
             "--model models:/demo-xgboost-synthetic_dense@champion --strategy exclude")
    p.add_argument("--dataset", required=True, metavar="NAME", help="catalog name")
    p.add_argument("--variant", default=noise_registry.DEFAULT_VARIANT, metavar="VARIANT",
                   choices=noise_registry.VARIANT_NAMES,
                   help="noise model: gaussian, <kernel>_<eff> (e.g. cauchy_95, lcauchy_50), "
                        f"a mixture ({', '.join(noise_registry.MIXTURE_VARIANTS)}); "
                        "default: %(default)s")
    p.add_argument("--model", default=None, metavar="REF",
                   help=MODEL_REF_HELP + " (closed loop)")
    p.add_argument("--strategy", default=None, choices=noise_registry.STRATEGY_NAMES,
                   help="how predictions enter (default with --model: exclude)")
    p.add_argument("--predictions", default=None, metavar="FILE",
                   help="a predictions Parquet file instead of --model")
    p.add_argument("--batch", action="store_true",
                   help="solve the whole drive at once instead of online")
    _stage_options(p, "trajectory and summary")

    p = _sub(sub, "leaderboard", "score every model and rule on every labelled dataset it "
             "never trained on (by drive), and every localizer variant and the closed loop on "
             "every drive with ground truth, beside the peers",
             "gnss-outliers leaderboard --out board/")
    p.add_argument("--models", default=None, metavar="REF[,REF...]",
                   help="models to score (pretrained:NAME, an artifact folder, "
                        "models:/NAME@ALIAS); default: every pretrained and registered model")
    p.add_argument("--datasets", default=None, metavar="A[,B...]",
                   help="catalog datasets to score on; default: every catalog dataset whose "
                        "files are present (the labelled ones on the predictor board, those "
                        "with ground truth on the localizer board)")
    p.add_argument("--variants", default=None, metavar="V[,V...]",
                   help="noise variants of the localizer board (default: every registered "
                        "one)")
    p.add_argument("--boards", default="predictor,localizer", metavar="B[,B]",
                   help="which boards to measure: predictor, localizer (default: both)")
    p.add_argument("--peers", default=None, metavar="DIR",
                   help="the peers kit (the folder holding librsf/run; default: "
                        "$GNSS_OUTLIERS_PEERS, else libRSF is skipped)")
    p.add_argument("--rnx2rtkp", default=None, metavar="EXE",
                   help="RTKLIB's rnx2rtkp (default: $GNSS_OUTLIERS_RNX2RTKP, else the PATH)")
    p.add_argument("--config", default="default", metavar="CONFIG",
                   help="experiment config whose stage settings apply (default: %(default)s)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for leaderboard.json, leaderboard.md and leaderboard.html")
    p.add_argument("--no-mlflow", action="store_true", help="do not log an MLflow run")

    for name, helptext, example in (
            ("evaluate", "cross-evaluation matrix and report", "gnss-outliers evaluate crosseval"),
            ("compare", "robust localizer comparison tables", "gnss-outliers compare robust"),
            ("run", "every stage of an experiment config", "gnss-outliers run demo"),
            ("retrain", "scheduled retraining with champion/challenger promotion",
             "gnss-outliers retrain paper")):
        p = _sub(sub, name, helptext, example)
        p.add_argument("config", metavar="CONFIG",
                       help="experiment YAML file, or a built-in name (demo, robust, paper, ...)")
        if name == "run":
            p.add_argument("--force", action="append", default=[], metavar="STAGE",
                           help="rerun this stage even if cached (repeatable; 'all')")
        elif name in ("evaluate", "compare"):
            p.add_argument("--out", default=None, metavar="DIR",
                           help="folder for the tables and report (default: in the workspace)")
            p.add_argument("--force", action="store_true",
                           help="recompute even if inputs are unchanged")
    return ap


# --------------------------------------------------------------------------- commands

def _context(args, config=None):
    return context.make_context(config if config is not None else args.config,
                                catalogs=args.catalog, data_dir=args.data_dir,
                                workspace=args.workspace)


def _cmd_datasets(args):
    df = api.list_datasets(args.catalog, args.data_dir)
    if args.json:
        return df.to_dict(orient="records")
    lines = [f"{'name':<30} {'reader':<13} {'receiver':<11} {'files':>5}  {'catalog':<12} "
             "description"]
    for r in df.itertuples():
        state = "ready" if r.ready else f"{r.files_present}/{r.files}"
        lines.append(f"{r.name:<30} {r.reader:<13} {r.receiver:<11} {state:>5}  "
                     f"{r.catalog:<12} {r.description}")
    return "\n".join(lines)


def _cmd_models(args):
    if args.show:
        ref = args.show if ":" in args.show or "/" in args.show else f"pretrained:{args.show}"
        card = api.model_card(ref, workspace=args.workspace)
        return card if args.json else card_text(card)
    df = api.list_models(workspace=args.workspace)
    if args.json:
        return df.to_dict(orient="records")
    if df.empty:
        return "no pretrained or registered models"
    lines = [f"{'reference':<44} {'kind':<9} {'features':<10} {'OOD F1':>6}  trained on"]
    for r in df.itertuples():
        f1 = f"{r.ood_nlos_f1:.3f}" if r.ood_nlos_f1 is not None and r.ood_nlos_f1 == \
            r.ood_nlos_f1 else ""
        mark = " (default)" if r.default else ""
        lines.append(f"{r.reference + mark:<44} {r.model_kind:<9} {r.feature_set or '':<10} "
                     f"{f1:>6}  {r.trained_on}")
    return "\n".join(lines)


def card_text(card: dict) -> str:
    """A model card as text: what it is, what it learnt from, how it scored, what fails."""
    if "honest_protocol" not in card:
        return dumps_strict(card)
    lines = [f"{card['name']}: {card['model_kind']} on the '{card['feature_set']}' features "
             f"({card['feature_set_description']}); calibration {card['calibration']}, "
             f"decision threshold {card['decision_threshold']:.3f}",
             f"needs: {'; '.join(card['observables'])}",
             f"trained on {card['n_train_rows']} rows of:"]
    lines += [f"  {t['dataset']} ({t['receiver']}, {t['place']}, {t['city']}; drive "
              f"{t['drive']}; licence: {t['licence']})" for t in card["training"]]
    lines.append("out of distribution (folds that never train on the test drive; NLOS F1):")
    for axis, d in card["honest_protocol"].items():
        if axis == "distinct_folds" or not isinstance(d, dict) or "folds" not in d:
            continue
        lines.append(f"  {axis}: mean {d['mean_nlos_f1']:.3f} +- {d['sd_over_folds']:.3f} over "
                     f"{len(d['folds'])} folds (C/N0 rule tuned on each target's own labels: "
                     f"{d['mean_oracle_rule_nlos_f1']:.3f})")
        for h, f in d["folds"].items():
            sd = f.get("nlos_f1_seed_sd")
            lines.append(f"    {h}: {f['nlos_f1']:.3f}" + (f" (sd {sd:.3f} over {f['seeds']} "
                                                            f"seeds)" if sd else ""))
    lines.append("known failure modes:")
    lines += [f"  - {m}" for m in card["known_failure_modes"]]
    return "\n".join(lines)


def _cmd_stage(args):
    res = stages.run_dataset_stage(_context(args), args.command, args.dataset, args.out,
                                   args.force)
    return {**res.summary, "out_dir": str(res.out_dir), "cached": res.skipped}


def _cmd_train(args):
    ctx = _context(args)
    s = training.train_model(ctx, training.train_set(args.dataset), args.model,
                             args.out, force=args.force)
    keep = ("dataset", "datasets", "model_kind", "feature_set", "test", "baselines", "train_s",
            "class_balance", "decision_threshold", "mlflow", "out_dir", "artifact", "cached",
            "model_id")
    return {k: s[k] for k in keep if k in s}


def _cmd_predict(args):
    res = prediction.predict(_context(args), args.dataset, args.model, args.out, args.force)
    return {**res.summary, "out_dir": str(res.out_dir), "cached": res.skipped}


def _cmd_localize(args):
    ds = api.load_dataset(args.dataset, args.catalog, args.data_dir, config=args.config,
                          workspace=args.workspace)
    res = api.localize(ds, args.variant, args.model, args.strategy,
                       predictions=args.predictions, online=not args.batch, out=args.out,
                       force=args.force)
    return {**res.summary, "out_dir": str(res.out_dir), "cached": res.cached}


def _cmd_evaluate(args):
    s = crosseval.evaluate(_context(args), out_dir=args.out, force=args.force)
    keep = ("experiment", "jobs", "backend", "n_jobs", "jobs_wall_s", "matrix_rows", "out_dir",
            "cached")
    return dumps_strict({k: s[k] for k in keep if k in s}) + f"\nreport: {s['out_dir']}/report.md"


def _cmd_compare(args):
    s = localize.compare(_context(args), out_dir=args.out,
                         force=("localize",) if args.force else ())
    return s["_text"]


def _cmd_run(args):
    return experiment.run_experiment(_context(args), tuple(args.force or ()))["_text"]


def _cmd_retrain(args):
    ctx = _context(args)
    lock = retrain.acquire_lock(ctx)
    try:
        return retrain.retrain(ctx)["_text"]
    finally:
        lock.release()


def _names(value: str | None, what: str) -> list[str] | None:
    """A comma-separated option as a list (None when not given); ConfigError when empty."""
    if value is None:
        return None
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise ConfigError(f"{what}: no name given")
    return names


def _cmd_leaderboard(args):
    boards = _names(args.boards, "--boards")
    bad = [b for b in boards if b not in ("predictor", "localizer")]
    if bad:
        raise ConfigError(f"--boards: unknown board(s) {bad}; known: predictor, localizer")
    s = api.leaderboard(_names(args.models, "--models"), _names(args.datasets, "--datasets"),
                        catalog=args.catalog, data_dir=args.data_dir, workspace=args.workspace,
                        config=args.config, out=args.out,
                        variants=_names(args.variants, "--variants"), peers=args.peers,
                        rnx2rtkp=args.rnx2rtkp, boards=tuple(boards),
                        track=not args.no_mlflow)
    return dumps_strict({k: s[k] for k in ("out_dir", "files", "wall_s", "models", "datasets",
                                           "mlflow_run_id") if k in s})


def _check_folders(args) -> None:
    """--out and --workspace are folders this process can write, before any work."""
    for opt in ("out", "workspace"):
        value = getattr(args, opt, None)
        if value:
            runner.writable_dir(value, f"--{opt}")


COMMANDS = {"datasets": _cmd_datasets, "models": _cmd_models, "ingest": _cmd_stage, "reference": _cmd_stage,
            "features": _cmd_stage, "train": _cmd_train, "predict": _cmd_predict,
            "localize": _cmd_localize, "evaluate": _cmd_evaluate, "compare": _cmd_compare,
            "run": _cmd_run, "retrain": _cmd_retrain, "leaderboard": _cmd_leaderboard}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        with interrupts.stop_on_signals():
            _check_folders(args)
            out = COMMANDS[args.command](args)
    except interrupts.Interrupted as exc:
        print(f"gnss-outliers: {exc}", file=sys.stderr)
        return exc.exit_code
    except LockedError as exc:
        print(f"gnss-outliers: {exc}", file=sys.stderr)
        return EXIT_LOCKED
    except (ConfigError, InputFileError, MissingDataError, SchemaError, ArtifactError) as exc:
        print(f"gnss-outliers: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a file system fault: name the file, no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"gnss-outliers: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if out is not None:
        print(out if isinstance(out, str) else dumps_strict(out))
    return 0


def run() -> None:
    """The console script ``gnss-outliers``: :func:`main`, then the process ends without the
    interpreter's teardown of its modules, which takes 60-90 ms once numpy and pyarrow are
    loaded (a sixth of a whole RINEX ``ingest``; ``docs/benchmarks.md``, "Start-up").

    Everything a caller can see still happens: the exit runs as the last exit handler (it is
    registered first, and they run last-registered first), so the non-daemon threads have
    been joined and every handler a command registered (MLflow's, multiprocessing's, Dask's)
    has run; the logging handlers, stdout and stderr are flushed before it. An exception out
    of :func:`main` takes the interpreter's normal exit, traceback included. ``main`` itself,
    which tests and notebooks call, exits nothing."""
    code: list[int] = []
    atexit.register(_exit_now, code)
    code.append(main())
    sys.exit(code[0])


def _exit_now(code: list[int]) -> None:
    """Exit handler of :func:`run`: flush, then end the process with ``main``'s code."""
    if not code:
        return
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe or stream: nothing more to write
            pass
    os._exit(code[0])


if __name__ == "__main__":  # pragma: no cover
    run()
