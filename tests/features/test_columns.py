"""Columns, the pandas-free table of the RINEX ingest path, against pandas doing the same:
row selections, schema checks, Arrow conversion and the small numerics that replaced pandas
calls (running median, nearest-time matching, duplicate keys)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from gnss_outliers.features import schemas as S
from gnss_outliers.features.columns import (Columns, distinct, distinct_codes, rows_where,
                                            str_array, string_keys)
from gnss_outliers.features.errors import SchemaError
from gnss_outliers.features.preprocess import running_median
from gnss_outliers.features.tables import arrow_table, read_table, write_table
from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
from gnss_outliers.features.wls import nearest_within, solve_wls, wls_summary


def _table(rng, n=200):
    return Columns({
        "time_gps_s": np.round(rng.uniform(0, 50, n)),
        "sv_id": np.array([f"{g}{k:02d}" for g, k in zip(rng.choice(list("GCR"), n),
                                                          rng.integers(1, 40, n))]),
        "value": np.where(rng.random(n) < 0.1, np.nan, rng.normal(size=n)),
        "flag": rng.random(n) < 0.5,
        "count": rng.integers(0, 9, n),
    })


def test_rows_and_order_match_pandas():
    rng = np.random.default_rng(1)
    c = _table(rng)
    df = c.frame()
    assert len(c) == 200 and c.columns == list(df.columns) and not c.empty
    mask = c["value"] > 0
    pd.testing.assert_frame_equal(c.where(mask).frame(), df[mask].reset_index(drop=True))
    pd.testing.assert_frame_equal(rows_where(df, mask), df[mask].reset_index(drop=True))
    pd.testing.assert_frame_equal(
        c.sorted_by("time_gps_s", "sv_id").frame(),
        df.sort_values(["time_gps_s", "sv_id"], kind="stable").reset_index(drop=True))
    both = Columns.concat([c.take([3, 1]), c.take([0])])
    assert both["count"].tolist() == c["count"][[3, 1, 0]].tolist()
    back = Columns.of(df)
    assert back.columns == c.columns and all(
        np.array_equal(back[k], c[k], equal_nan=k == "value") for k in c.columns)
    assert str_array(back["sv_id"]).dtype.kind == "U"


def test_a_column_of_another_length_is_refused():
    c = Columns({"a": np.zeros(3)})
    with pytest.raises(ValueError, match="column 'b' has 2 rows, the table 3"):
        c["b"] = np.zeros(2)
    c["g"] = "G"   # a scalar fills every row
    assert c["g"].tolist() == ["G"] * 3 and len(Columns()) == 0 and Columns().empty


def test_schema_checks_agree_with_the_dataframe_path():
    good = Columns({"time_gps_s": np.arange(3.0), "x_m": [1.0, 2, 3], "y_m": [0.0, 0, 0],
                    "z_m": [0.0, 0, 0], "n_sats": [5.0, 6.0, 7.0], "ok": [1, 0, 1]})
    out = S.WLS.validate(good, "here")
    assert isinstance(out, Columns)
    assert out["n_sats"].dtype == np.int64 and out["ok"].dtype == np.bool_
    pd.testing.assert_frame_equal(out.frame(), S.WLS.validate(good.frame(), "here"))
    for column, values in (("n_sats", [5.5, 6, 7]), ("ok", [0, 2, 1]),
                           ("x_m", np.array(["a", "b", "c"]))):
        bad = Columns({**{k: good[k] for k in good.columns}, column: values})
        with pytest.raises(SchemaError) as a:
            S.WLS.validate(bad, "here")
        with pytest.raises(SchemaError) as b:
            S.WLS.validate(bad.frame(), "here")
        assert str(a.value).split(":")[:2] == str(b.value).split(":")[:2]
    dup = Columns({**{k: good[k] for k in good.columns}, "time_gps_s": [0.0, 1.0, 0.0]})
    with pytest.raises(SchemaError, match=r"duplicate key \['time_gps_s'\] = \[0.0\]"):
        S.WLS.validate(dup)


def test_arrow_conversion_is_what_pandas_gives(tmp_path):
    """Same Arrow types, values and nulls (NaN and None are nulls) as pa.Table.from_pandas,
    and the written file reads back as the DataFrame written the pandas way."""
    rng = np.random.default_rng(2)
    c = _table(rng)
    c["name"] = np.array(["a", None, "ü", "bc"] * 50, dtype=object)
    mine = arrow_table(c)
    df = c.frame()
    df[["sv_id", "name"]] = df[["sv_id", "name"]].astype(object)   # as the schemas cast them
    ref = pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(None)
    assert mine.equals(ref)
    assert mine.column("value").null_count == int(np.isnan(c["value"]).sum())
    schema = S.TableSchema("t", (S.Column("time_gps_s", "float64"), S.Column("sv_id", "string")))
    write_table(c, tmp_path / "a.parquet", schema)
    write_table(c.frame(), tmp_path / "b.parquet", schema)
    pd.testing.assert_frame_equal(read_table(tmp_path / "a.parquet", schema),
                                  read_table(tmp_path / "b.parquet", schema))


def test_running_median_is_the_expanding_median():
    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 7, 500):
        h = rng.normal(size=n) * 100
        h[rng.random(n) < 0.2] = np.nan
        want = pd.Series(h).expanding().median().to_numpy()
        np.testing.assert_array_equal(running_median(h), want)


def test_nearest_time_is_merge_asof_nearest():
    rng = np.random.default_rng(4)
    t_w = np.sort(rng.choice(np.arange(0, 100, 0.5), 120, replace=False))
    t_q = np.sort(rng.uniform(-5, 105, 300))
    j = nearest_within(t_q, t_w, 0.1)
    m = pd.merge_asof(pd.DataFrame({"t": t_q}), pd.DataFrame({"tw": t_w, "j": np.arange(120)}),
                      left_on="t", right_on="tw", direction="nearest", tolerance=0.1)
    np.testing.assert_array_equal(j, m["j"].fillna(-1).astype(int).to_numpy())
    assert (nearest_within(t_q, np.zeros(0), 1.0) == -1).all()


def test_duplicate_keys_are_pandas_duplicated():
    rng = np.random.default_rng(5)
    n = 300
    tab = Columns({"sv_id": rng.choice(["G01", "G02", "C05"], n),
                   "toe": rng.integers(0, 5, n).astype(float),
                   "iode": np.where(rng.random(n) < 0.3, np.nan, rng.integers(0, 3, n))})
    for keep in ("first", False):
        want = tab.frame().duplicated(["sv_id", "toe", "iode"], keep=keep).to_numpy()
        np.testing.assert_array_equal(tab.duplicated(["sv_id", "toe", "iode"], keep=keep), want)
    assert not Columns({"t": np.arange(4.0)}).duplicated(["t"]).any()
    assert Columns({"t": [1.0]}).duplicated(["t"], keep=False).tolist() == [False]


def test_duplicate_keys_of_sorted_tables_and_string_order():
    """A table already in key order (as written tables are) skips the sort: the same flags
    as pandas, NaN keys included; short strings are ordered by packed code points, as numpy
    orders them."""
    rng = np.random.default_rng(6)
    n = 400
    tab = Columns({"time_gps_s": rng.integers(0, 30, n).astype(float),
                   "sv_id": rng.choice(["G01", "G1", "C05", "C5", "", "\u00e9", "E11"], n)})
    tab["time_gps_s"][:5] = np.nan
    for t in (tab.sorted_by("time_gps_s", "sv_id"), tab):
        for keep in ("first", False):
            want = t.frame().duplicated(["time_gps_s", "sv_id"], keep=keep).to_numpy()
            np.testing.assert_array_equal(t.duplicated(["time_gps_s", "sv_id"], keep=keep), want)
    df = tab.frame().sort_values(["sv_id", "time_gps_s"], kind="stable")
    got = tab.sorted_by("sv_id", "time_gps_s").frame()
    pd.testing.assert_frame_equal(got, df.reset_index(drop=True))
    assert tab.sorted_by("time_gps_s", "sv_id").duplicated(["time_gps_s", "sv_id"]).any()


def test_the_wls_gives_the_same_tables_for_both_kinds():
    """``solve_wls`` over Columns (the RINEX path) and over the DataFrame of the same
    observations: the same solutions and residuals, each table of the kind it was given."""
    drive = generate_drive(settings_for("synthetic_suburban", duration_s=60.0, seed=4))
    df = drive.observations.sample(frac=1.0, random_state=1)      # any row order
    w_df, o_df = solve_wls(df)
    w_c, o_c = solve_wls(Columns.of(df))
    assert isinstance(w_c, Columns) and isinstance(w_df, pd.DataFrame)
    pd.testing.assert_frame_equal(w_c.frame(), w_df)
    for k in ("time_gps_s", "residual_ls_m", "rss_ls_m", "pseudorange_m"):
        np.testing.assert_array_equal(o_c[k], o_df[k].to_numpy())
    assert o_c["sv_id"].tolist() == o_df["sv_id"].tolist()
    s = wls_summary(w_df, drive.ground_truth)
    assert s == wls_summary(w_c, Columns.of(drive.ground_truth)) and s["epochs"] > 50


@pytest.mark.parametrize("values", [
    np.array([3.0, np.nan, 1.0, 3.0, np.nan, -0.0, 0.0]), np.array([], dtype=float),
    np.array(["G02", "C01", "G02", "E11"]), np.array([5, 1, 5, 2, 1], dtype=np.int64),
    np.array([True, False, True])])
def test_distinct_is_numpy_unique(values):
    got, want = distinct(values), np.unique(values)
    assert got.dtype == want.dtype
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("values", [
    np.array(["G02", "C01", "G02", "E11", "G2", "C01", ""]), np.array(["G", "C", "G", "E"]),
    np.array(["C11", "G02", "G10"], dtype=object), np.array([], dtype=str),
    np.array(["\u00e9a", "ab", "\u4e2d", "ab"])])
def test_string_codes_are_those_of_np_unique(values):
    want, want_inv = np.unique(values.astype(str), return_inverse=True)
    got, got_inv = distinct_codes(values)
    assert got.tolist() == want.tolist()
    np.testing.assert_array_equal(got_inv, want_inv.ravel())


@pytest.mark.parametrize("values", [np.array([0.0, 0.0, 1.0, 2.5, 2.5]),
                                    np.array([2.0, 1.0, 2.0, np.nan, np.nan]),
                                    np.array([1.0, np.nan]), np.array([], dtype=float)])
def test_time_codes_are_those_of_np_unique(values):
    want, want_inv = np.unique(values, return_inverse=True)
    got, got_inv = distinct_codes(values)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_inv, want_inv.ravel())


def test_string_keys_order_and_compare_as_the_strings():
    ids = np.array(["G02", "C01", "G2", "", "E11", "G02", "R", "\u4e2dA"])
    keys = string_keys(ids)
    assert [ids[i] for i in np.argsort(keys, kind="stable")] == sorted(ids.tolist())
    assert ((keys[:, None] == keys[None, :]) == (ids[:, None] == ids[None, :])).all()
    assert string_keys(np.array(["G012"])) is None
