"""Model references: the one parser for every ``--model`` and every ``model=`` of the API.

A reference is one of

- a path: an artifact folder (``features/artifact.py``);
- ``models:/NAME/VERSION`` or ``models:/NAME@ALIAS``: a version of the MLflow model registry
  (resolved, and downloaded once into the workspace's model cache, by
  ``pipelines/model_registry.py``);
- ``runs:/RUN_ID/PATH``: an artifact folder logged by an MLflow run;
- ``pretrained:NAME``: an artifact folder shipped inside the package
  (``gnss_outliers/pretrained/NAME/``), resolved here with no network and no registry.

:func:`parse_model_ref` turns any of them into a :class:`ModelRef`; a malformed reference or an
unknown pretrained name is refused with one line (:class:`ArtifactError`) naming it and, for
``pretrained:``, the names that are installed.
"""

from __future__ import annotations

import importlib.resources
import json
import re
from dataclasses import dataclass
from pathlib import Path

from .artifact import MANIFEST
from .errors import ArtifactError

REGISTRY_PREFIX = "models:/"
RUNS_PREFIX = "runs:/"
PRETRAINED_PREFIX = "pretrained:"
#: beside the pretrained folders: ``{"default": NAME, "models": {...}}`` (pipelines/pretrained.py)
PRETRAINED_INDEX = "index.json"
DEFAULT_PRETRAINED = "default"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


@dataclass(frozen=True)
class ModelRef:
    """A parsed model reference. ``scheme``: ``path``, ``registry``, ``run`` or
    ``pretrained``; ``text``: the reference as given; ``name``: the registered or pretrained
    name; ``version`` / ``alias``: of a registry reference; ``path``: the folder of a path or
    pretrained reference."""

    scheme: str
    text: str
    name: str = ""
    version: str | None = None
    alias: str | None = None
    path: Path | None = None

    @property
    def needs_registry(self) -> bool:
        """Whether resolving it reads the MLflow store."""
        return self.scheme in ("registry", "run")

    @property
    def label(self) -> str:
        """The short name in tables and folder names: ``NAME@ALIAS``, ``NAME/VERSION``,
        ``pretrained:NAME``, the run path, or the folder's name."""
        if self.scheme == "registry":
            return self.text[len(REGISTRY_PREFIX):]
        if self.scheme == "run":
            return self.text[len(RUNS_PREFIX):]
        if self.scheme == "pretrained":
            return self.text
        return Path(self.text).name

    @property
    def folder_name(self) -> str:
        """:attr:`label` as a safe folder name (``a@champion``, ``pretrained-default``)."""
        return re.sub(r"[^A-Za-z0-9_.@-]+", "-", self.label).strip("-") or "model"

    def __str__(self) -> str:
        return self.text


def pretrained_root() -> Path:
    """Where the package's pretrained artifact folders lie: ``gnss_outliers/pretrained/``,
    package data shipped in the wheel."""
    return Path(str(importlib.resources.files("gnss_outliers") / "pretrained"))


def pretrained_default(root: Path | None = None) -> str | None:
    """The name ``pretrained:default`` stands for (the index beside the folders), if any."""
    root = pretrained_root() if root is None else root
    index = root / PRETRAINED_INDEX
    if not index.is_file():
        return None
    try:
        name = json.loads(index.read_text()).get(DEFAULT_PRETRAINED)
    except (OSError, ValueError) as exc:
        raise ArtifactError(f"{index}: not a pretrained index ({exc})") from None
    return name if isinstance(name, str) and (root / name / MANIFEST).is_file() else None


def available_pretrained(root: Path | None = None) -> list[str]:
    """The names of the pretrained artifact folders installed with the package (and
    ``default`` where the index names one)."""
    root = pretrained_root() if root is None else root
    if not root.is_dir():
        return []
    names = sorted(p.name for p in root.iterdir() if (p / MANIFEST).is_file())
    return ([DEFAULT_PRETRAINED] if pretrained_default(root) else []) + names


def pretrained_folder(name: str, root: Path | None = None) -> Path:
    """The folder of ``pretrained:NAME`` (``default``: the one the index names); an unknown
    name -> ArtifactError listing the installed ones."""
    root = pretrained_root() if root is None else root
    if name == DEFAULT_PRETRAINED and not (root / name / MANIFEST).is_file():
        name = pretrained_default(root) or name
    folder = root / name
    if not (folder / MANIFEST).is_file():
        names = available_pretrained(root)
        have = ", ".join(names) if names else "none are installed"
        raise ArtifactError(f"model reference '{PRETRAINED_PREFIX}{name}': no such pretrained "
                            f"model; available: {have}")
    return folder


def parse_model_ref(ref: str | Path | ModelRef) -> ModelRef:
    """The :class:`ModelRef` of ``ref`` (see the module docstring); a pretrained name is
    checked against the installed ones here, a path's existence when it is resolved."""
    if isinstance(ref, ModelRef):
        return ref
    if isinstance(ref, Path):
        return ModelRef("path", str(ref), path=ref)
    if not isinstance(ref, str) or not ref.strip():
        raise ArtifactError(f"model reference {ref!r}: expected an artifact folder, "
                            f"models:/NAME/VERSION, models:/NAME@ALIAS or pretrained:NAME")
    s = ref.strip()
    if s.startswith(REGISTRY_PREFIX):
        rest = s[len(REGISTRY_PREFIX):]
        if "@" in rest:
            name, alias = rest.split("@", 1)
            if _NAME.match(name) and _NAME.match(alias):
                return ModelRef("registry", s, name=name, alias=alias)
        else:
            name, _, version = rest.rpartition("/")
            if name and _NAME.match(name.replace("/", "-")) and version.isdigit():
                return ModelRef("registry", s, name=name, version=version)
        raise ArtifactError(f"model reference '{s}': expected models:/NAME/VERSION (a number) "
                            f"or models:/NAME@ALIAS")
    if s.startswith(RUNS_PREFIX):
        run_id, _, path = s[len(RUNS_PREFIX):].partition("/")
        if not run_id or not path:
            raise ArtifactError(f"model reference '{s}': expected runs:/RUN_ID/PATH")
        return ModelRef("run", s, name=run_id)
    if s.startswith(PRETRAINED_PREFIX):
        name = s[len(PRETRAINED_PREFIX):]
        if not _NAME.match(name):
            raise ArtifactError(f"model reference '{s}': expected pretrained:NAME")
        return ModelRef("pretrained", s, name=name, path=pretrained_folder(name))
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+:/", s):
        raise ArtifactError(f"model reference '{s}': unknown scheme; expected an artifact "
                            f"folder, models:/..., runs:/... or pretrained:NAME")
    return ModelRef("path", s, path=Path(s))
