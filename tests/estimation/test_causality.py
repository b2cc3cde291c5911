"""Online means causal: an online estimate of epoch k reads nothing after k.

Each drive is cut at several epochs -- the real TST 2019 RINEX file (its epochs after the cut
removed before the preprocessing, so the elevation gate, the first WLS and the geometry are
under test too) and a generated drive with odometry at 10 Hz, offset from the GNSS epochs --
and every online estimate up to the cut must equal the whole drive's to 1 mm, for every
registered noise variant and online solver. A short stretch of each drive keeps the suite
quick (about 1 s per case).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gnss_outliers.estimation import registry
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise
from gnss_outliers.features.ingest import IngestSettings, ingest_rinex
from gnss_outliers.features.preprocess import PreprocessSettings
from gnss_outliers.features.readers.rinex_nav import read_rinex_nav
from gnss_outliers.features.readers.rinex_obs import RinexObs, read_rinex_obs
from gnss_outliers.features.synthetic.drive import generate_drive, settings_for
from gnss_outliers.features.wls import solve_wls

TOL_M = 1e-3
#: epochs of each stretch, and the cut points as fractions of it (the mixtures' first fits
#: come after about 12 s)
N_EPOCHS = 24
TST_CUTS = (0.3, 0.8)
GENERATED_CUTS = (0.6,)
#: the TST stretch starts this long after the file's first epoch: 15 of its epochs have no
#: WLS fix (a start position must not be interpolated towards a later one)
TST_START_S = 385.0
XYZ = ["x_m", "y_m", "z_m"]
CASES = [(solver, variant) for solver in registry.SOLVER_NAMES
         for variant in registry.VARIANT_NAMES]


def _cut_rinex(raw: RinexObs, t0: float, t1: float) -> RinexObs:
    t = raw.table["time_gps_s"]
    return RinexObs(raw.table[(t >= t0) & (t <= t1)].reset_index(drop=True), raw.header,
                    raw.report, raw.path)


@pytest.fixture(scope="module")
def tst_drive(tst_dir):
    """The TST stretch ingested whole and cut: {t_cut or None: (observations, wls)}."""
    raw = read_rinex_obs(tst_dir / "COM3_190428_124409.obs", ("G", "C"))
    nav = read_rinex_nav([tst_dir / "hksc1180.19n", tst_dir / "hksc1180.19b"])
    times = np.unique(raw.table["time_gps_s"].to_numpy())
    sel = times[times >= times[0] + TST_START_S][:N_EPOCHS]
    st = IngestSettings(preprocess=PreprocessSettings(constellations=("G", "C")))
    out = {}
    for t_cut in (None, *(sel[int(f * len(sel))] for f in TST_CUTS)):
        r = ingest_rinex(_cut_rinex(raw, sel[0], sel[-1] if t_cut is None else t_cut), nav,
                         None, None, st).frames()
        out[t_cut] = (r.observations, None, r.wls)
    return out


@pytest.fixture(scope="module")
def generated_drive():
    """A generated suburban stretch with its odometry resampled to 10 Hz, 0.05 s off the
    GNSS epochs (an epoch must not read the odometry sample after it), cut the same way."""
    d = generate_drive(settings_for("synthetic_suburban", duration_s=N_EPOCHS, seed=3))
    od = d.odometry
    t_od = np.arange(od["time_gps_s"].iloc[0] + 0.05, od["time_gps_s"].iloc[-1], 0.1)
    odo = pd.DataFrame({"time_gps_s": t_od, **{
        c: np.interp(t_od, od["time_gps_s"], od[c]) for c in od.columns if c != "time_gps_s"}})
    obs = d.observations
    times = np.unique(obs["time_gps_s"].to_numpy())
    out = {}
    for t_cut in (None, *(times[int(f * len(times))] for f in GENERATED_CUTS)):
        o = obs if t_cut is None else obs[obs["time_gps_s"] <= t_cut]
        od_cut = odo if t_cut is None else odo[odo["time_gps_s"] <= t_cut]
        wls, o = solve_wls(o)
        out[t_cut] = (o, od_cut.reset_index(drop=True), wls)
    return out


def _assert_causal(drive: dict, solver: str, variant: str) -> None:
    settings = LocalizerSettings(online_solver=solver)
    obs, odo, wls = drive[None]
    full = Localizer(make_noise(variant), settings).run_online(obs, odo, wls)
    for t_cut, (o, od, w) in drive.items():
        if t_cut is None:
            continue
        part = Localizer(make_noise(variant), settings).run_online(o, od, w)
        before = full[full["time_gps_s"] <= t_cut]
        assert len(part) == len(before), (t_cut, len(part), len(before))
        diff = np.abs(part[XYZ].to_numpy() - before[XYZ].to_numpy()).max(axis=1)
        bad = np.flatnonzero(diff > TOL_M)
        assert not bad.size, (f"{variant}/{solver} cut at epoch {len(part) - 1}: {bad.size} "
                              f"earlier estimates moved, first at epoch {bad[0]} by "
                              f"{diff[bad[0]]:.4f} m")
        assert (part["status"].to_numpy() == before["status"].to_numpy()).all()


@pytest.mark.real_data
def test_the_tst_ingest_is_causal(tst_drive):
    """Preprocessing (elevation gate, first WLS, geometry, corrections) and the WLS of every
    epoch up to a cut equal the whole stretch's."""
    obs, _, wls = tst_drive[None]
    cols = ["x_sv_m", "clock_sv_m", "el_deg", "az_deg", "iono_m", "tropo_m", "residual_ls_m"]
    for t_cut, (o, _, w) in tst_drive.items():
        if t_cut is None:
            continue
        a = obs[obs["time_gps_s"] <= t_cut].reset_index(drop=True)
        assert (o["sv_id"].to_numpy() == a["sv_id"].to_numpy()).all()
        np.testing.assert_allclose(o[cols].to_numpy(), a[cols].to_numpy(), atol=1e-6)
        wa = wls[wls["time_gps_s"] <= t_cut].reset_index(drop=True)
        assert (w["ok"].to_numpy() == wa["ok"].to_numpy()).all()
        np.testing.assert_allclose(w[XYZ].to_numpy(), wa[XYZ].to_numpy(), atol=1e-4)


@pytest.mark.real_data
@pytest.mark.parametrize("solver,variant", CASES)
def test_online_estimates_on_tst_ignore_the_future(tst_drive, solver, variant):
    _assert_causal(tst_drive, solver, variant)


@pytest.mark.parametrize("solver,variant", CASES)
def test_online_estimates_on_a_generated_drive_ignore_the_future(generated_drive, solver,
                                                                 variant):
    _assert_causal(generated_drive, solver, variant)
