"""Every config file loads; every invalid value is an error naming the file and the field."""

from pathlib import Path

import pytest

from gnss_outliers.features.readers import READERS
from gnss_outliers.pipelines.config import (CONFIG_DIR, ConfigError, load_catalog,
                                            load_experiment, missing_files, resolve_data_dir)

EXPERIMENTS = sorted(p for p in CONFIG_DIR.glob("*.yaml") if p.name != "datasets.yaml")


def test_catalog_loads_with_every_named_dataset():
    cat = load_catalog()
    for name in ("urbannav_hk_tst", "smartloc_berlin", "smartloc_berlin_rtklib",
                 "synthetic_dense", "synthetic_suburban", "synthetic_open"):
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
    with pytest.raises(ConfigError, match=r"field 'datasets.x': .*needs option 't0_gps_s'"):
        load_catalog(p)
    p.write_text("datasets:\n  x:\n    reader: synthetic\n    options: {preset: synthetic_open}\n"
                 "    constellations: [G, Q]\n")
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


def test_config_variant_names_match_the_estimation_registry():
    """pipelines.config keeps its own list (validating a config must not import GTSAM);
    it must name exactly the variants estimation.variants can build, in the same order."""
    from gnss_outliers.estimation.variants import VARIANT_NAMES
    from gnss_outliers.pipelines.config import VARIANTS

    assert tuple(VARIANTS) == tuple(VARIANT_NAMES)


def test_config_online_solvers_match_the_localizer():
    from gnss_outliers.estimation.localizer import ONLINE_SOLVERS as LOCALIZER_SOLVERS
    from gnss_outliers.pipelines.config import ONLINE_SOLVERS

    assert ONLINE_SOLVERS == LOCALIZER_SOLVERS


def test_builtin_catalog_entries_say_where_they_are_from():
    cat = load_catalog()
    for name, entry in cat.datasets.items():
        assert entry.reader in READERS
        assert "unknown" not in (entry.receiver, entry.place, entry.city), name
        assert entry.sequences, f"{name}: no sequences (train/test blocks)"


def test_catalog_entry_naming_a_wrong_role_is_refused(tmp_path):
    p = tmp_path / "cat.yaml"
    p.write_text("datasets:\n  x:\n    reader: urbannav2021\n    files: {csv: a.csv}\n"
                 "    options: {gps_week: 2158}\n")
    with pytest.raises(ConfigError) as e:
        load_catalog(p)
    assert "field 'datasets.x'" in str(e.value) and "needs file role 'table'" in str(e.value)
    p.write_text("datasets:\n  x:\n    reader: gsdc\n    files: {obs: o, nav: [n], "
                 "ground_truth: g}\n    options: {signal: L2}\n")
    with pytest.raises(ConfigError, match=r"option 'signal' .* must be one of \['L1', 'L5'\]"):
        load_catalog(p)
    p.write_text("datasets:\n  x:\n    reader: tle\n")
    with pytest.raises(ConfigError, match=r"datasets.x.reader.*unknown reader"):
        load_catalog(p)
