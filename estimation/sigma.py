"""A-priori pseudorange standard deviation."""

from __future__ import annotations

import numpy as np
import pandas as pd

#: sigma^2 = A + B * 10^(-C/N0 / 10), m^2: fitted to TST's median |error| per C/N0 bin.
SIGMA_FLOOR_M2 = 1.0
SIGMA_CN0_COEF_M2 = 5.6e4


def _cn0_model_sigma(cn0_dbhz, floor: float, coef: float) -> np.ndarray:
    """sqrt(floor + coef * 10^(-C/N0 / 10)); NaN C/N0 gets the 20 dB-Hz value."""
    cn0 = np.asarray(cn0_dbhz, dtype=np.float64)
    cn0 = np.where(np.isfinite(cn0), cn0, 20.0)
    return np.sqrt(floor + coef * 10.0 ** (-cn0 / 10.0))


def sigma_from_cn0(cn0_dbhz) -> np.ndarray:
    """A-priori pseudorange std (m) from C/N0 (dB-Hz); NaN C/N0 gets the 20 dB-Hz value."""
    return _cn0_model_sigma(cn0_dbhz, SIGMA_FLOOR_M2, SIGMA_CN0_COEF_M2)


#: sigma^2 = A + B * 10^(-C/N0 / 10), (m/s)^2, of a Doppler range rate: fitted to TST 2019's
#: spread (per-epoch centred MAD) per C/N0 bin, 0.14 m/s at 40-45 dB-Hz, 0.34 at 25-30,
#: about 1 below 25 (docs/localizer.md, "Doppler")
RATE_SIGMA_FLOOR_M2PS2 = 0.02
RATE_SIGMA_CN0_COEF_M2PS2 = 55.0


def range_rate_sigma_from_cn0(cn0_dbhz) -> np.ndarray:
    """A-priori range-rate std (m/s) from C/N0 (dB-Hz); NaN C/N0 gets the 20 dB-Hz value."""
    return _cn0_model_sigma(cn0_dbhz, RATE_SIGMA_FLOOR_M2PS2, RATE_SIGMA_CN0_COEF_M2PS2)


def pseudorange_sigma(observations: pd.DataFrame, use_source_variance: bool = True
                      ) -> np.ndarray:
    """A-priori std (m) for each row: with ``use_source_variance``, sqrt(pr_var_m2) where the
    source gives a finite positive variance, else the C/N0 model; multiplied by the optional
    ``sigma_scale`` column."""
    sigma = sigma_from_cn0(observations["cn0_dbhz"].to_numpy())
    if use_source_variance and "pr_var_m2" in observations.columns:
        var = observations["pr_var_m2"].to_numpy(dtype=np.float64)
        given = np.isfinite(var) & (var > 0)
        sigma = np.where(given, np.sqrt(np.where(given, var, 1.0)), sigma)
    if "sigma_scale" in observations.columns:
        scale = observations["sigma_scale"].to_numpy(dtype=np.float64)
        sigma = sigma * np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    return sigma
