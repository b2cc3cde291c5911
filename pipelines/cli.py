"""The ``gnss-outliers`` command line.

Per-dataset stages take ``--dataset NAME`` (a catalog name); experiment commands take a
config file. Every stage writes Parquet tables, ``summary.json`` and ``manifest.json``
into its output folder and prints the summary. Exit codes: 0 ok, 2 bad input or config,
3 another run holds the lock, 130 / 143 stopped by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from gnss_outliers import __version__
from gnss_outliers.features.errors import InputFileError, MissingDataError, SchemaError

from . import interrupts
from .config import CONFIG_DIR, MODEL_KINDS, STRATEGIES, VARIANTS, ConfigError

EXIT_BAD_INPUT = 2
EXIT_LOCKED = 3


class LockedError(RuntimeError):
    """Another run holds the experiment's lock."""


def _dataset_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True, help="catalog name, e.g. urbannav_hk_tst")
    _common(p)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(CONFIG_DIR / "default.yaml"),
                   help="experiment config whose stage settings apply (default: %(default)s)")
    p.add_argument("--data-dir", default=None,
                   help="real data root (default: $GNSS_OUTLIERS_DATA)")
    p.add_argument("--out", default=None, help="output folder (default under artifacts/)")
    p.add_argument("--force", action="store_true", help="recompute even if inputs are unchanged")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gnss-outliers", description=__doc__.split("\n")[0])
    ap.add_argument("--version", action="version", version=f"gnss-outliers {__version__}")
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="command", required=True)

    for name, helptext in (("ingest", "read raw files: observations, ground truth, WLS"),
                           ("reference", "GTSAM reference solution and labels"),
                           ("features", "labelled per-satellite feature table")):
        _dataset_args(sub.add_parser(name, help=helptext))

    p = sub.add_parser("train", help="train one model on a dataset's feature table")
    _dataset_args(p)
    p.add_argument("--model", required=True, choices=MODEL_KINDS)

    p = sub.add_parser("localize", help="run one localizer variant on a dataset")
    _dataset_args(p)
    p.add_argument("--variant", required=True, choices=VARIANTS, metavar="VARIANT",
                   help="gaussian, <kernel>_<eff> (e.g. cauchy_95), gmm, mhgmm, mhgmm_mpma")
    p.add_argument("--model", default=None,
                   help="exported artifact folder or models:/NAME@ALIAS (closed loop)")
    p.add_argument("--strategy", default=None, choices=STRATEGIES)
    p.add_argument("--predictions", default=None, help="offline predictions Parquet instead")

    for name, helptext in (("evaluate", "cross-evaluation matrix and report"),
                           ("compare", "robust localizer comparison tables"),
                           ("run", "every stage of an experiment config"),
                           ("retrain", "scheduled retraining with champion/challenger")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("config", help="experiment YAML, e.g. configs/demo.yaml")
        p.add_argument("--data-dir", default=None)
        if name == "run":
            p.add_argument("--force", action="append", default=[], metavar="STAGE",
                           help="rerun this stage even if cached (repeatable)")
        elif name in ("evaluate", "compare"):
            p.add_argument("--force", action="store_true",
                           help="recompute even if inputs are unchanged")
    return ap


def _dispatch(args) -> dict:
    # Imported lazily: `gnss-outliers --help` must not pay for torch and gtsam.
    if args.command in ("ingest", "reference", "features"):
        from . import stages
        return stages.run_dataset_command(args)
    if args.command == "train":
        from . import training
        return training.run_train_command(args)
    if args.command == "localize":
        from . import localize
        return localize.run_localize_command(args)
    if args.command == "evaluate":
        from . import crosseval
        return crosseval.run_evaluate_command(args)
    if args.command == "compare":
        from . import localize
        return localize.run_compare_command(args)
    if args.command == "run":
        from . import experiment
        return experiment.run_experiment_command(args)
    if args.command == "retrain":
        from . import retrain
        return retrain.run_retrain_command(args)
    raise AssertionError(args.command)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        with interrupts.stop_on_signals():
            out = _dispatch(args)
    except interrupts.Interrupted as exc:
        print(f"gnss-outliers: {exc}", file=sys.stderr)
        return exc.exit_code
    except LockedError as exc:
        print(f"gnss-outliers: {exc}", file=sys.stderr)
        return EXIT_LOCKED
    except (ConfigError, InputFileError, MissingDataError, SchemaError) as exc:
        print(f"gnss-outliers: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if out is not None:
        text = out.pop("_text", None) if isinstance(out, dict) else None
        print(text if text else json.dumps(out, indent=2, sort_keys=True, default=str))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
