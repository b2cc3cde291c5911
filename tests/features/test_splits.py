"""Splits: train sets, time blocks per drive (siblings cut at the same times, guard gaps, the
test block last), folds that never train on a test set's drive, and the rows a comparison may
score on."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.features.splits import (Fold, TimeSplit, TrainSet, dataset_drives,
                                           drive_blocks, drop_seen, leave_one_out, seen_spans,
                                           table_properties, unseen_rows)


def frame(dataset: str, t0: float, n: int, drive: str | None = None, dt: float = 1.0,
          sats=("G01", "G02")) -> pd.DataFrame:
    t = np.repeat(t0 + dt * np.arange(n), len(sats))
    df = pd.DataFrame({"time_gps_s": t, "sv_id": np.tile(sats, n), "dataset": dataset,
                       "is_nlos": np.arange(len(t)) % 3 == 0})
    return df.assign(drive=drive) if drive else df


def test_train_set_parses_and_names_once():
    assert TrainSet.parse("a+b").datasets == ("a", "b")
    assert TrainSet.parse("a, b,a") == TrainSet(("a", "b"))
    assert TrainSet.parse(["b", "a"]).datasets == ("b", "a")
    assert str(TrainSet.parse("a,b")) == "a+b" and "a" in TrainSet.parse("a+b")
    long = [f"urbannav_hk2021_dataset_{i}" for i in range(4)]
    name = TrainSet.parse(long).name
    assert name.startswith("pool4-") and name == TrainSet.parse(long[::-1]).name
    with pytest.raises(ValueError, match="empty train set"):
        TrainSet.parse(" + ")


def test_blocks_follow_time_with_guard_gaps():
    b = drive_blocks(np.arange(100.0), (0.7, 0.15, 0.15), guard_s=5.0)
    assert b.cuts_gps_s == (70.0, 85.0) and b.epoch_s == 1.0
    block = b.assign(np.arange(100.0))
    assert (block[:65] == 0).all() and (block[65:70] == -1).all()      # gap before the cut
    assert (block[70:80] == 1).all() and (block[80:85] == -1).all()
    assert (block[85:] == 2).all()
    # the test block comes after every training and validation epoch
    assert np.arange(100.0)[block == 2].min() > np.arange(100.0)[block <= 1].max()
    with pytest.raises(ValueError, match="sum to 1"):
        drive_blocks(np.arange(10.0), (0.5, 0.2))


def test_siblings_are_cut_at_the_same_times():
    # two receivers of one car: the second starts later
    a = frame("car_rx1", 1000.0, 100, drive="car")
    b = frame("car_rx2", 1020.0, 80, drive="car")
    other = frame("solo", 5000.0, 50)
    split = TimeSplit.from_frames([a, b, other], guard_s=3.0)
    assert set(split.drives) == {"car", "solo"}
    blocks_a, blocks_b = split.split(a), split.split(b)
    cut_val, cut_test = split.drives["car"].cuts_gps_s
    for blocks in (blocks_a, blocks_b):
        assert blocks["train"]["time_gps_s"].max() < cut_val - 3.0 + 1e-9
        assert blocks["test"]["time_gps_s"].min() >= cut_test
    # no training epoch of one sibling lies inside the other's test block
    assert blocks_a["train"]["time_gps_s"].max() < blocks_b["test"]["time_gps_s"].min()
    # cut over the union, not each dataset's own span (that would cut rx2 at 1088)
    assert cut_test == 1085.0
    # epochs of a sibling not at hand shape the blocks too
    alone = TimeSplit.from_frames([b], guard_s=3.0, drive_epochs={"car": a["time_gps_s"]})
    assert alone.drives["car"] == split.drives["car"]


def test_window_longer_than_the_guard_is_refused():
    split = TimeSplit.from_frames([frame("x", 0.0, 50, dt=0.2)], guard_s=1.0)
    split.check_window(5)                                    # 5 x 0.2 s fits in 1 s
    with pytest.raises(ValueError, match="raise guard_s"):
        split.check_window(10)


def test_drives_default_to_the_dataset():
    tables = {"a": frame("a", 0.0, 5), "b": frame("b", 0.0, 5, drive="car"),
              "c": frame("c", 0.0, 5, drive="car")}
    assert dataset_drives(tables) == {"a": "a", "b": "car", "c": "car"}


PROPS = {  # three receivers on one HK car at two places, and Berlin
    "tst_u": {"receiver": "ublox", "place": "tst", "city": "hk", "drive": "tst"},
    "tst_x": {"receiver": "xiaomi", "place": "tst", "city": "hk", "drive": "tst"},
    "tst_n": {"receiver": "novatel", "place": "tst", "city": "hk", "drive": "tst"},
    "wp_u": {"receiver": "ublox", "place": "wp", "city": "hk", "drive": "wp"},
    "wp_n": {"receiver": "novatel", "place": "wp", "city": "hk", "drive": "wp"},
    "berlin": {"receiver": "m8t", "place": "berlin", "city": "berlin", "drive": "berlin"},
}


def test_folds_never_train_on_a_test_drive():
    for axis in ("receiver", "place", "city", "cell"):
        for f in leave_one_out(PROPS, axis):
            test_drives = {PROPS[n]["drive"] for n in f.test}
            assert not test_drives & {PROPS[n]["drive"] for n in f.train}, f
            assert not set(f.train) & set(f.test)
            assert set(f.train) | set(f.test) | set(f.excluded) == set(PROPS)
    by = {f.held_out: f for f in leave_one_out(PROPS, "receiver")}
    # the NovAtel rode both HK drives: its fold trains on Berlin only, not on its siblings
    assert by["novatel"].train == ("berlin",)
    assert set(by["novatel"].excluded) == {"tst_u", "tst_x", "wp_u"}
    assert by["xiaomi"].train == ("berlin", "wp_n", "wp_u")
    cells = {f.held_out: f for f in leave_one_out(PROPS, "cell")}
    # a cell: another receiver and another drive
    assert cells["tst_n"].train == ("berlin", "wp_u")
    assert cells["wp_u"].train == ("berlin", "tst_n", "tst_x")
    assert isinstance(cells["berlin"], Fold) and cells["berlin"].name == "cell=berlin"
    with pytest.raises(ValueError, match="unknown leave-one-out axis"):
        leave_one_out(PROPS, "year")


def test_a_fold_with_nothing_left_to_train_on_is_dropped():
    props = {"a": {"receiver": "r", "place": "p", "city": "c", "drive": "d"},
             "b": {"receiver": "s", "place": "p", "city": "c", "drive": "d"}}
    assert leave_one_out(props, "receiver") == []


def test_table_properties_read_one_value_per_table():
    t = frame("a", 0.0, 4).assign(receiver="r", place="p", city="c")
    assert table_properties({"a": t})["a"] == {"drive": "a", "receiver": "r", "place": "p",
                                               "city": "c"}
    mixed = t.copy()
    mixed.loc[mixed.index[:2], "receiver"] = "other"
    with pytest.raises(ValueError, match="2 values of 'receiver'"):
        table_properties({"a": mixed})


def test_unseen_rows_hold_siblings_to_their_test_block():
    a = frame("car_rx1", 1000.0, 100, drive="car")
    b = frame("car_rx2", 1000.0, 100, drive="car")
    other = frame("solo", 5000.0, 40)
    tables = {"car_rx1": a, "car_rx2": b, "solo": other}
    split = TimeSplit.from_frames(tables.values(), guard_s=2.0)
    rows = unseen_rows(tables, TrainSet.parse("car_rx1"), split)
    cut = split.drives["car"].cuts_gps_s[-1]
    sib = rows[rows["dataset"] == "car_rx2"]
    # the sibling was never trained on, but it is the same drive: its test block only
    assert len(sib) and sib["time_gps_s"].min() >= cut
    assert len(rows[rows["dataset"] == "solo"]) == len(other)
    # what a model saw (per drive) is dropped, siblings included
    seen = seen_spans(split.split(a))
    assert set(seen) == {"car"}
    later = unseen_rows(tables, TrainSet.parse("solo"), split, "ood", [seen])
    assert later[later["dataset"] == "car_rx2"]["time_gps_s"].min() > seen["car"][0][1]
    assert len(drop_seen(b, seen)) == len(split.test_rows(b)) + 2 * 2  # the guard before test
    with pytest.raises(ValueError, match="unknown evaluation data"):
        unseen_rows(tables, TrainSet.parse("solo"), split, "both")
