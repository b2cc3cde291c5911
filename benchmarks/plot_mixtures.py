"""The online mixtures against the residuals they are fitted to, over time (any catalog drive;
default smartLoc Berlin).

Usage: python benchmarks/plot_mixtures.py [--data DIR] [--dataset NAME] [--out DIR (default
       docs/figures)] [--times 40,100,160,250] [--sv SATELLITE]

The drive is loaded as a user loads it (``gnss_outliers.load_dataset(NAME)``: the catalog's
reader and the default config's ingest); the figures need the noise model's state between
epochs, so the online localizer runs here on those tables with a spy on the model (a
diagnostic: no figure of a table in ``docs/`` comes from it). Two figures, the localizer's
default settings, online:

- ``mixture_receiver.png`` (``msm_vbi``): at each time, the histogram of the samples of the
  receiver's shared mixture (every used pseudorange of the window, over its a-priori sigma)
  and the fitted max-sum-mixture's density with its components;
- ``mixture_satellite.png`` (``mhgmm``): for one satellite (default: the one with the most
  epochs and the widest residuals), the histogram of its 30-residual window (m) and the
  mixture MH-GMM judges it by -- the receiver's components weighted by the satellite's
  Dirichlet posterior -- beside the satellite's own VB fit of those 30 residuals (the
  paper's model), which has too few samples to pin a mixture down.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import gnss_outliers as go  # noqa: E402
from gnss_outliers.estimation.localizer import Localizer, LocalizerSettings  # noqa: E402
from gnss_outliers.estimation.noise_models import EpochContext  # noqa: E402
from gnss_outliers.estimation.variants import make_noise  # noqa: E402


def density(weights, means, sds, x):
    """Per-component densities (K, len(x)) of a 1-D Gaussian mixture."""
    w, m, s = (np.asarray(a, float)[:, None] for a in (weights, means, sds))
    return w * np.exp(-0.5 * ((x - m) / s) ** 2) / (np.sqrt(2 * np.pi) * s)


def receiver_snapshots(obs, odo, wls, times):
    nm = make_noise("msm_vbi")
    t0 = float(obs["time_gps_s"].min())
    todo = sorted(times)
    shots = []
    original = nm.observe_window

    def spy(t, gnss, sigma, residual):
        original(t, gnss, sigma, residual)
        if todo and t.max() - t0 >= todo[0]:
            todo.pop(0)
            mix = nm.mixtures().get("*")
            x = nm.shared.samples_of("*")
            if mix is not None and x is not None:
                shots.append((t.max() - t0, x.copy(), mix))

    nm.observe_window = spy
    Localizer(nm, LocalizerSettings()).run_online(obs, odo, wls)
    return shots


def satellite_snapshots(obs, odo, wls, times, sv):
    nm = make_noise("mhgmm")
    t0 = float(obs["time_gps_s"].min())
    todo = sorted(times)
    shots = []
    original = nm.observe

    def spy(ctx, residual):
        original(ctx, residual)
        if todo and ctx.time_gps_s - t0 >= todo[0] and sv in set(ctx.sv_ids):
            todo.pop(0)
            r, sig = nm.window_of(sv)
            one = EpochContext.of([sv], [float(np.median(sig))], time_gps_s=ctx.time_gps_s)
            ok, w, m, v = nm.components(one)
            own = nm.mixture(sv)
            if ok[0]:
                shots.append((ctx.time_gps_s - t0, r, (w[0], m[0], np.sqrt(v[0])), own))

    nm.observe = spy
    Localizer(nm, LocalizerSettings()).run_online(obs, odo, wls)
    return shots


def pick_satellite(obs) -> str:
    """The satellite with the most epochs among those with the widest WLS residuals."""
    g = obs.groupby("sv_id")["residual_ls_m"]
    cand = g.count()[g.count() >= 0.5 * g.count().max()].index
    return str(g.std()[cand].idxmax())


def save_panels(fig, axes, title, path):
    """Label the row of density panels, title it and write it to ``path``."""
    np.atleast_1d(axes)[0].set_ylabel("density")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_receiver(shots, path):
    fig, axes = plt.subplots(1, len(shots), figsize=(4 * len(shots), 3.2), sharey=True)
    x = np.linspace(-6, 30, 600)
    for ax, (t, u, mix) in zip(np.atleast_1d(axes), shots):
        ax.hist(u, bins=np.linspace(-6, 30, 73), density=True, color="0.75",
                label=f"{len(u)} residuals / a-priori σ")
        comp = density(mix.weights, mix.means, mix.sds, x)
        for c in comp:
            ax.plot(x, c, "--", lw=0.8, color="tab:blue")
        ax.plot(x, comp.sum(axis=0), color="tab:red", lw=1.5,
                label=f"max-sum-mixture, {mix.n_components} components")
        ax.set_title(f"t = {t:.0f} s")
        ax.set_xlabel("whitened residual")
        ax.legend(fontsize=7)
    save_panels(fig, axes, "msm_vbi: the receiver's mixture (every pseudorange of the 30-s window)", path)


def plot_satellite(shots, sv, path):
    fig, axes = plt.subplots(1, len(shots), figsize=(4 * len(shots), 3.2), sharey=True)
    x = np.linspace(-40, 120, 800)
    for ax, (t, r, (w, m, s), own) in zip(np.atleast_1d(axes), shots):
        ax.hist(r, bins=np.linspace(-40, 120, 41), density=True, color="0.75",
                label=f"window of {len(r)} residuals (m)")
        keep = w > 0
        ax.plot(x, density(w[keep], m[keep], s[keep], x).sum(axis=0), color="tab:red",
                lw=1.5, label="receiver components, satellite weights")
        if own is not None:
            ax.plot(x, density(own.weights, own.means, np.sqrt(own.variances), x).sum(axis=0),
                    color="tab:green", lw=1.0, ls=":", label="own VB fit (paper)")
        ax.set_title(f"{sv}, t = {t:.0f} s")
        ax.set_xlabel("residual (m)")
        ax.legend(fontsize=7)
    save_panels(fig, axes, "mhgmm: one satellite's mixture", path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("GNSS_OUTLIERS_DATA", "."))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "figures"))
    ap.add_argument("--dataset", default="smartloc_berlin")
    ap.add_argument("--times", default="40,100,160,250")
    ap.add_argument("--sv", default=None)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ds = go.load_dataset(a.dataset, data_dir=a.data)
    obs, odo, wls = ds.observations, ds.odometry, ds.wls
    times = [float(t) for t in a.times.split(",")]
    sv = a.sv or pick_satellite(obs)
    plot_receiver(receiver_snapshots(obs, odo, wls, times), out / "mixture_receiver.png")
    plot_satellite(satellite_snapshots(obs, odo, wls, times, sv), sv,
                   out / "mixture_satellite.png")
    print(f"wrote {out / 'mixture_receiver.png'} and {out / 'mixture_satellite.png'} ({sv})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
