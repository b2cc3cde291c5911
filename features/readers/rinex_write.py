"""Writing RINEX 3.03: a mixed observation file (code, Doppler, C/N0) and a mixed broadcast
navigation file, the formats ``rinex_obs`` and ``rinex_nav`` read back.

Used by the synthetic drives (``features/synthetic/drive.py``) to hand a generated drive to
other tools (RTKLIB, gnss_lib_py) and to the package's own RINEX reader, which a round trip
checks (``tests/features/test_synthetic.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import SECONDS_PER_WEEK

#: observation types written per constellation (code, Doppler, C/N0 of its first signal)
OBS_TYPES = {"G": ("C1C", "D1C", "S1C"), "E": ("C1C", "D1C", "S1C"), "C": ("C2I", "D2I", "S2I")}
#: what a navigation record needs, per record (one row per satellite and time of ephemeris):
#: the issue of data, the Keplerian elements and clock terms (seconds of the system's time
#: scale, radians, metres^0.5, seconds)
NAV_FIELDS = ("sv_id", "iod", "toe_sys_s", "toe_sow", "af0", "af1", "af2", "m0", "e", "sqrt_a",
              "omega0", "i0", "omega", "omega_dot", "tgd_s")


def _hdr(text: str, label: str) -> str:
    return f"{text:<60.60}{label}\n"


def gps_calendar(t_gps_s: np.ndarray):
    """Calendar fields (GPS time scale, no leap seconds) of continuous GPS seconds:
    ``(datetime64[s] of the whole seconds, the fractions)``."""
    whole = np.floor(t_gps_s)
    dt = np.datetime64("1980-01-06T00:00:00", "s") + whole.astype("int64").astype("timedelta64[s]")
    return dt, t_gps_s - whole


def _d19(v: float) -> str:
    return f"{v:19.12E}".replace("E", "D")


def write_rinex_nav(path, records: Mapping[str, Sequence], iono_alpha: Sequence[float],
                    iono_beta: Sequence[float]) -> None:
    """A RINEX 3.03 mixed navigation file: one record per row of ``records`` (columns
    :data:`NAV_FIELDS`; GPS, Galileo or BeiDou by the satellite's letter), the Klobuchar terms
    in the header (GPSA/GPSB). Harmonic corrections are written as zero."""
    out = [_hdr(f"{3.03:9.2f}{'':11}{'N: GNSS NAV DATA':<20}{'M: Mixed':<20}",
                "RINEX VERSION / TYPE"),
           _hdr(f"{'gnss-outliers':<20}{'synthetic':<20}{'':<20}", "PGM / RUN BY / DATE"),
           _hdr("GPSA " + "".join(f"{v:12.4E}".replace("E", "D") for v in iono_alpha),
                "IONOSPHERIC CORR"),
           _hdr("GPSB " + "".join(f"{v:12.4E}".replace("E", "D") for v in iono_beta),
                "IONOSPHERIC CORR"),
           _hdr("", "END OF HEADER")]
    r = {k: records[k] for k in NAV_FIELDS}
    for k, sv in enumerate(r["sv_id"]):
        cal, frac = gps_calendar(np.array([r["toe_sys_s"][k]]))
        c = cal[0].astype(object)
        g = sv[0]
        week = int(r["toe_sys_s"][k] // SECONDS_PER_WEEK)
        iod = float(r["iod"][k])
        tgd = r["tgd_s"][k]
        vals = [
            [r["af0"][k], r["af1"][k], r["af2"][k]],
            [iod, 0.0, 0.0, r["m0"][k]],
            [0.0, r["e"][k], 0.0, r["sqrt_a"][k]],
            [r["toe_sow"][k], 0.0, r["omega0"][k], 0.0],
            [r["i0"][k], 0.0, r["omega"][k], r["omega_dot"][k]],
            [0.0, 1.0 if g == "G" else 0.0, float(week), 0.0],
            [2.0, 0.0, tgd, iod if g == "G" else tgd],
            [r["toe_sow"][k], 4.0 if g == "G" else 0.0],
        ]
        out.append(f"{sv} {c.year:4d} {c.month:02d} {c.day:02d} {c.hour:02d} {c.minute:02d} "
                   f"{int(c.second + frac[0]):02d}" + "".join(_d19(v) for v in vals[0]) + "\n")
        for row in vals[1:]:
            out.append("    " + "".join(_d19(v) for v in row) + "\n")
    Path(path).write_text("".join(out))


def write_rinex_obs(path, observations: pd.DataFrame, approx_xyz, marker: str = "SYNTHETIC",
                    time_tags: np.ndarray | None = None) -> None:
    """A RINEX 3.03 mixed observation file of an OBSERVATIONS table sorted by time (code,
    Doppler, C/N0: :data:`OBS_TYPES`; no carrier phase). Epochs are ``time_gps_s`` unless
    ``time_tags`` gives one tag per epoch (e.g. the receiver clock's readings)."""
    o = observations
    systems = [g for g in ("G", "E", "C") if (o["gnss"] == g).any()]
    lines = [
        _hdr(f"{3.03:9.2f}{'':11}{'OBSERVATION DATA':<20}{'M: Mixed':<20}", "RINEX VERSION / TYPE"),
        _hdr(f"{'gnss-outliers':<20}{'synthetic':<20}{'':<20}", "PGM / RUN BY / DATE"),
        _hdr(marker, "MARKER NAME"),
        _hdr("".join(f"{v:14.4f}" for v in approx_xyz), "APPROX POSITION XYZ"),
        _hdr(f"{0.0:14.4f}{0.0:14.4f}{0.0:14.4f}", "ANTENNA: DELTA H/E/N"),
    ]
    for g in systems:
        ty = OBS_TYPES[g]
        lines.append(_hdr(f"{g}  {len(ty):3d}" + "".join(f" {t}" for t in ty),
                          "SYS / # / OBS TYPES"))
    t0, f0 = gps_calendar(np.array([o["time_gps_s"].min()]))
    c = t0[0].astype(object)
    lines.append(_hdr(f"{c.year:6d}{c.month:6d}{c.day:6d}{c.hour:6d}{c.minute:6d}"
                      f"{c.second + f0[0]:13.7f}     GPS", "TIME OF FIRST OBS"))
    lines.append(_hdr("", "END OF HEADER"))

    t = o["time_gps_s"].to_numpy()
    starts = np.concatenate([[0], np.nonzero(np.diff(t))[0] + 1, [len(t)]])
    t_tag = t[starts[:-1]] if time_tags is None else np.asarray(time_tags, np.float64)
    cal, frac = gps_calendar(t_tag)
    sv = o["sv_id"].to_numpy()
    pr, dop, cn0 = (o[k].to_numpy() for k in ("pseudorange_m", "doppler_hz", "cn0_dbhz"))
    body = []
    for k in range(len(starts) - 1):           # per epoch and satellite line: file I/O only
        c = cal[k].astype(object)
        a, b = starts[k], starts[k + 1]
        body.append(f"> {c.year:4d} {c.month:02d} {c.day:02d} {c.hour:02d} {c.minute:02d}"
                    f"{c.second + frac[k]:11.7f}  0{b - a:3d}\n")
        for i in range(a, b):
            body.append(f"{sv[i]}{pr[i]:14.3f}  {dop[i]:14.3f}  {cn0[i]:14.3f}  \n")
    Path(path).write_text("".join(lines) + "".join(body))
