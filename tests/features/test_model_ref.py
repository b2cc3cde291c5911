"""Model references: one parser for a path, ``models:/NAME/VERSION``, ``models:/NAME@ALIAS``,
``runs:/...`` and ``pretrained:NAME``; pretrained artifacts are package data resolved
without a registry, and an unknown name is refused with the installed ones listed."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
from _synth_features import make_features, split_frames  # noqa: E402

from gnss_outliers.features import model_ref as R  # noqa: E402
from gnss_outliers.features.artifact import open_artifact  # noqa: E402
from gnss_outliers.features.errors import ArtifactError  # noqa: E402
from gnss_outliers.models.base import build_model  # noqa: E402
from gnss_outliers.pipelines.cli import main  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_artifact(tmp_path_factory):
    """A real (tiny) artifact: a C/N0 threshold model fitted on synthetic features."""
    train, val, test = split_frames(make_features(n_epochs=80, n_sats=8, seed=3))
    model = build_model("cn0_threshold").fit(train, val)
    root = tmp_path_factory.mktemp("pretrained")
    return model, model.save(root / "tiny"), test


@pytest.fixture()
def pretrained(small_artifact, monkeypatch):
    root = small_artifact[1].parent
    monkeypatch.setattr(R, "pretrained_root", lambda: root)
    return root


@pytest.mark.parametrize("text, scheme, name, version, alias, label", [
    ("models:/demo-xgboost-a+b/3", "registry", "demo-xgboost-a+b", "3", None,
     "demo-xgboost-a+b/3"),
    ("models:/demo-xgboost@champion", "registry", "demo-xgboost", None, "champion",
     "demo-xgboost@champion"),
    ("runs:/0123abc/model", "run", "0123abc", None, None, "0123abc/model"),
    ("some/folder/xgb", "path", "", None, None, "xgb"),
])
def test_parse_every_scheme(text, scheme, name, version, alias, label):
    ref = R.parse_model_ref(text)
    assert (ref.scheme, ref.name, ref.version, ref.alias, ref.label) == (
        scheme, name, version, alias, label)
    assert ref.needs_registry == (scheme in ("registry", "run"))
    assert R.parse_model_ref(ref) is ref and str(ref) == text


@pytest.mark.parametrize("text, want", [
    ("models:/name", "models:/NAME/VERSION"),
    ("models:/name/v2", "models:/NAME/VERSION"),
    ("models:/@champion", "models:/NAME@ALIAS"),
    ("runs:/abc", "runs:/RUN_ID/PATH"),
    ("pretrained:", "pretrained:NAME"),
    ("s3://bucket/model", "unknown scheme"),
    ("", "expected an artifact folder"),
])
def test_malformed_references_are_refused_in_one_line(text, want):
    with pytest.raises(ArtifactError, match=want) as exc:
        R.parse_model_ref(text)
    assert "\n" not in str(exc.value)


def test_pretrained_resolves_to_package_data(pretrained, small_artifact):
    model, folder, test = small_artifact
    ref = R.parse_model_ref("pretrained:tiny")
    assert (ref.scheme, ref.name, ref.path, ref.label) == ("pretrained", "tiny", folder,
                                                           "pretrained:tiny")
    assert ref.folder_name == "pretrained-tiny"
    assert R.available_pretrained() == ["tiny"]
    import gnss_outliers as go
    loaded = go.load_model("pretrained:tiny")
    np.testing.assert_allclose(loaded.predict_p_nlos(test), model.predict_p_nlos(test))
    assert open_artifact(ref.path).model_kind == "cn0_threshold"


def test_unknown_pretrained_lists_the_installed(pretrained, capsys):
    with pytest.raises(ArtifactError, match=r"pretrained:nope': no such pretrained model; "
                                            r"available: tiny$"):
        R.parse_model_ref("pretrained:nope")
    # the command line: one line, exit code 2, before any stage runs
    rc = main(["predict", "--dataset", "synthetic_dense", "--model", "pretrained:nope"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "available: tiny" in err, err


def test_no_pretrained_installed_says_so(tmp_path):
    with pytest.raises(ArtifactError, match="available: none are installed"):
        R.pretrained_folder("default", root=tmp_path)


def test_the_wheel_ships_pretrained_folders(small_artifact, tmp_path):
    """pyproject's package data puts ``gnss_outliers/pretrained/NAME/*`` into the wheel."""
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    for rel in files:
        if rel.endswith((".py", ".toml", ".yaml", ".md", ".txt")) and not rel.startswith(
                ("tests/", "benchmarks/", "docs/")):
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            (src / rel).write_bytes((REPO / rel).read_bytes())
    dst = src / "gnss_outliers" / "pretrained" / "tiny"
    dst.mkdir(parents=True)
    for f in small_artifact[1].iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    want = {f"gnss_outliers/pretrained/tiny/{f.name}" for f in small_artifact[1].iterdir()}
    assert want <= names, sorted(n for n in names if "pretrained" in n)
