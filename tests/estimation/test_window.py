"""Sliding-window online solver: accuracy, agreement with a batch solve of the window,
outages, faults, adaptive models, and the real Berlin drive."""

from __future__ import annotations

import numpy as np
import pytest
from _synth import make_scenario
from test_localizer import Gaussian, Tukey, TwoHypotheses, _check

from gnss_outliers.estimation.evaluation import add_errors, summarize
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings
from gnss_outliers.estimation.variants import make_noise


def _window(**kw) -> LocalizerSettings:
    return LocalizerSettings(**{"online_solver": "window", **kw})


@pytest.mark.parametrize("use_odo", [False, True])
def test_gaussian_window_accuracy(use_odo):
    sc = make_scenario(seed=5, n_epochs=100, jump_at=40)
    od = sc["odometry"] if use_odo else None
    loc = Localizer(Gaussian(), _window(use_odometry=use_odo, window_s=20.0))
    to = loc.run_online(sc["observations"], od, sc["wls"])
    _check(to, "online", 100)
    s = summarize(to, sc["ground_truth"])["overall"]
    assert s["online_err2d_mean_m"] < 1.5
    assert s["online_smoothed_err2d_mean_m"] < 1.0
    assert s["online_diverged_epochs"] == 0 and loc.last_cpu_ms.shape == (100,)


def test_last_window_estimate_matches_the_batch_solution():
    """Dropped epochs leave a marginal prior, so (Gaussian, converged) the online estimate of
    the last epoch is the batch solution of all observations up to it, not of the window's."""
    sc = make_scenario(seed=12, n_epochs=80)
    obs, od, wls = sc["observations"], sc["odometry"], sc["wls"]
    settings = _window(window_s=15.0, window_iterations=4, innovation_gate_m=None)
    to = Localizer(Gaussian(), settings).run_online(obs, od, wls)
    tb = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=None)).run_batch(obs, od, wls)
    t_end = obs["time_gps_s"].max()
    tw = Localizer(Gaussian(), LocalizerSettings(innovation_gate_m=None)).run_batch(
        obs[obs["time_gps_s"] >= t_end - 15.0], od, wls)
    xyz = ["x_m", "y_m", "z_m"]
    last = to[xyz].to_numpy()[-1]
    # (the batch's LM stops at its relative tolerance, and the marginal priors keep the
    # linearisation point of their epochs' last step: 1.8 cm with the loose clock of the
    # old defaults, 8.6 cm with the default clock, whose tight random walk links more epochs)
    assert np.linalg.norm(last - tb[xyz].to_numpy()[-1]) < 0.1
    assert np.linalg.norm(last - tw[xyz].to_numpy()[-1]) > 0.2


def test_window_bridges_an_outage_and_survives_faults():
    sc = make_scenario(seed=6, n_epochs=150)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    obs["exclude"] = ((t >= 40) & (t < 100)) & ~obs["sv_id"].isin(["G01", "G02"])
    obs.loc[(t >= 70) & (t < 100), "exclude"] = True
    obs.loc[(t >= 120) & (t < 125) & (obs["sv_id"] == "C02"), "pseudorange_m"] += 1.0e4
    wls = sc["wls"].copy()
    tw = wls["time_gps_s"] - wls["time_gps_s"].min()
    wls.loc[(tw >= 40) & (tw < 100), "ok"] = False
    loc = Localizer(Gaussian(), _window())
    tr = loc.run_online(obs, sc["odometry"], wls)
    _check(tr, "online", 150)
    assert (tr["status"] == "bridged").sum() == 60
    assert len([e for e in loc.events if e["event"] == "fault"]) == 5
    assert add_errors(tr, sc["ground_truth"])["err2d_m"].max() < 15.0


def test_window_survives_epochs_with_every_weight_zero():
    sc = make_scenario(seed=8, n_epochs=60)
    obs = sc["observations"].copy()
    t = obs["time_gps_s"] - obs["time_gps_s"].min()
    obs.loc[(t >= 20) & (t < 25), "pseudorange_m"] += 400.0
    tr = Localizer(Tukey(), _window()).run_online(obs, None, sc["wls"])
    _check(tr, "online", 60)
    assert add_errors(tr, sc["ground_truth"])["err2d_m"].max() < 10.0


def test_window_with_an_adaptive_model_observes_every_epoch():
    sc = make_scenario(seed=9, n_epochs=50)
    obs = sc["observations"].copy()
    bad = obs["sv_id"].isin(["G04"]) & (obs["time_gps_s"] > obs["time_gps_s"].min() + 10)
    obs.loc[bad, "pseudorange_m"] += 50.0
    noise = TwoHypotheses()
    to = Localizer(noise, _window()).run_online(obs, sc["odometry"], sc["wls"])
    assert noise.observed == 50
    assert add_errors(to, sc["ground_truth"])["err2d_m"].iloc[15:].mean() < 1.5


def test_unknown_online_solver_is_refused():
    with pytest.raises(ValueError, match="online_solver"):
        LocalizerSettings(online_solver="kalman")
    with pytest.raises(ValueError, match="window_s"):
        LocalizerSettings(online_solver="window", window_s=0.0)


@pytest.mark.real_data
def test_berlin_window_keeps_an_aggressive_kernel_locked(berlin_dir):
    """First 100 s of smartLoc Berlin, one-sided Cauchy 50 %: the fixed-lag smoother loses
    the satellites to the kernel under NLOS (about 31 m), the re-solved window does not
    (about 10 m)."""
    from gnss_outliers.estimation.variants import make_noise
    from gnss_outliers.features.readers.librsf import read_librsf_gt, read_librsf_input
    from gnss_outliers.features.wls import solve_wls

    t0 = 1900 * 604800 + 126641.7  # libRSF t = 0 (configs/datasets.yaml)
    folder = berlin_dir / "librsf"
    obs, odo = read_librsf_input(folder / "Berlin_Potsdamer_Platz_Input.txt", t0)
    gt = read_librsf_gt(folder / "Berlin_Potsdamer_Platz_GT.txt", t0)
    g0 = gt["time_gps_s"].min()
    obs = obs[obs["time_gps_s"].between(g0, g0 + 100.0)]
    wls, obs = solve_wls(obs)
    err = {}
    for solver in ("fixed_lag", "window"):
        loc = Localizer(make_noise("lcauchy_50"), LocalizerSettings(online_solver=solver))
        tr = loc.run_online(obs, odo, wls)
        err[solver] = summarize(tr, gt)["overall"]["online_err2d_mean_m"]
    assert err["window"] < 12.0
    assert err["window"] < 0.6 * err["fixed_lag"]


# --------------------------------------------------------------------------- numpy vs GTSAM

def _problem(noise, **kw):
    from gnss_outliers.estimation.problem import LocalizationProblem

    sc = make_scenario(seed=14, n_epochs=30, jump_at=12)
    settings = LocalizerSettings(**kw)
    return sc, LocalizationProblem.build(sc["observations"], sc["odometry"], sc["wls"], noise,
                                         settings)


def _perturbed(p, k, rng):
    st = p.wls_state(k)
    st.x = st.x + rng.normal(0, 2.0, 3)
    st.v = st.v + rng.normal(0, 0.5, 3)
    st.clocks_m = {g: c + rng.normal(0, 3.0) for g, c in st.clocks_m.items()}
    st.drift_mps += rng.normal(0, 0.3)
    return st


def _gtsam_system(p, factors, sts, ks):
    """(A^T A, A^T b) of GTSAM's linearisation, in the window's state units (clocks and
    drift in metres, GTSAM's in seconds) and layout [x, v, drift, clocks] per epoch."""
    import gtsam

    from gnss_outliers.estimation import graph as G
    from gnss_outliers.features.constants import C_MPS

    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    used = set(g.keys())
    values = gtsam.Values()
    order = gtsam.Ordering()
    scale, index = [], []
    for j, (k, st) in enumerate(zip(ks, sts)):
        p.insert_values(values, k, st)
        at = j * (7 + len(p.gnss))
        layout = [(G.X(k), 3, 1.0, at), (G.V(k), 3, 1.0, at + 3), (G.D(k), 1, C_MPS, at + 6)]
        layout += [(G.B(gg, k), 1, C_MPS, at + 7 + i) for i, gg in enumerate(p.gnss)]
        for key, dim, s, pos in layout:
            if key in used:
                order.push_back(key)
                scale += [s] * dim
                index += list(range(pos, pos + dim))
    A, b = g.linearize(values).jacobian(order)
    A = A / np.array(scale)[None, :]
    return A.T @ A, A.T @ b, np.array(index)


@pytest.mark.parametrize("k", [5, 12])  # a plain link, and the clock reset
def test_numpy_link_matches_gtsam_transition_factors(k):
    """Motion, clock (with reset and inter-system bias), odometry (distance, split heading,
    up velocity) and the unary up-velocity factor: the window's normal equations of a link
    equal GTSAM's linearisation of the same factors, at a perturbed state."""
    from gnss_outliers.estimation import graph as G
    from gnss_outliers.estimation import window as W

    noise = Gaussian()
    sc, p = _problem(noise, odometry_noise=G.OdometryNoise(split_heading=True))
    assert (k == 12) == (p.jump_into(k) is not None)
    rng = np.random.default_rng(k)
    sts = [_perturbed(p, k - 1, rng), _perturbed(p, k, rng)]
    direction = sts[1].v
    factors = p.transition_factors(k - 1, k, p.jump_into(k), direction) + p.unary_factors(k)
    H_g, r_g, idx = _gtsam_system(p, factors, sts, [k - 1, k])
    assert len(idx) == 2 * (7 + len(p.gnss))
    w = W.Window(p)
    link = W.link_factors(p, w.lay, k, p.jump_into(k), direction)
    assert link.distance is not None
    w.S = np.vstack([w.lay.pack(st) for st in sts])
    w.L, w.l = np.stack([np.zeros_like(link.L), link.L]), np.vstack([np.zeros_like(link.l), link.l])
    w.dist = np.array([[np.nan, np.nan], link.distance])
    H, r = w._link_terms(1, 2)
    np.testing.assert_allclose(H[0], H_g, rtol=1e-6, atol=1e-6 * np.abs(H_g).max())
    np.testing.assert_allclose(r[0], r_g, rtol=1e-6, atol=1e-6 * np.abs(r_g).max())


def _epoch_rows(p, k, st, noise):
    from gnss_outliers.estimation import window as W

    e = p.epoch(k, st, True, noise, p.wls_state(k - 1).x)
    w = W.Window(p)
    w.start(k, st)
    w.add_rows(e)
    return e, w


def test_numpy_robust_pseudoranges_match_gtsam_robust_factors():
    """IRLS rows of a robust kernel (Cauchy 90 %, one-sided Cauchy): the same normal
    equations as GTSAM's Robust PseudorangeFactors at the same state."""
    for name in ("cauchy_90", "lcauchy_50"):
        noise = make_noise(name)
        sc, p = _problem(noise, innovation_gate_m=None)
        k = 7
        st = _perturbed(p, k, np.random.default_rng(1))
        e, w = _epoch_rows(p, k, st, noise)
        eps, H, r = w._row_blocks(None, {})
        H_g, r_g, idx = _gtsam_system(p, p.pseudorange_factors(k, e.mask, e.factor_noise),
                                      [st], [k])
        H, r = H[0][np.ix_(idx, idx)], r[0][idx]
        # (GTSAM's cached robust models round sigma to 1 mm or 1 cm)
        np.testing.assert_allclose(H, H_g, rtol=2e-3, atol=1e-6 * np.abs(H_g).max())
        np.testing.assert_allclose(r, r_g, rtol=2e-3, atol=1e-4 * np.abs(r_g).max())


def test_max_mixture_rows_rechoose_their_component_at_the_residual():
    """A switch row with components takes the one maximising w_k N(res; mu_k, s_k^2) (by
    hand: 0.5 m -> the narrow one at 0, 9 m -> the one at 10 m; at 3 m the narrow one,
    log(0.7 / 1) - 9 / 2 = -4.86 against log(0.3 / 3) - (7 / 3)^2 / 2 = -5.02); a row
    without components (NaN padding) keeps its own inlier."""
    from gnss_outliers.estimation.window import max_mixture_choice

    w, mu, s = np.array([0.7, 0.3]), np.array([0.0, 10.0]), np.array([1.0, 3.0])
    la = np.tile(np.log(w / s), (4, 1))
    mus, sds = np.tile(mu, (4, 1)), np.tile(s, (4, 1))
    la[3] = mus[3] = sds[3] = np.nan
    res = np.array([0.5, 9.0, 3.0, 9.0])
    shift, sigma = max_mixture_choice(res, np.full(4, -1.0), np.full(4, 7.0), la, mus, sds)
    np.testing.assert_array_equal(shift, [0.0, 10.0, 0.0, -1.0])
    np.testing.assert_array_equal(sigma, [1.0, 3.0, 1.0, 7.0])
    # at 5 m: log 0.7 - 12.5 = -12.86 against log 0.1 - 25/18 = -3.69: the wide one
    assert max_mixture_choice(np.array([5.0]), np.zeros(1), np.ones(1), la[:1], mus[:1],
                              sds[:1])[0][0] == 10.0


@pytest.mark.parametrize("kind", ["msm", "mm"])
def test_mixture_pseudorange_factor_gradient_matches_numerical_differentiation(kind):
    """The max(-sum)-mixture factor through the pseudorange model: the window's gradient
    (J^T e over both rows) equals the numerical gradient of the rows' cost over the epoch's
    state, for residuals near and far from every component."""
    from gnss_outliers.estimation import window as W
    from gnss_outliers.estimation.max_sum_mixture import RowMixture

    mix = RowMixture(np.array([0.6, 0.3, 0.1]), np.array([0.0, 4.0, 25.0]),
                     np.array([1.0, 2.5, 12.0]), kind)
    noise = make_noise(f"{kind}_vbi")
    sc, p = _problem(noise, innovation_gate_m=None)
    k = 9
    obs_rows = p.ep.rows(k)
    # plant residuals near each component and far beyond them
    st = _perturbed(p, k, np.random.default_rng(2))
    e, w = _epoch_rows(p, k, st, noise)
    mixtures = {"*": mix}
    n = len(w.R.ridx)
    target = np.resize(np.array([0.3, 4.6, 27.0, 90.0, -40.0]), n) * p.ep.sigma_m[w.R.ridx]
    p.ep.rho_m[w.R.ridx] += target - w.residuals()

    def cost(s):
        w.S = s[None, :]
        u = w.residuals() / p.ep.sigma_m[w.R.ridx]
        return 0.5 * (mix.rows(u)[0] ** 2).sum()

    s0 = w.S[0].copy()
    eps, H, r = w._row_blocks(None, mixtures)
    grad = -r[0]
    num = np.array([(cost(s0 + h) - cost(s0 - h)) / 2e-4
                    for h in np.eye(len(s0)) * 1e-4])
    w.S = s0[None, :]
    keep = np.r_[0:3, 7:7 + len(p.gnss)]  # position and clocks: the rows' states
    np.testing.assert_allclose(grad[keep], num[keep], rtol=1e-4, atol=1e-6)
    assert np.allclose(grad[3:7], 0.0) and obs_rows.stop > obs_rows.start
