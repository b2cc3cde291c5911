"""Declared schemas of every table that flows between stages (columns, dtypes, units).

Conventions shared by all rooms:

- ``time_gps_s``: receiver epoch as continuous GPS time, seconds since 1980-01-06 00:00 GPST
  (float64; no leap seconds). Datasets with relative time (libRSF) are anchored to GPS time
  in the catalog.
- ``sv_id``: constellation letter + two-digit PRN, RINEX style (``G05``, ``C14``, ``E11``,
  ``R07``, ``J02``); ``gnss`` is the letter alone.
- Satellite positions ``x_sv_m, y_sv_m, z_sv_m`` are ECEF at *signal transmission time*, in
  the ECEF frame of that instant (Earth rotation during flight is *not* applied): the model
  adds the Sagnac term, as GTSAM's ``PseudorangeFactor`` does.
- Pseudorange model: ``pseudorange_m = |p_sv - p| + sagnac + c*dt_rx[gnss] - clock_sv_m
  + iono_m + tropo_m + error``; ``clock_sv_m`` is c times the satellite clock offset
  (polynomial + relativistic - group delay). Files whose pseudoranges come corrected
  (libRSF) carry zeros in ``clock_sv_m``, ``iono_m`` and ``tropo_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .columns import Columns, distinct
from .errors import SchemaError
from .lazy import lazy_module

pd = lazy_module("pandas")

SCHEMA_VERSION = 1

_DTYPES = {
    "float64": np.float64,
    "int64": np.int64,
    "int8": np.int8,
    "bool": np.bool_,
    "string": object,
}


@dataclass(frozen=True)
class Column:
    """One column: name, dtype (float64/int64/int8/bool/string), unit, required or optional."""

    name: str
    dtype: str
    unit: str = ""
    required: bool = True
    doc: str = ""


@dataclass(frozen=True)
class TableSchema:
    """A named, versioned list of columns; ``validate`` checks and coerces a DataFrame."""

    name: str
    columns: tuple[Column, ...]
    keys: tuple[str, ...] = ()
    version: int = SCHEMA_VERSION
    extra_allowed: bool = True
    _by_name: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_name", {c.name: c for c in self.columns})

    @property
    def required(self) -> list[str]:
        return [c.name for c in self.columns if c.required]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column:
        return self._by_name[name]

    def validate(self, df, where: str = ""):
        """Return ``df`` (a DataFrame or a :class:`~.columns.Columns`, returned as the same
        kind) with declared columns cast to their dtypes; raise SchemaError naming the table,
        the column and ``where`` (a file or stage) on any mismatch."""
        ctx = f" ({where})" if where else ""
        missing = [c for c in self.required if c not in df.columns]
        if missing:
            raise SchemaError(f"table '{self.name}'{ctx}: missing required column(s) {missing}")
        if not self.extra_allowed:
            extra = [c for c in df.columns if c not in self._by_name]
            if extra:
                raise SchemaError(f"table '{self.name}'{ctx}: unexpected column(s) {extra}")
        if isinstance(df, Columns):
            return self._validate_columns(df, ctx)
        out = df.copy(deep=False)
        for col in self.columns:
            if col.name not in out.columns:
                continue
            s = out[col.name]
            try:
                if col.dtype == "string":
                    if not (pd.api.types.is_object_dtype(s) or pd.api.types.is_string_dtype(s)):
                        raise TypeError(f"dtype {s.dtype} is not a string type")
                    out[col.name] = s.astype(object)
                elif col.dtype == "bool":
                    if s.isna().any():
                        raise TypeError("contains missing values")
                    if not pd.api.types.is_bool_dtype(s):
                        vals = set(pd.unique(s))
                        if not vals <= {0, 1, True, False}:
                            raise TypeError(f"values {sorted(map(str, vals))[:5]} are not boolean")
                    out[col.name] = s.astype(bool)
                elif col.dtype.startswith("int"):
                    if not pd.api.types.is_integer_dtype(s) and not pd.api.types.is_bool_dtype(s):
                        if not pd.api.types.is_numeric_dtype(s) or not np.all(np.mod(s, 1) == 0):
                            raise TypeError(f"dtype {s.dtype} is not integer")
                    out[col.name] = s.astype(_DTYPES[col.dtype])
                else:
                    if not pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s):
                        raise TypeError(f"dtype {s.dtype} is not numeric")
                    out[col.name] = s.astype(np.float64)
            except (TypeError, ValueError) as exc:
                raise SchemaError(
                    f"table '{self.name}'{ctx}: column '{col.name}' ({col.unit or 'no unit'}) "
                    f"must be {col.dtype}: {exc}") from None
        if self.keys and len(out) and out.duplicated(list(self.keys)).any():
            dup = out[out.duplicated(list(self.keys), keep=False)].head(1)
            raise SchemaError(f"table '{self.name}'{ctx}: duplicate key {list(self.keys)} = "
                              f"{dup[list(self.keys)].iloc[0].tolist()}")
        return out

    def _validate_columns(self, cols: Columns, ctx: str) -> Columns:
        """:meth:`validate` on Columns: the same checks and casts, in numpy alone (a column
        already of its dtype is passed on, not copied, as strings and booleans are)."""
        out = Columns({k: cols[k] for k in cols.columns}, len(cols))
        for col in self.columns:
            if col.name not in out:
                continue
            a = out[col.name]
            try:
                out[col.name] = _cast(a, col.dtype)
            except (TypeError, ValueError) as exc:
                raise SchemaError(
                    f"table '{self.name}'{ctx}: column '{col.name}' ({col.unit or 'no unit'}) "
                    f"must be {col.dtype}: {exc}") from None
        if self.keys and len(out):
            dup = out.duplicated(self.keys, keep=False)
            if dup.any():
                row = int(np.flatnonzero(dup)[0])
                value = [v.item() if isinstance(v, np.generic) else v
                         for v in (out[k][row] for k in self.keys)]
                raise SchemaError(f"table '{self.name}'{ctx}: duplicate key {list(self.keys)} = "
                                  f"{value}")
        return out


def _cast(a: np.ndarray, dtype: str) -> np.ndarray:
    """Column ``a`` as schema dtype ``dtype`` (``a`` itself when it is one); TypeError saying
    why it is not one."""
    kind = a.dtype.kind
    if dtype == "string":
        if kind not in "OU":
            raise TypeError(f"dtype {a.dtype} is not a string type")
        return a
    if dtype == "bool":
        if kind == "b":
            return a
        if kind == "f" and np.isnan(a).any() or kind == "O" and any(v is None for v in a):
            raise TypeError("contains missing values")
        vals = set(distinct(a).tolist()) if kind in "iuf" else set(a.tolist())
        if not vals <= {0, 1, True, False}:
            raise TypeError(f"values {sorted(map(str, vals))[:5]} are not boolean")
        return a.astype(bool)
    if dtype.startswith("int"):
        if kind not in "iub":
            if kind != "f" or not np.all(np.mod(a, 1) == 0):
                raise TypeError(f"dtype {a.dtype} is not integer")
        return a.astype(_DTYPES[dtype], copy=False)
    if kind not in "iuf":
        raise TypeError(f"dtype {a.dtype} is not numeric")
    return a.astype(np.float64, copy=False)


def _c(name, dtype, unit="", required=True, doc=""):
    return Column(name, dtype, unit, required, doc)


OBSERVATIONS = TableSchema(
    "observations",
    (
        _c("time_gps_s", "float64", "s", doc="receiver epoch, continuous GPS time"),
        _c("sv_id", "string", doc="e.g. G05, C14"),
        _c("gnss", "string", doc="constellation letter G/R/E/C/J"),
        _c("pseudorange_m", "float64", "m"),
        _c("cn0_dbhz", "float64", "dB-Hz"),
        _c("doppler_hz", "float64", "Hz", required=False),
        _c("pr_var_m2", "float64", "m^2", required=False, doc="variance given by the source"),
        _c("x_sv_m", "float64", "m"),
        _c("y_sv_m", "float64", "m"),
        _c("z_sv_m", "float64", "m"),
        _c("clock_sv_m", "float64", "m", doc="c * satellite clock offset (subtracted)"),
        _c("iono_m", "float64", "m"),
        _c("tropo_m", "float64", "m"),
        _c("el_deg", "float64", "deg"),
        _c("az_deg", "float64", "deg", doc="from north, clockwise"),
        _c("freq_hz", "float64", "Hz", required=False, doc="carrier of the tracked signal"),
        _c("nlos", "int8", required=False, doc="given label: 1 NLOS, 0 LOS, -1 unknown"),
        _c("true_nlos", "bool", required=False, doc="synthetic truth"),
        _c("true_pr_error_m", "float64", "m", required=False, doc="synthetic truth"),
        _c("residual_ls_m", "float64", "m", required=False, doc="per-epoch WLS residual"),
        _c("rss_ls_m", "float64", "m", required=False, doc="windowed root-sum-square residual"),
    ),
    keys=("time_gps_s", "sv_id"),
)

GROUND_TRUTH = TableSchema(
    "ground_truth",
    (
        _c("time_gps_s", "float64", "s"),
        _c("x_m", "float64", "m", doc="ECEF"),
        _c("y_m", "float64", "m"),
        _c("z_m", "float64", "m"),
        _c("vx_mps", "float64", "m/s", required=False),
        _c("vy_mps", "float64", "m/s", required=False),
        _c("vz_mps", "float64", "m/s", required=False),
    ),
    keys=("time_gps_s",),
)

ODOMETRY = TableSchema(
    "odometry",
    (
        _c("time_gps_s", "float64", "s"),
        _c("v_fwd_mps", "float64", "m/s", doc="body forward speed"),
        _c("yaw_rate_radps", "float64", "rad/s", doc="turn rate about body up axis"),
        _c("var_v_fwd_m2ps2", "float64", "m^2/s^2"),
        _c("var_yaw_rate_rad2ps2", "float64", "rad^2/s^2"),
    ),
    keys=("time_gps_s",),
)

WLS = TableSchema(
    "wls",
    (
        _c("time_gps_s", "float64", "s"),
        _c("x_m", "float64", "m"),
        _c("y_m", "float64", "m"),
        _c("z_m", "float64", "m"),
        _c("n_sats", "int64"),
        _c("ok", "bool", doc="False when too few satellites or no convergence"),
    ),
    keys=("time_gps_s",),
)

REFERENCE = TableSchema(
    "reference",
    (
        _c("time_gps_s", "float64", "s"),
        _c("x_m", "float64", "m"),
        _c("y_m", "float64", "m"),
        _c("z_m", "float64", "m"),
        _c("vx_mps", "float64", "m/s"),
        _c("vy_mps", "float64", "m/s"),
        _c("vz_mps", "float64", "m/s"),
        _c("clock_drift_mps", "float64", "m/s"),
        # plus one ``clock_<G|C|E|R|J>_m`` column per constellation present (receiver bias, m)
        _c("mode", "string", doc="'ground_truth_priors' or 'multi_sensor_fgo'"),
    ),
    keys=("time_gps_s",),
)

LABELS = TableSchema(
    "labels",
    (
        _c("time_gps_s", "float64", "s"),
        _c("sv_id", "string"),
        _c("pr_error_m", "float64", "m", doc="measured minus modelled from the reference"),
        _c("is_nlos", "bool"),
        _c("label_rule", "string", doc="'dataset', 'synthetic_truth' or 'threshold_<X>m'"),
    ),
    keys=("time_gps_s", "sv_id"),
)

FEATURE_NAMES = ("el_deg", "az_deg", "cn0_dbhz", "residual_ls_m", "rss_ls_m")

FEATURES = TableSchema(
    "features",
    (
        _c("time_gps_s", "float64", "s"),
        _c("sv_id", "string"),
        _c("gnss", "string"),
        _c("el_deg", "float64", "deg"),
        _c("az_deg", "float64", "deg"),
        _c("cn0_dbhz", "float64", "dB-Hz"),
        _c("residual_ls_m", "float64", "m"),
        _c("rss_ls_m", "float64", "m"),
        _c("pr_error_m", "float64", "m"),
        _c("is_nlos", "bool"),
        _c("label_rule", "string"),
        _c("dataset", "string"),
        _c("sequence", "string"),
        _c("receiver", "string", required=False, doc="the dataset's receiver (catalog)"),
        _c("place", "string", required=False, doc="the dataset's place (catalog)"),
        _c("city", "string", required=False, doc="the dataset's city (catalog)"),
        _c("drive", "string", required=False,
           doc="the recording the dataset belongs to (catalog; siblings share it)"),
        _c("true_nlos", "bool", required=False),
        _c("true_pr_error_m", "float64", "m", required=False),
        _c("nlos_given", "int8", required=False, doc="dataset's own label, -1 unknown"),
        # receiver-invariant causal features (features/invariant.py)
        _c("cn0_rel_dbhz", "float64", "dB-Hz", required=False,
           doc="C/N0 minus the receiver's LOS envelope at the elevation"),
        _c("residual_z", "float64", required=False, doc="residual / the epoch's robust spread"),
        _c("rss_z", "float64", required=False, doc="windowed RSS / the epoch's robust spread"),
        _c("cn0_change_dbhz", "float64", "dB-Hz", required=False,
           doc="C/N0 minus the track's recent level"),
        _c("residual_change_z", "float64", required=False,
           doc="residual_z minus the track's recent level"),
        _c("track_age_s", "float64", "s", required=False, doc="since the track started"),
        _c("sats_in_view_frac", "float64", required=False,
           doc="satellites in view / the receiver's recent most"),
        _c("across_track", "float64", required=False,
           doc="|sin(azimuth - direction of travel)|, 0.5 unknown"),
        _c("code_doppler_mps", "float64", "m/s", required=False,
           doc="pseudorange rate minus Doppler range rate, less the epoch median"),
    ),
    # two receivers on one vehicle see the same satellite at the same time: a pooled table
    # is keyed by its dataset too
    keys=("dataset", "time_gps_s", "sv_id"),
)

PREDICTIONS = TableSchema(
    "predictions",
    (
        _c("time_gps_s", "float64", "s"),
        _c("sv_id", "string"),
        _c("p_nlos", "float64", doc="probability of NLOS in [0, 1]"),
        _c("pr_error_pred_m", "float64", "m"),
        _c("model_id", "string"),
    ),
    keys=("time_gps_s", "sv_id"),
)

TRAJECTORY = TableSchema(
    "trajectory",
    (
        _c("time_gps_s", "float64", "s"),
        _c("x_m", "float64", "m", doc="ECEF, WGS 84"),
        _c("y_m", "float64", "m", doc="ECEF, WGS 84"),
        _c("z_m", "float64", "m", doc="ECEF, WGS 84"),
        _c("lat_deg", "float64", "deg", required=False, doc="WGS 84 geodetic latitude"),
        _c("lon_deg", "float64", "deg", required=False, doc="WGS 84 geodetic longitude"),
        _c("height_m", "float64", "m", required=False, doc="height above the WGS 84 ellipsoid"),
        _c("err2d_m", "float64", "m", required=False, doc="against ground truth, NaN if none"),
        _c("solve_ms", "float64", "ms", required=False),
        _c("mode", "string", doc="'batch' or 'online'"),
        _c("variant", "string"),
        _c("n_sats", "int64", required=False),
        _c("status", "string", required=False, doc="'ok', 'bridged', 'diverged', ..."),
    ),
    keys=("time_gps_s", "mode"),
)

ALL_SCHEMAS = {s.name: s for s in (OBSERVATIONS, GROUND_TRUTH, ODOMETRY, WLS, REFERENCE, LABELS,
                                   FEATURES, PREDICTIONS, TRAJECTORY)}
