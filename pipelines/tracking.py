"""MLflow, offline by default: a SQLite store in the workspace (the registry works).

The tracking URI comes from the config, else ``MLFLOW_TRACKING_URI``, else
``sqlite:///<workspace>/mlflow.db``; run artifacts go to ``<workspace>/mlartifacts``.
Never MLflow's silent default (``./mlflow.db`` wherever the command happens to run).

A SQLite store that does not exist yet starts as a copy of an empty, migrated MLflow database
kept once per MLflow version in the user's cache (:func:`prepare_store`): creating and
migrating one takes about 2 s, a copy a few milliseconds.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
from contextlib import closing, contextmanager
from pathlib import Path

from gnss_outliers.features.lazy import lazy_module

from .user_cache import user_cache_dir

# used only where a new workspace's store is made (the template database)
sqlite3 = lazy_module("sqlite3")

log = logging.getLogger("gnss_outliers")
# MLflow's download progress bars are noise in logs and on a terminal alike
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

mlflow = lazy_module("mlflow")  # loaded by the first tracked run
sqlalchemy_store = lazy_module("mlflow.store.tracking.sqlalchemy_store")

#: the stores this process pointed MLflow at: ``mlflow.set_tracking_uri`` also writes
#: ``$MLFLOW_TRACKING_URI``, which must not then pass for the user's choice (a second
#: workspace in the same process would log into the first one's store)
_STORES_SET_HERE: set[str] = set()


SQLITE_PREFIX = "sqlite:///"


def empty_store_template() -> Path:
    """An empty SQLite store migrated to this MLflow version's schema, made once (atomically:
    parallel first calls each write their own and the last rename wins)."""
    cache = user_cache_dir()
    path = cache / f"mlflow-{mlflow.__version__}-empty.db"
    if path.is_file():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f".{path.name}.tmp-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    store = sqlalchemy_store.SqlAlchemyStore(f"{SQLITE_PREFIX}{tmp}", (cache / "0").as_uri())
    store.engine.dispose()
    os.replace(tmp, path)
    return path


def prepare_store(uri: str) -> None:
    """A SQLite store at ``uri`` that does not exist yet is made from the empty template, its
    default experiment's artifacts under ``mlartifacts/0`` beside the database. Never written
    over a store another process made meanwhile; where the cache cannot be written, MLflow
    creates the store itself."""
    if not uri.startswith(SQLITE_PREFIX) or "?" in uri:
        return
    db = Path(uri[len(SQLITE_PREFIX):])
    if db.exists() or not db.parent.is_dir():
        return
    try:
        template = empty_store_template()
    except OSError as exc:
        log.debug("no MLflow store template (%s): MLflow creates %s itself", exc, db)
        return
    tmp = db.with_name(f".{db.name}.tmp-{os.getpid()}")
    shutil.copyfile(template, tmp)
    try:
        default_artifacts = (db.parent / "mlartifacts" / "0").resolve().as_uri()
        with closing(sqlite3.connect(tmp)) as con, con:
            con.execute("UPDATE experiments SET artifact_location = ? WHERE experiment_id = 0",
                        (default_artifacts,))
        os.link(tmp, db)  # fails where another process made the store first
    except FileExistsError:
        pass
    finally:
        tmp.unlink(missing_ok=True)


def use_store(uri: str) -> None:
    """Point MLflow at ``uri`` (and remember that it was this package that did)."""
    prepare_store(uri)
    mlflow.set_tracking_uri(uri)
    _STORES_SET_HERE.add(uri)


def tracking_uri(configured: str | None, workspace: str | Path) -> str:
    """The config's URI, else ``$MLFLOW_TRACKING_URI`` as the user set it, else
    ``sqlite:///<workspace>/mlflow.db``."""
    if configured:
        return configured
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env and env not in _STORES_SET_HERE:
        return env
    db = Path(workspace).resolve() / "mlflow.db"
    db.parent.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{db}"


def git_revision(repo: Path | None = None) -> str:
    repo = repo or Path(__file__).resolve().parents[1]
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                             text=True, timeout=5)
        rev = out.stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True,
                               text=True, timeout=5).stdout.strip()
        return (rev + ("-dirty" if dirty else "")) if rev else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def ensure_experiment(name: str, uri: str, workspace: str | Path) -> str:
    """The experiment's id, creating it with artifacts under ``workspace/mlartifacts``."""
    use_store(uri)
    exp = mlflow.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    loc = None
    if uri.startswith("sqlite:"):
        loc = (Path(workspace).resolve() / "mlartifacts").as_uri()
    return mlflow.create_experiment(name, artifact_location=loc)


@contextmanager
def tracked_run(experiment: str, uri: str, workspace: str | Path, run_name: str,
                tags: dict | None = None):
    """An MLflow run with the git revision tagged; yields the ``mlflow`` module."""
    exp_id = ensure_experiment(experiment, uri, workspace)
    with mlflow.start_run(experiment_id=exp_id, run_name=run_name,
                          tags={"git_revision": git_revision(), **(tags or {})}):
        yield mlflow


#: MLflow refuses longer metric names
MAX_METRIC_NAME = 250


def metric_name(key: str) -> str:
    """``key`` as an MLflow metric name: ``+`` and ``@`` spelled out, every character other
    than letters, digits, ``_ - .`` and spaces replaced by ``_``; a name over
    ``MAX_METRIC_NAME`` characters is cut and ends in a hash of the whole (stable, distinct)."""
    key = key.replace("+", "_plus_").replace("@", "_at_")
    key = "".join(ch if ch.isalnum() or ch in "_-. " else "_" for ch in key)
    if len(key) > MAX_METRIC_NAME:
        digest = hashlib.sha256(key.encode()).hexdigest()[:8]
        key = f"{key[:MAX_METRIC_NAME - 9]}_{digest}"
    return key


def flatten_metrics(d: dict, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a nested summary as ``a.b.c`` -> float (NaN, booleans and strings
    dropped), each name made a valid MLflow metric name (``metric_name``)."""
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_metrics(v, name + "."))
        elif isinstance(v, bool):
            continue
        elif isinstance(v, (int, float)) and v == v:
            out[metric_name(name)] = float(v)
    return out
