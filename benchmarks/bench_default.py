"""How the localizer's default noise variant is chosen: every drive with ground truth, three
seeds of each generated drive, and the ranking under perturbations of the settings.

Usage: python benchmarks/bench_default.py [--data DIR] [--variants ...] [--perturbed ...]
       [--drives ...] [--generated PRESETS] [--seeds 1,11,21] [--shard I/N]
       [--set NAME=VALUE ...] [--noise VARIANT.NAME=VALUE ...] [--batch] [--peers]
       [--out runs.jsonl] [--report]

Every row is ``gnss_outliers.localize(DATASET, VARIANT, settings=...)`` -- what
``gnss-outliers localize --dataset DATASET --variant VARIANT`` runs, online, with the
default settings or one perturbation of them: the window length, the odometry heading
random walk and both receiver-clock random walks, each x0.5 and x2. The drives are every
catalog drive with ground truth and the three generated drives (dense, suburban, open sky)
with three seeds each (a catalog of their own, written next to ``--out``). ``--batch`` also
solves every base row in batch (``localize(..., batch=True)``: the row's ``batch`` field);
``--peers`` adds, per drive, RTKLIB's single point (``rnx2rtkp -p 0``) where the drive is
read from RINEX and libRSF's default on the two Berlin file sets, as rows of their own
(variant ``RTKLIB single point`` / ``libRSF default``). ``--variants`` run in every
setting's base; ``--perturbed`` (a subset) also under every perturbation. Rows are appended
to ``--out`` as they finish (JSON lines; a rerun skips the rows already there, so shards
can run side by side); ``--report`` prints from the rows there:

- per variant: the mean over the drives of the online mean 2-D error, the number of drives
  where it is worse than Gaussian, and its rank, in the base setting and under each
  perturbation (the spread: the lowest and highest mean over the perturbations);
- the chosen default: the lowest base mean among the perturbed variants, called best only
  if it ranks first under every perturbation too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from bench_mixtures import (DATASETS, LIBRSF_FILES, bench_row, librsf_runner, parse_settings,
                            run_peer, run_rtklib)

import gnss_outliers as go
from gnss_outliers.estimation.settings import LocalizerSettings
from gnss_outliers.pipelines.reports import markdown_table

REAL_DRIVES = ("urbannav_hk_tst", "smartloc_berlin", "smartloc_berlin_rtklib",
               "smartloc_berlin_full", "gsdc2021_mtv_pixel5",
               "urbannav_hk2021_tst_ublox", "urbannav_hk2021_tst_xiaomi",
               "urbannav_hk2021_tst_novatel", "urbannav_hk2021_wp_ublox",
               "urbannav_hk2021_wp_xiaomi", "urbannav_hk2021_wp_novatel",
               "urbannav_hk2021_mk_xiaomi", "urbannav_hk2021_mk_novatel")
GENERATED = ("synthetic_dense", "synthetic_suburban", "synthetic_open")
VARIANTS = ("gaussian", "lcauchy_50", "lcauchy_80", "gmm", "mhgmm", "mhgmm_mpma", "mm_vbi",
            "msm_vbi")
PERTURBED = ("gaussian", "lcauchy_80", "msm_vbi")
_BASE = LocalizerSettings()
#: setting name -> the LocalizerSettings overrides it applies
SETTINGS = {
    "base": {},
    "window x0.5": {"window_s": 0.5 * _BASE.window_s},
    "window x2": {"window_s": 2.0 * _BASE.window_s},
    "heading x0.5": {"odometry_noise.heading_q": 0.5 * _BASE.odometry_noise.heading_q},
    "heading x2": {"odometry_noise.heading_q": 2.0 * _BASE.odometry_noise.heading_q},
    "clock x0.5": {"clock_bias_q_m2ps": 0.5 * _BASE.clock_bias_q_m2ps,
                   "clock_drift_q_m2ps3": 0.5 * _BASE.clock_drift_q_m2ps3},
    "clock x2": {"clock_bias_q_m2ps": 2.0 * _BASE.clock_bias_q_m2ps,
                 "clock_drift_q_m2ps3": 2.0 * _BASE.clock_drift_q_m2ps3},
}


def seeded_catalog(presets: list[str], seeds: list[int]) -> str:
    """A catalog of the generated drives, one entry per preset and seed (600 s at 1 Hz)."""
    if not presets:
        return "datasets: {}\n"  # no generated drive (--generated ''): an empty catalog
    lines = ["datasets:"]
    for preset in presets:
        for seed in seeds:
            lines += [f"  {preset}_seed{seed}:", "    reader: synthetic",
                      f"    description: generated drive {preset}, seed {seed}",
                      "    constellations: [G, E, C]",
                      f"    options: {{preset: {preset}, settings: "
                      f"{{duration_s: 600, rate_hz: 1, seed: {seed}}}}}",
                      "    sequences: {all: [0.0, 600.0]}"]
    return "\n".join(lines) + "\n"


def done_keys(out: Path) -> set[tuple]:
    if not out.exists():
        return set()
    return {(r["dataset"], r["variant"], r["setting"])
            for r in map(json.loads, out.read_text().splitlines()) if r}


def run(a, drives: list[str], catalog: Path) -> None:
    out = Path(a.out)
    have = done_keys(out)
    shard, nshards = (int(x) for x in a.shard.split("/"))
    mine = [d for i, d in enumerate(drives) if i % nshards == shard]
    variants = [v for v in a.variants.split(",") if v]
    perturbed = [v for v in a.perturbed.split(",") if v and v in variants]
    workspace = out.parent / f"workspace_{shard}"
    overrides = parse_settings(a.set)
    noise = noise_settings(a.noise)
    # every drive's base rows first (the comparison with Gaussian), then the perturbations
    phases = ((["base"], variants), ([s for s in SETTINGS if s != "base"], perturbed))
    for settings, phase_variants in phases:
        for name in mine:
            jobs = [(v, s) for s in settings for v in phase_variants
                    if (name, v, s) not in have]
            if jobs:
                run_drive(a, name, jobs, catalog, workspace, out, overrides, noise)


PEERS = ("RTKLIB single point", "libRSF default")
#: catalog dataset -> the libRSF file set of the same drive
LIBRSF_DRIVE = {DATASETS[k]: k for k in LIBRSF_FILES}


def peer_rows(a, name: str, ds, have: set) -> list[dict]:
    """The peers' rows of drive ``name`` not in ``have`` (RTKLIB where the drive is read
    from RINEX, libRSF's default where it has libRSF files)."""
    rows = []
    if (name, PEERS[0], "base") not in have:
        r = run_rtklib(ds, Path(a.data))
        if r is not None:
            rows.append({"dataset": name, "variant": PEERS[0], "setting": "base", **r})
    if name in LIBRSF_DRIVE and (name, PEERS[1], "base") not in have:
        r = run_peer(librsf_runner(Path(a.data)), "default", Path(a.data),
                     LIBRSF_DRIVE[name])
        if "error" in r:
            raise SystemExit(f"libRSF on {name}: {r['error']}")
        rows.append({"dataset": name, "variant": PEERS[1], "setting": "base", **r})
    return rows


def noise_settings(pairs: list[str]) -> dict[str, dict]:
    """``VARIANT.NAME=VALUE`` noise-model parameters -> {variant: {name: value}}."""
    out: dict[str, dict] = {}
    for key, value in parse_settings(pairs).items():
        variant, dot, name = key.partition(".")
        if not (dot and variant and name):
            raise SystemExit(f"--noise {key}: expected VARIANT.NAME=VALUE")
        out.setdefault(variant, {})[name] = value
    return out


def run_drive(a, name: str, jobs: list[tuple[str, str]], catalog: Path, workspace: Path,
              out: Path, overrides: dict, noise: dict[str, dict]) -> None:
    ds = go.load_dataset(name, catalog=str(catalog), data_dir=a.data, workspace=workspace)
    if a.peers:
        for row in peer_rows(a, name, ds, done_keys(out)):
            with out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"{name} {row['variant']}: {row['mean']:.2f} m", flush=True)
    for v, s in jobs:
        t0 = time.perf_counter()
        res = go.localize(ds, v, settings={**overrides, **SETTINGS[s]},
                          noise_settings=noise.get(v), batch=a.batch and s == "base")
        row = {**bench_row(name, v, res.summary), "setting": s,
               "wall_s": time.perf_counter() - t0}
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"{name} {v} [{s}]: {row['mean']:.2f} m"
              + (f", batch {row['batch']:.2f} m" if "batch" in row else "")
              + f" ({row['wall_s']:.0f} s)", flush=True)


def variant_summary(base: pd.DataFrame) -> pd.DataFrame:
    """One row per variant of ``base`` (drive x variant online mean 2-D error, a
    ``gaussian`` column among them): its mean over every drive, the real and the generated
    ones, the drives where it is worse than Gaussian and where it is the best, its worst
    drive against Gaussian there; sorted by the mean."""
    real = ~base.index.str.contains("_seed")
    best = base.min(axis=1)
    rows = []
    for v in base.columns:
        ratio = base[v] / base["gaussian"]
        worst = ratio.idxmax()
        rows.append({"variant": v, "mean": base[v].mean(), "mean, real": base.loc[real, v].mean(),
                     "mean, generated": base.loc[~real, v].mean(),
                     "worse than Gaussian": int((base[v] > base["gaussian"] + 1e-9).sum()),
                     "best on": int((base[v] <= best + 1e-9).sum()),
                     "worst against Gaussian": f"{worst} ({base.loc[worst, v]:.2f} / "
                                               f"{base.loc[worst, 'gaussian']:.2f})"})
    return pd.DataFrame(rows).sort_values("mean").reset_index(drop=True)


def batch_report(rows: pd.DataFrame, base: pd.DataFrame, peers: pd.DataFrame) -> None:
    """The batch mean 2-D error of every base row, drive x variant, with the peers' figures
    of the same run beside it, and the per-variant summary of the batch figures."""
    batch = rows[rows["setting"] == "base"].pivot(index="dataset", columns="variant",
                                                  values="batch").reindex(base.index)
    batch = batch.dropna()

    def peer(d, name):
        if (d, name) not in peers.index:
            return ""
        r = peers.loc[(d, name)]
        return (f"{r['mean']:.2f} ({r['availability']:.0%})" if name == PEERS[0]
                else f"{r['mean']:.2f}")

    print(f"\nbatch mean 2-D error (m), base settings, {len(batch)} drives; the peers in "
          "the same run (RTKLIB: share of the truth's epochs solved; libRSF: its online "
          "estimate)\n")
    table = [[d, *(f"{batch.loc[d, v]:.2f}" for v in batch.columns),
              *(peer(d, n) for n in PEERS)] for d in batch.index]
    table.append(["mean", *(f"{batch[v].mean():.2f}" for v in batch.columns), "", ""])
    table.append(["drives worse than Gaussian",
                  *(str(int((batch[v] > batch["gaussian"] + 1e-9).sum()))
                    for v in batch.columns), "", ""])
    print(markdown_table(table, ["drive", *batch.columns, *PEERS]))
    print("\nper variant, batch, base settings\n")
    print(markdown_table(variant_summary(batch), digits=2))


def report(out: Path) -> None:
    rows = pd.DataFrame([json.loads(x) for x in out.read_text().splitlines() if x])
    rows = rows.drop_duplicates(["dataset", "variant", "setting"], keep="last")
    peers = rows[rows["variant"].isin(PEERS)].set_index(["dataset", "variant"])
    rows = rows[~rows["variant"].isin(PEERS)]
    base = rows[rows["setting"] == "base"].pivot(index="dataset", columns="variant",
                                                 values="mean")
    base = base.dropna()
    print(f"{len(base)} drives, {len(rows)} runs; online mean 2-D error (m), base settings\n")
    table = [[d, *(f"{base.loc[d, v]:.2f}" for v in base.columns)] for d in base.index]
    table.append(["mean", *(f"{base[v].mean():.2f}" for v in base.columns)])
    real = ~base.index.str.contains("_seed")
    for label, sel in (("mean, real drives", real), ("mean, generated drives", ~real)):
        table.append([label, *(f"{base.loc[sel, v].mean():.2f}" for v in base.columns)])
    table.append(["drives worse than Gaussian",
                  *(str(int((base[v] > base["gaussian"] + 1e-9).sum())) for v in base.columns)])
    print(markdown_table(table, ["drive", *base.columns]))
    print("\nper variant, base settings (best on: drives where it has the drive's lowest "
          "error, ties counted for each)\n")
    print(markdown_table(variant_summary(base), digits=2))
    if "batch" in rows and rows["batch"].notna().any():
        batch_report(rows, base, peers)
    full = rows[rows["dataset"].isin(base.index)].pivot(index="dataset",
                                                       columns=["setting", "variant"],
                                                       values="mean")
    perturbed = [v for v in base.columns
                 if all((s, v) in full.columns and full[(s, v)].notna().all() for s in SETTINGS)]
    if not perturbed:
        print("\nno variant has every perturbation on every drive yet")
        return
    means = {s: pd.Series({v: full[(s, v)].mean() for v in perturbed}) for s in SETTINGS}
    lines = []
    for v in perturbed:
        vals = [means[s][v] for s in SETTINGS]
        ranks = [int((means[s][perturbed] < means[s][v]).sum()) + 1 for s in SETTINGS]
        worse = [int((full[(s, v)] > full[(s, "gaussian")] + 1e-9).sum())
                 if "gaussian" in perturbed else 0 for s in SETTINGS]
        lines.append([v, *(f"{x:.2f} ({r}; {w})" for x, r, w in zip(vals, ranks, worse)),
                      f"{min(vals[1:]):.2f}-{max(vals[1:]):.2f}"])
    print("\nmean over the drives (rank among the perturbed variants; drives worse than "
          "Gaussian under the same setting), per setting\n")
    print(markdown_table(lines, ["variant", *SETTINGS, "spread over the perturbations"]))
    first = {s: means[s][perturbed].idxmin() for s in SETTINGS}
    best = first["base"]
    flips = [s for s in SETTINGS if first[s] != best]
    print(f"\nlowest base mean of the perturbed variants: {best} ({means['base'][best]:.2f} m)"
          + (f"; its ranking flips under {', '.join(flips)} (best there: "
             + ", ".join(f"{first[s]}" for s in flips) + "): not called best"
             if flips else "; first of them under every perturbation: the default's choice"
             " among them"))
    if "cpu_ms" in rows:
        cpu = rows[rows["setting"] == "base"].groupby("variant")["cpu_ms"].agg(["median", "max"])
        print("\nCPU ms per epoch (base, over the drives): "
              + ", ".join(f"{v} {r['median']:.1f} median / {r['max']:.1f} max"
                          for v, r in cpu.iterrows()))
    print(f"\nwall per run: median {np.median(rows['wall_s']):.1f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("GNSS_OUTLIERS_DATA", "."))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--perturbed", default=",".join(PERTURBED))
    ap.add_argument("--drives", default=",".join(REAL_DRIVES))
    ap.add_argument("--generated", default=",".join(GENERATED), help="generated presets")
    ap.add_argument("--seeds", default="1,11,21")
    ap.add_argument("--shard", default="0/1", help="I/N: this process runs every N-th drive")
    ap.add_argument("--out", default="default_runs.jsonl")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a LocalizerSettings override under every setting (a candidate "
                         "default; keep its rows in their own --out)")
    ap.add_argument("--noise", action="append", default=[], metavar="VARIANT.NAME=VALUE",
                    help="a parameter of a variant's noise model (stages.localize.noise), e.g. "
                         "msm_vbi.min_sd=0.5 (a candidate default; its rows in their own --out)")
    ap.add_argument("--batch", action="store_true", help="also solve the base rows in batch")
    ap.add_argument("--peers", action="store_true", help="RTKLIB and libRSF rows per drive")
    ap.add_argument("--report", action="store_true", help="only print from --out")
    a = ap.parse_args(argv)
    out = Path(a.out).resolve()
    if not a.report:
        seeds = [int(s) for s in a.seeds.split(",") if s]
        presets = [p for p in a.generated.split(",") if p]
        catalog = out.parent / f"generated_seeds_{a.shard.replace('/', 'of')}.yaml"
        catalog.parent.mkdir(parents=True, exist_ok=True)
        catalog.write_text(seeded_catalog(presets, seeds))
        drives = [d for d in a.drives.split(",") if d]
        drives += [f"{p}_seed{s}" for p in presets for s in seeds]
        run(a, drives, catalog)
    report(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
