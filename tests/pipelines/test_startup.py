"""Start-up budget per command: what each command imports before (and, for the cheap ones,
while) it works, in a fresh interpreter.

Two holds: the modules a command must not load (deterministic: the training stack, MLflow,
GTSAM, onnxruntime and matplotlib stay out of every command until its work needs them), and
the CPU seconds of the imports (CPU, not wall time, so a busy machine moves it little; the
budgets are about twice what an idle 2-core machine measures, so a regression such as torch
on the ingest path, ~1.5 s, fails them).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import gnss_outliers

#: loaded by no command before its work runs
TRAINING_STACK = ("torch", "lightning", "sklearn", "xgboost", "mlflow", "gtsam", "onnx",
                  "onnxruntime", "matplotlib", "scipy", "distributed")

PROBE = r"""
import json, resource, sys
import gnss_outliers.pipelines.cli as cli
for name in sys.argv[1:]:
    getattr(cli, name).__file__       # the command's module, through the CLI's lazy binding
r = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"cpu_s": r.ru_utime + r.ru_stime, "modules": sorted(sys.modules)}))
"""

#: command -> (the modules the CLI binds for it, CPU budget in seconds for loading them)
COMMANDS = {
    "--help / argument parsing": ((), 0.35),
    "datasets": (("api",), 2.0),
    "ingest / reference / features": (("stages",), 2.0),
    "train": (("training",), 2.2),
    "predict": (("prediction",), 2.2),
    "localize": (("api", "localize"), 2.2),
    "evaluate": (("crosseval",), 2.4),
    "compare": (("localize",), 2.2),
    "run": (("experiment",), 2.4),
    "retrain": (("retrain",), 2.4),
}


def probe(*modules: str) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, *modules], capture_output=True,
                       text=True, check=True, timeout=120)
    return json.loads(r.stdout.strip().splitlines()[-1])


def loaded(modules: list[str], names) -> list[str]:
    return [n for n in names if n in modules or any(m.startswith(n + ".") for m in modules)]


@pytest.mark.parametrize("command", COMMANDS)
def test_import_budget_per_command(command):
    mods, budget = COMMANDS[command]
    out = probe(*mods)
    assert loaded(out["modules"], TRAINING_STACK) == [], command
    if not mods:  # parsing the command line loads no numerical library at all
        assert loaded(out["modules"], ("numpy", "pandas", "pyarrow", "pydantic")) == []
    assert out["cpu_s"] <= budget, (command, out["cpu_s"])


def run_command(argv: list[str], env: dict | None = None) -> dict:
    """``gnss-outliers ARGV`` in a fresh interpreter (``env`` added to the environment):
    {'rc', 'modules' loaded after it}; the command must succeed."""
    code = ("import json, sys\n"
            "from gnss_outliers.pipelines.cli import main\n"
            f"rc = main({argv!r})\n"
            "print(json.dumps({'rc': rc, 'modules': sorted(sys.modules)}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env={**os.environ, **(env or {})})
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["rc"] == 0, r.stderr[-2000:]
    return out


def test_a_whole_ingest_loads_no_training_stack(tmp_path):
    """The real command on a short generated drive: after its work, still none of them."""
    cat = tmp_path / "cat.yaml"
    cat.write_text("""datasets:
  tiny:
    reader: synthetic
    description: a short generated drive
    constellations: [G, E]
    options: {preset: synthetic_dense, settings: {duration_s: 60, rate_hz: 1, seed: 2}}
    sequences: {all: [0.0, 60.0]}
""")
    out = run_command(["ingest", "--dataset", "tiny", "--catalog", str(cat),
                       "--workspace", str(tmp_path / "ws")])
    # (the drive generator filters its noise with scipy.signal: a real reader needs none)
    assert loaded(out["modules"], [m for m in TRAINING_STACK if m != "scipy"]) == []


@pytest.mark.real_data
def test_a_whole_rinex_ingest_loads_no_pandas(data_dir, tmp_path):
    """``ingest`` of a RINEX drive (TST 2019: obs + nav + truth) reads, preprocesses, solves
    and writes its tables without pandas (``features.columns``) and validates its config
    without pydantic (``pipelines.settings_base``): about 0.3 s of start-up. Nor numpy's
    masked arrays and string functions, which a plain ``np.unique`` / ``np.percentile`` or
    ``np.char`` would load (16-24 ms), nor psutil, which only the stop path needs. Nor, once
    the catalog has been parsed (``pipelines/yaml_documents.py``), PyYAML."""
    argv = ["ingest", "--dataset", "urbannav_hk_tst", "--data-dir", str(data_dir),
            "--workspace", str(tmp_path / "ws"), "--force"]
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    first = run_command(argv, env)
    assert loaded(first["modules"], ("pandas", "pydantic", "numpy.ma", "numpy.char", "psutil")
                  + TRAINING_STACK) == []
    assert "yaml" in first["modules"]  # a new cache: the catalog is parsed
    assert list((tmp_path / "ws").rglob("observations.parquet"))
    assert loaded(run_command(argv, env)["modules"], ("yaml", "pandas")) == []


def test_no_project_import_hides_inside_a_function():
    """The project's own modules are imported at module level (a heavy one through
    ``features.lazy.lazy_module``), never inside a function, where an import can hide a cycle
    or a slow path from the budgets above."""
    root = Path(gnss_outliers.__file__).resolve().parent.parent
    hidden = []
    for room in ("gnss_outliers", "features", "estimation", "models", "pipelines"):
        for path in sorted((root / room).rglob("*.py")):
            for fn in ast.walk(ast.parse(path.read_text())):
                if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for node in ast.walk(fn):
                    own = (isinstance(node, ast.ImportFrom)
                           and (node.level > 0 or (node.module or "").startswith("gnss_outliers"))
                           or isinstance(node, ast.Import)
                           and any(a.name.startswith("gnss_outliers") for a in node.names))
                    if own:
                        hidden.append(f"{path.relative_to(root)}:{node.lineno}")
    assert not hidden, hidden
