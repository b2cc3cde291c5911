"""The localizer split into problem and solvers gives the figures of the single-class
localizer it replaced, on the real UrbanNav TST drive (GPS + BeiDou, 495 epochs).

Reference values: mean 2-D error (m) measured with the localizer before the split (batch LM
and the fixed-lag smoother of 8 epochs, then the online default), same loading and scoring;
one online value re-measured since (below).
"""

from __future__ import annotations

import pandas as pd
import pytest

from gnss_outliers.estimation.evaluation import summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.ingest import IngestSettings
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers import reader_spec

# (batch, online); cauchy_90 online was 6.1240 before online runs became causal (start
# positions, start velocities and clocks from the epochs up to each one, issue 24)
BEFORE = {"gaussian": (7.3031, 6.7128), "cauchy_90": (5.0490, 5.8894)}
TOL_M = 0.05


@pytest.fixture(scope="module")
def tst(tst_dir):
    files = {"obs": tst_dir / "COM3_190428_124409.obs",
             "nav": [tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"],
             "ground_truth": tst_dir / "groundTruth_TST.csv"}
    r = reader_spec("rinex").load()(files, {}, IngestSettings(
        preprocess=PreprocessSettings(constellations=("G", "C")))).frames()
    gt, obs = r.ground_truth, r.observations
    obs = obs[obs["time_gps_s"].between(gt["time_gps_s"].min() - 5, gt["time_gps_s"].max() + 5)]
    return obs, gt, r.wls


@pytest.mark.real_data
@pytest.mark.parametrize("variant", sorted(BEFORE))
def test_split_localizer_reproduces_the_tst_figures(tst, variant):
    obs, gt, wls = tst
    # the settings of the localizer it replaced (its defaults then)
    settings = LocalizerSettings(use_odometry=False, online_solver="fixed_lag",
                                 fixed_lag_epochs=8, clock_bias_q_m2ps=1.0,
                                 clock_drift_q_m2ps3=1.0)
    loc = Localizer(make_noise(variant), settings)
    s = summarize(pd.concat([loc.run_batch(obs, None, wls), loc.run_online(obs, None, wls)]),
                  gt)["overall"]
    batch, online = BEFORE[variant]
    assert s["err2d_mean_m"] == pytest.approx(batch, abs=TOL_M)
    assert s["online_err2d_mean_m"] == pytest.approx(online, abs=TOL_M)
