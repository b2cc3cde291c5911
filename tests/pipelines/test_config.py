"""Every config file loads; every invalid value is an error naming the file and the field."""

from pathlib import Path

import pytest

from gnss_outliers.pipelines.config import (CONFIG_DIR, ConfigError, load_catalog,
                                            load_experiment, missing_files, resolve_data_dir)

EXPERIMENTS = sorted(p for p in CONFIG_DIR.glob("*.yaml") if p.name != "datasets.yaml")


def test_catalog_loads_with_every_named_dataset():
    cat = load_catalog()
    for name in ("urbannav_hk_tst", "smartloc_berlin", "smartloc_berlin_rtklib",
                 "smartloc_berlin_raw", "synthetic_dense", "synthetic_suburban", "synthetic_open"):
        assert name in cat.datasets
    assert cat.datasets["urbannav_hk_tst"].constellations == ("G", "C")


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_every_experiment_config_loads(path):
    cfg = load_experiment(path)
    assert cfg.datasets


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "exp.yaml"
    p.write_text(text)
    return p


BAD = [
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {train: {modles: [svm]}}\n",
     "stages.train.modles"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {train: {models: [svn]}}\n",
     "stages.train.models"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {ingest: {elevation_mask_deg: 95}}\n",
     "stages.ingest.elevation_mask_deg"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {ingest: {rss_window: zero}}\n",
     "stages.ingest.rss_window"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {labels: {threshold_m: -1}}\n",
     "stages.labels.threshold_m"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {localize: {variants: [cauchy_99]}}\n",
     "stages.localize.variants"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {localize: {strategies: [ignore]}}\n",
     "stages.localize.strategies"),
    ("experiment: x\ndatasets: [synthetic_dense]\nstages: {train: {split: [0.5, 0.2, 0.2]}}\n",
     "stages.train.split"),
    ("experiment: x\ndatasets: [synthetic_dense]\n"
     "stages: {localize: {localizer: {online_solver: kalman}}}\n", "stages.localize.localizer"),
    ("experiment: x\ndatasets: [synthetic_dense]\nparallel: {backend: mpi}\n", "parallel.backend"),
    ("experiment: x\ndatasets: [synthetic_dense]\nparallel: {n_jobs: 0}\n", "parallel.n_jobs"),
    ("experiment: 'a b'\ndatasets: [synthetic_dense]\n", "experiment"),
    ("datasets: [synthetic_dense]\n", "experiment"),
    ("experiment: x\ndatasets: [atlantis]\n", "datasets"),
    ("experiment: x\ndatasets: [synthetic_dense]\nseed: many\n", "seed"),
]


@pytest.mark.parametrize("text,field", BAD)
def test_invalid_value_names_file_and_field(tmp_path, text, field):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_experiment(p)
    msg = str(ei.value)
    assert str(p) in msg and f"'{field}" in msg


def test_broken_yaml_names_line(tmp_path):
    p = _write(tmp_path, "experiment: x\ndatasets: [a, b\n")
    with pytest.raises(ConfigError, match=r"exp.yaml line \d+: not valid YAML"):
        load_experiment(p)


def test_catalog_entry_errors_name_the_field(tmp_path):
    p = tmp_path / "cat.yaml"
    p.write_text("datasets:\n  x:\n    reader: librsf\n    files: {input: a.txt}\n")
    with pytest.raises(ConfigError, match=r"field 'datasets.x': .*t0_gps_s"):
        load_catalog(p)
    p.write_text("datasets:\n  x:\n    reader: synthetic\n    constellations: [G, Q]\n")
    with pytest.raises(ConfigError, match=r"field 'datasets.x.constellations'"):
        load_catalog(p)


def test_data_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("GNSS_OUTLIERS_DATA", str(tmp_path))
    assert resolve_data_dir(None) == tmp_path
    assert resolve_data_dir("/elsewhere") == Path("/elsewhere")
    monkeypatch.delenv("GNSS_OUTLIERS_DATA")
    assert resolve_data_dir(None).name == "data"


def test_missing_files_are_listed(tmp_path):
    entry = load_catalog().datasets["urbannav_hk_tst"]
    missing = missing_files(entry, tmp_path)
    assert {p.name for p in missing} == {"COM3_190428_124409.obs", "hksc1180.19n",
                                         "hksc1180.19b", "groundTruth_TST.csv"}


def test_config_names_come_from_the_light_estimation_registry():
    """Validating a config imports no GTSAM and no numpy: the variant and solver names are
    those of estimation/registry.py (tests/estimation/test_registry.py checks them against
    the factories)."""
    import subprocess
    import sys

    code = ("import sys; import gnss_outliers.pipelines.config as c; "
            "heavy = [m for m in ('gtsam', 'numpy', 'scipy') if m in sys.modules]; "
            "assert not heavy, heavy; print(c.VARIANTS[-1], c.ONLINE_SOLVERS[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["msm_vbi", "window"]
