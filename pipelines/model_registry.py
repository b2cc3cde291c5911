"""The MLflow model registry: versions, aliases, and the artifacts behind model references.

A model reference (parsed by ``features/model_ref.py``: an artifact folder, ``models:/NAME@ALIAS``,
``models:/NAME/VERSION``, ``runs:/ID/PATH`` or ``pretrained:NAME``) is turned by
:func:`resolve_model` into a verified :class:`~features.artifact.Artifact` (registry versions
are downloaded once into the workspace's model cache).
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import tempfile
import time
from pathlib import Path

from gnss_outliers import __version__
from gnss_outliers.features.artifact import MANIFEST, Artifact, open_artifact
from gnss_outliers.features.model_ref import ModelRef, parse_model_ref
from gnss_outliers.features.errors import ArtifactError, MissingDataError
from gnss_outliers.features.lazy import lazy_module

from .context import PipelineContext
from .tracking import prepare_store, use_store

# MLflow is loaded by the first registry call (a folder or pretrained reference needs none)
mlflow = lazy_module("mlflow")
mlflow_exceptions = lazy_module("mlflow.exceptions")
mlflow_signature = lazy_module("mlflow.models.signature")
mlflow_tracking = lazy_module("mlflow.tracking")
mlflow_types = lazy_module("mlflow.types")


def mlflow_client(uri: str | None):
    """An MLflow client of the store ``uri`` (None: MLflow's current URI)."""
    uri = uri or mlflow.get_tracking_uri()
    prepare_store(uri)
    return mlflow_tracking.MlflowClient(tracking_uri=uri)


#: the file MLflow runs to load a registered model ("models from code": no pickle)
PYFUNC_CODE = Path(__file__).with_name("pyfunc_model.py")
#: the key of the artifact folder among a logged MLflow model's artifacts (MLflow stores the
#: folder under ``artifacts/<its own name>/``)
ARTIFACT_KEY = "artifact"


def log_pyfunc_model(artifact: Path, feature_names, example) -> str:
    """Log the artifact folder as an MLflow model of the active run (a ``pyfunc`` flavour
    around it, with a signature; ``example``: a few feature rows MLflow stores and checks the
    model predicts on); returns the logged model's URI."""
    col = mlflow_types.ColSpec
    inputs = mlflow_types.Schema([col("double", "time_gps_s"), col("string", "sv_id"),
                                  *(col("double", f) for f in feature_names)])
    outputs = mlflow_types.Schema([col("double", "p_nlos"), col("double", "pr_error_pred_m"),
                                   col("boolean", "is_nlos_pred")])
    info = mlflow.pyfunc.log_model(name="model", python_model=str(PYFUNC_CODE),
                                   artifacts={ARTIFACT_KEY: str(artifact)},
                                   signature=mlflow_signature.ModelSignature(inputs, outputs),
                                   input_example=example[["time_gps_s", "sv_id",
                                                          *feature_names]],
                                   pip_requirements=[f"gnss-outliers=={__version__}"])
    return info.model_uri


def register_model(name: str, model_uri: str, tags: dict | None = None) -> str:
    """Register a logged MLflow model as a new version of ``name``; returns the version."""
    mv = mlflow.register_model(model_uri, name,
                               tags={k: str(v) for k, v in (tags or {}).items()})
    return str(mv.version)


def register_artifact(name: str, artifact_uri: str, run_id: str, uri: str,
                      tags: dict | None = None) -> str:
    """Register a logged plain artifact folder ``artifact_uri`` (not an MLflow model) as a
    new version of ``name``; returns the version."""
    client = mlflow_client(uri)
    try:
        client.get_registered_model(name)
    except mlflow_exceptions.MlflowException:
        client.create_registered_model(name)
    mv = client.create_model_version(name, source=artifact_uri, run_id=run_id,
                                     tags={k: str(v) for k, v in (tags or {}).items()})
    return str(mv.version)


def set_alias(name: str, version: str | int, alias: str, uri: str | None = None) -> None:
    """Point ``models:/<name>@<alias>`` at ``version`` (e.g. alias ``champion``)."""
    mlflow_client(uri).set_registered_model_alias(name, alias, str(version))


def get_alias_version(name: str, alias: str, uri: str | None = None) -> str | None:
    """The version ``alias`` points at, or None when the alias is not set."""
    try:
        return str(mlflow_client(uri).get_model_version_by_alias(name, alias).version)
    except mlflow_exceptions.MlflowException:
        return None


def resolve_model_uri(model_ref: str | Path | ModelRef, uri: str | None = None,
                      cache_dir: str | Path | None = None) -> Artifact:
    """The verified artifact of a model reference (``features/model_ref.py``): a local or
    pretrained folder is opened where it lies; a registry version or run artifact is
    downloaded once per version into ``cache_dir`` (default: a folder under the system temp
    dir). The manifest is parsed once, here."""
    ref = parse_model_ref(model_ref)
    if not ref.needs_registry:
        if not ref.path.is_dir():
            raise MissingDataError(f"model artifact folder {ref.path} does not exist")
        return open_artifact(ref.path)
    if uri:
        use_store(uri)
    key = ref.text
    if ref.scheme == "registry":
        client = mlflow_client(uri)
        try:
            mv = (client.get_model_version_by_alias(ref.name, ref.alias) if ref.alias
                  else client.get_model_version(ref.name, ref.version))
        except (mlflow_exceptions.MlflowException, ValueError) as exc:
            raise MissingDataError(f"{ref}: not in the model registry at "
                                   f"{mlflow.get_tracking_uri()} ({exc})") from None
        source = mv.source
        # the source in the key: a recreated store reuses version numbers
        key = f"{mv.name}/{mv.version}-{hashlib.sha256(source.encode()).hexdigest()[:8]}"
    else:
        source = ref.text
    base = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "gnss_outliers_models"
    dst = base / key.replace(":/", "_").replace("/", "_").replace("@", "_")
    if (dst / MANIFEST).is_file():
        try:
            return open_artifact(dst)
        except ArtifactError:  # a damaged cache entry: download it again
            shutil.rmtree(dst, ignore_errors=True)
    tmp = dst.with_name(f".{dst.name}.tmp-{time.time_ns()}")
    tmp.mkdir(parents=True)
    try:
        got = artifact_folder(Path(mlflow.artifacts.download_artifacts(artifact_uri=source,
                                                                      dst_path=str(tmp))))
        art = open_artifact(got)
        if dst.exists():
            shutil.rmtree(dst, ignore_errors=True)
        got.replace(dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dataclasses.replace(art, path=dst)


def artifact_folder(path: Path) -> Path:
    """The artifact folder in a downloaded registry version: the folder itself, or the one
    inside a logged MLflow model (``artifacts/<folder>/manifest.json``)."""
    if (path / MANIFEST).is_file():
        return path
    inner = sorted((path / "artifacts").glob(f"*/{MANIFEST}"))
    return inner[0].parent if len(inner) == 1 else path


def resolve_model(ctx: PipelineContext, ref: str | Path | ModelRef) -> Artifact:
    """The verified artifact of a model reference in experiment ``ctx``."""
    return resolve_model_uri(ref, ctx.tracking_uri(), cache_dir=ctx.workspace / "model_cache")


def registered_models(uri: str | None) -> list[dict]:
    """Every registered model of the store ``uri``: name, latest version, aliases (alias ->
    version) and the latest version's tags; an empty store gives none."""
    client = mlflow_client(uri)
    out = []
    for rm in client.search_registered_models():
        versions = sorted((int(v.version) for v in rm.latest_versions or []), default=0)
        tags = {}
        if versions:
            tags = dict(client.get_model_version(rm.name, str(versions[-1])).tags or {})
        out.append({"name": rm.name, "latest_version": str(versions[-1]) if versions else None,
                    "aliases": {a: str(v) for a, v in (rm.aliases or {}).items()},
                    "tags": tags})
    return sorted(out, key=lambda r: r["name"])
