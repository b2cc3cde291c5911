"""The out-of-distribution folds on the real UrbanNav Hong Kong 2021 tables do not leak: no
training row shares (drive, time, satellite) with a test row, and a nearest neighbour on
elevation and azimuth alone (which knows nothing of the signal) does not beat the C/N0 rule
tuned on the test's own labels in any fold. Folds that hold out datasets instead of drives
(how they were cut before) fail both checks: the siblings on one car give it away."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.readers.urbannav2021 import read_urbannav2021
from gnss_outliers.features.splits import leave_one_out
from gnss_outliers.models.metrics import classification_metrics, tune_threshold
from gnss_outliers.pipelines.config import load_catalog
from gnss_outliers.pipelines.folds import sky_track_probe

pytestmark = pytest.mark.real_data

HK2021 = [f"urbannav_hk2021_{p}_{r}" for p in ("tst", "wp", "mk")
          for r in ("ublox", "xiaomi", "novatel") if (p, r) != ("mk", "ublox")]


@pytest.fixture(scope="module")
def hk(data_dir):
    catalog = load_catalog(env=False)
    tables, props = {}, {}
    for name in HK2021:
        e = catalog.entry(name)
        obs, _ = read_urbannav2021(data_dir / e.files["table"], e.options["gps_week"])
        tables[name] = obs.assign(is_nlos=obs["nlos"] == 1, drive=catalog.drive(name))
        props[name] = catalog.properties(name)
    return tables, props


def _oracle_f1(df: pd.DataFrame) -> float:
    """The C/N0 rule tuned on these labels: the best F1 of 'NLOS below a C/N0 threshold'."""
    p = (60.0 - df["cn0_dbhz"].to_numpy(np.float64)) / 60.0
    return tune_threshold(df["is_nlos"].to_numpy(bool), p)[1]


def _check(tables, props, axes=("receiver", "place", "cell")):
    """(folds sharing rows with their test, folds where the probe beats the oracle)."""
    shared, beaten = [], []
    for axis in axes:
        for fold in leave_one_out(props, axis):
            train = pd.concat([tables[n] for n in fold.train], ignore_index=True)
            for n in fold.test:
                test = tables[n]
                keys = set(zip(test["drive"], test["time_gps_s"], test["sv_id"]))
                if any(k in keys for k in zip(train["drive"], train["time_gps_s"],
                                              train["sv_id"])):
                    shared.append(f"{fold.name}/{n}")
                q = sky_track_probe(train, test, max_rows=100_000)
                probe = classification_metrics(test["is_nlos"].to_numpy(bool), q)["nlos_f1"]
                if probe > _oracle_f1(test):
                    beaten.append(f"{fold.name}/{n}: probe {probe:.2f}")
    return shared, beaten


def test_drive_folds_share_no_row_and_the_sky_track_probe_stays_below_the_oracle(hk):
    tables, props = hk
    shared, beaten = _check(tables, props)
    assert not shared, shared
    assert not beaten, beaten


def test_dataset_folds_leak_through_the_siblings(hk):
    # every dataset a drive of its own: the folds of before
    tables, props = hk
    by_dataset = {n: {**p, "drive": n} for n, p in props.items()}
    shared, beaten = _check(tables, by_dataset, axes=("receiver",))
    assert shared and beaten, (shared, beaten)
