"""The README's Python API example runs as written (in a throw-away workspace)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, re.S)


@pytest.mark.slow  # a 600 s generated drive: reference, features, XGBoost, closed loop (~20 s)
def test_the_readme_api_examples_run(tmp_path, monkeypatch):
    blocks = python_blocks(README.read_text())
    assert blocks, "the README has no Python example"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GNSS_OUTLIERS_WORKSPACE", str(tmp_path / "ws"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'ws' / 'mlflow.db'}")
    namespace: dict = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)  # noqa: S102
    res = namespace["res"]
    assert res.summary["err2d_mean_m"] > 0 and (tmp_path / "xgb_dense" / "manifest.json").is_file()
    # the pretrained example: nothing trained, the shipped default predicts and localizes
    assert len(blocks) >= 2, "the README lost its pretrained example"
    exec(compile(blocks[1], str(README), "exec"), namespace)  # noqa: S102
    assert namespace["preds"]["p_nlos"].between(0, 1).all()
    assert namespace["res"].summary["err2d_mean_m"] > 0
