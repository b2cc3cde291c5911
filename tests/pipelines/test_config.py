"""Every config file loads; every invalid value is an error naming the file and the field."""

from pathlib import Path

import pytest

from gnss_outliers.features.readers import READERS
from gnss_outliers.pipelines import config as config_module
from gnss_outliers.pipelines.config import (builtin_config_names, load_catalog, load_experiment,
                                            missing_files, resolve_data_dir, resolve_workspace)
from gnss_outliers.pipelines.errors import ConfigError

EXPERIMENTS = builtin_config_names()


def test_catalog_loads_with_every_named_dataset():
    cat = load_catalog()
    for name in ("urbannav_hk_tst", "smartloc_berlin", "smartloc_berlin_rtklib",
                 "synthetic_dense", "synthetic_suburban", "synthetic_open"):
        assert name in cat.datasets
    assert cat.datasets["urbannav_hk_tst"].constellations == ("G", "C")


def test_builtin_configs_are_the_packaged_files():
    assert {"default", "demo", "robust", "paper", "crosseval"} <= set(EXPERIMENTS)
    assert "datasets" not in EXPERIMENTS


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_config_loads(name):
    cfg = load_experiment(name)
    assert cfg.datasets
    # the same config by its checkout-relative path, from any directory
    assert load_experiment(f"configs/{name}.yaml") == cfg


def test_a_path_that_exists_wins_over_a_builtin_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("demo.yaml").write_text("experiment: mine\ndatasets: [synthetic_open]\n")
    assert load_experiment("demo.yaml").experiment == "mine"
    assert load_experiment("demo").experiment == "demo"


def test_unknown_config_lists_the_builtins(tmp_path):
    with pytest.raises(ConfigError, match="config file not found.*demo"):
        load_experiment(tmp_path / "nope.yaml")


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
        load_catalog([p])
    p.write_text("datasets:\n  x:\n    reader: synthetic\n    options: {preset: synthetic_open}\n"
                 "    constellations: [G, Q]\n")
    with pytest.raises(ConfigError, match=r"field 'datasets.x.constellations'"):
        load_catalog([p])


def test_data_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("GNSS_OUTLIERS_DATA", str(tmp_path))
    assert resolve_data_dir(None) == tmp_path
    assert resolve_data_dir("/elsewhere") == Path("/elsewhere")
    monkeypatch.delenv("GNSS_OUTLIERS_DATA")
    assert resolve_data_dir(None).name == "data"


def test_workspace_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv("GNSS_OUTLIERS_WORKSPACE", raising=False)
    cfg = load_experiment("demo")
    assert resolve_workspace(None, cfg) == Path("artifacts")
    assert resolve_workspace(None, cfg.model_copy(update={"workspace": "w"})) == Path("w")
    monkeypatch.setenv("GNSS_OUTLIERS_WORKSPACE", str(tmp_path))
    assert resolve_workspace(None, cfg.model_copy(update={"workspace": "w"})) == tmp_path
    assert resolve_workspace("cli", cfg) == Path("cli")


USER_CATALOG = """datasets:
  mydrive:
    reader: rinex
    description: my own drive
    files:
      obs: mine/drive.obs
      nav: [mine/drive.nav]
    constellations: [G, C]
"""


def test_user_catalog_merges_over_the_builtin_one(tmp_path, monkeypatch):
    p = tmp_path / "my.yaml"
    p.write_text(USER_CATALOG)
    monkeypatch.delenv("GNSS_OUTLIERS_CATALOG", raising=False)
    cat = load_catalog([p])
    assert "mydrive" in cat.datasets and "urbannav_hk_tst" in cat.datasets
    assert cat.sources["mydrive"] == str(p) and cat.sources["urbannav_hk_tst"] == "built-in"
    assert "mydrive" not in load_catalog().datasets
    # the same through the environment variable (a path list)
    monkeypatch.setenv("GNSS_OUTLIERS_CATALOG", str(p))
    assert "mydrive" in load_catalog().datasets
    # a user entry with a built-in name replaces it
    q = tmp_path / "override.yaml"
    q.write_text(USER_CATALOG.replace("mydrive", "urbannav_hk_tst"))
    cat = load_catalog([q])
    assert cat.datasets["urbannav_hk_tst"].description == "my own drive"
    assert cat.sources["urbannav_hk_tst"] == str(q)


def test_user_catalog_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="catalog file not found"):
        load_catalog([tmp_path / "absent.yaml"])
    p = tmp_path / "bad.yaml"
    p.write_text(USER_CATALOG.replace("reader: rinex", "reader: rinx"))
    with pytest.raises(ConfigError, match=rf"{p}: field 'datasets.mydrive.reader'"):
        load_catalog([p])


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
            "assert not heavy, heavy; print(c.registry.VARIANT_NAMES[-1], c.registry.SOLVER_NAMES[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["msm_vbi", "window"]


def test_split_defaults_are_those_of_the_splits_room():
    from gnss_outliers.features import splits
    from gnss_outliers.pipelines.config import TrainStage
    assert TrainStage().guard_s == splits.DEFAULT_GUARD_S
    assert TrainStage().split == splits.DEFAULT_FRACTIONS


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
        load_catalog([p])
    assert "field 'datasets.x'" in str(e.value) and "needs file role 'table'" in str(e.value)
    p.write_text("datasets:\n  x:\n    reader: gsdc\n    files: {obs: o, nav: [n], "
                 "ground_truth: g}\n    options: {signal: L2}\n")
    with pytest.raises(ConfigError, match=r"option 'signal' .* must be one of \['L1', 'L5'\]"):
        load_catalog([p])
    p.write_text("datasets:\n  x:\n    reader: tle\n")
    with pytest.raises(ConfigError, match=r"datasets.x.reader.*unknown reader"):
        load_catalog([p])


def test_a_store_this_process_set_is_not_taken_for_the_users_choice(tmp_path, monkeypatch):
    """mlflow.set_tracking_uri writes $MLFLOW_TRACKING_URI: a second workspace in the same
    process must still get its own store."""
    from gnss_outliers.pipelines.tracking import tracking_uri, use_store
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    first = tracking_uri(None, tmp_path / "a")
    use_store(first)
    assert tracking_uri(None, tmp_path / "b") == f"sqlite:///{(tmp_path / 'b').resolve()}/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///elsewhere.db")  # the user's own
    assert tracking_uri(None, tmp_path / "b") == "sqlite:///elsewhere.db"


def test_drives_group_the_receivers_of_one_recording(tmp_path):
    cat = load_catalog(env=False)
    tst = [f"urbannav_hk2021_tst_{r}" for r in ("novatel", "ublox", "xiaomi")]
    assert {cat.drive(n) for n in tst} == {"urbannav_hk2021_tst"}
    assert cat.siblings("urbannav_hk2021_tst_ublox") == tst
    assert cat.siblings("urbannav_hk2021_mk_xiaomi") == ["urbannav_hk2021_mk_novatel",
                                                         "urbannav_hk2021_mk_xiaomi"]
    # one Berlin recording, three preprocessings
    assert set(cat.siblings("smartloc_berlin")) == {"smartloc_berlin", "smartloc_berlin_full",
                                                    "smartloc_berlin_rtklib"}
    # unset: a drive of its own
    assert cat.drive("urbannav_hk_tst") == "urbannav_hk_tst"
    assert cat.siblings("gsdc2021_mtv_pixel5") == ["gsdc2021_mtv_pixel5"]
    assert cat.properties("urbannav_hk2021_wp_novatel") == {
        "receiver": "novatel", "place": "hk_wp", "city": "hong_kong",
        "drive": "urbannav_hk2021_wp"}
    bad = tmp_path / "bad.yaml"
    bad.write_text("datasets:\n  x:\n    reader: synthetic\n    drive: Car One\n")
    with pytest.raises(ConfigError, match="x.drive"):
        load_catalog([bad], env=False)
    span = tmp_path / "span.yaml"
    span.write_text("datasets:\n  x:\n    reader: synthetic\n    time_span_gps_s: [5.0, 1.0]\n")
    with pytest.raises(ConfigError, match="time_span_gps_s ends"):
        load_catalog([span], env=False)


def test_time_span_cuts_the_drive_at_ingest(tmp_path):
    from gnss_outliers.features import schemas as S
    from gnss_outliers.pipelines.context import make_context
    from gnss_outliers.pipelines.stages import run_dataset_stage

    entry = ("datasets:\n  d:\n    reader: synthetic\n    constellations: [G, E, C]\n"
             "    options: {preset: synthetic_dense, settings: {duration_s: 60, rate_hz: 1, "
             "seed: 3}}\n")
    (tmp_path / "whole.yaml").write_text(entry)
    ctx = make_context(None, catalogs=[tmp_path / "whole.yaml"], workspace=tmp_path / "w1")
    whole = run_dataset_stage(ctx, "ingest", "d").table("observations", S.OBSERVATIONS)
    t = whole["time_gps_s"].drop_duplicates().sort_values().to_numpy()
    cut = entry + f"    time_span_gps_s: [{t[10]}, {t[39]}]\n"
    (tmp_path / "cut.yaml").write_text(cut)
    ctx = make_context(None, catalogs=[tmp_path / "cut.yaml"], workspace=tmp_path / "w2")
    res = run_dataset_stage(ctx, "ingest", "d")
    part = res.table("observations", S.OBSERVATIONS)
    assert part["time_gps_s"].nunique() == 30
    assert part["time_gps_s"].between(t[10], t[39]).all()
    assert res.summary["epochs_outside_time_span"] == 30 and res.summary["epochs"] == 30
    assert res.table("wls", S.WLS)["time_gps_s"].between(t[10], t[39]).all()
