"""Raw-data readers, one module per file format, and the registry of catalog readers.

A dataset of the catalog names its reader (``reader: rinex``). :data:`READERS` maps that name
to a :class:`ReaderSpec`: a one-line description, the file roles the reader requires and
accepts, the dataset options it takes, and the module holding its function. Every
registered reader is a function of one signature::

    read(files, options, settings) -> features.ingest.IngestResult

- ``files``: role -> ``Path`` (or a list of paths for a role declared ``many``), only the
  roles the catalog entry names, each checked to exist;
- ``options``: the entry's ``options`` with the declared defaults filled in;
- ``settings``: ``features.ingest.IngestSettings`` (preprocessing, WLS; the entry's
  ``constellations`` are in ``settings.preprocess.constellations``).

Adding a reader is one module here with its ``read`` and one entry in :data:`READERS`.
Config validation and the ingest stage read this registry; importing it
imports nothing heavy (no numpy, no pandas): a reader's module is imported only by
:meth:`ReaderSpec.load`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass

#: option kinds and the Python values each accepts (as YAML gives them)
OPTION_KINDS = {
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "mapping": lambda v: isinstance(v, Mapping),
}


@dataclass(frozen=True)
class FileRole:
    """A file a reader reads: ``name`` (the key under ``files:``), what it is, whether the
    entry must name it and whether it takes a list of files."""

    name: str
    doc: str
    required: bool = True
    many: bool = False


@dataclass(frozen=True)
class ReaderOption:
    """A dataset-level option under ``options:`` (kind: one of :data:`OPTION_KINDS`;
    ``choices``: the values allowed, if only some are)."""

    name: str
    kind: str
    doc: str
    required: bool = False
    default: object = None
    choices: tuple = ()

    def __post_init__(self):
        if self.kind not in OPTION_KINDS:
            raise ValueError(f"option '{self.name}': unknown kind '{self.kind}'")


@dataclass(frozen=True)
class ReaderSpec:
    """What a catalog reader needs and where its function lives
    (``gnss_outliers.features.readers.<module>.read``)."""

    name: str
    description: str
    module: str
    files: tuple[FileRole, ...] = ()
    options: tuple[ReaderOption, ...] = ()

    def role(self, name: str) -> FileRole | None:
        return next((r for r in self.files if r.name == name), None)

    def problems(self, files: Mapping, options: Mapping) -> list[str]:
        """Why a catalog entry's ``files`` and ``options`` do not fit this reader (empty if
        they do); each message names the role or option and says what it should be."""
        out = []
        for r in self.files:
            if r.required and r.name not in files:
                out.append(f"reader '{self.name}' needs file role '{r.name}' ({r.doc})")
        known_roles = [r.name for r in self.files]
        for name, value in files.items():
            r = self.role(name)
            if r is None:
                out.append(f"reader '{self.name}' takes no file role '{name}' "
                           f"(roles: {known_roles or 'none'})")
            elif not r.many and not isinstance(value, str):
                out.append(f"file role '{name}' of reader '{self.name}' takes one path, "
                           f"not a list")
        by_name = {o.name: o for o in self.options}
        for o in self.options:
            if o.required and o.name not in options:
                out.append(f"reader '{self.name}' needs option '{o.name}' ({o.doc})")
        for name, value in options.items():
            o = by_name.get(name)
            if o is None:
                out.append(f"reader '{self.name}' takes no option '{name}' "
                           f"(options: {sorted(by_name) or 'none'})")
            elif not OPTION_KINDS[o.kind](value):
                out.append(f"option '{name}' of reader '{self.name}' must be a {o.kind} "
                           f"({o.doc}), got {value!r}")
            elif o.choices and value not in o.choices:
                out.append(f"option '{name}' of reader '{self.name}' must be one of "
                           f"{list(o.choices)}, got {value!r}")
        return out

    def resolve_options(self, options: Mapping) -> dict:
        """The entry's options with the declared defaults filled in."""
        return {**{o.name: o.default for o in self.options}, **dict(options)}

    def load(self) -> Callable:
        """The reader function (imports its module now)."""
        module = importlib.import_module(f"{__name__}.{self.module}")
        return module.read


READERS: dict[str, ReaderSpec] = {spec.name: spec for spec in (
    ReaderSpec(
        "rinex", "RINEX 2.11/3.x observations + broadcast navigation (+ a truth CSV)",
        "rinex",
        files=(FileRole("obs", "RINEX observation file"),
               FileRole("nav", "RINEX navigation file(s)", many=True),
               FileRole("ground_truth", "truth CSV: no header (week, TOW, lat, lon, h), or a "
                        "header naming time (time_gps_s | week + tow) and position (lat, lon, "
                        "height | ECEF x, y, z) columns", required=False))),
    ReaderSpec(
        "librsf", "libRSF text files: corrected pseudoranges, odometry (+ truth, + smartLoc "
        "NLOS labels)", "librsf",
        files=(FileRole("input", "libRSF *_Input.txt"),
               FileRole("ground_truth", "libRSF *_GT.txt", required=False),
               FileRole("labels", "smartLoc RXM-RAWX_CLEANED.csv of the same drive (NLOS "
                        "column)", required=False)),
        options=(ReaderOption("t0_gps_s", "number", "GPS time of the files' t = 0",
                              required=True),
                 ReaderOption("label_time_offset_s", "number",
                              "seconds added to libRSF times to meet the label file's epochs "
                              "(default: found by matching pseudoranges)"))),
    ReaderSpec(
        "smartloc_raw", "smartLoc raw export: RINEX 2.11/3 observations + GPS/GLONASS "
        "navigation, NovAtel truth, odometry and the city-model NLOS label of every "
        "measurement", "smartloc_raw",
        files=(FileRole("obs", "RINEX observation file of the drive"),
               FileRole("nav", "RINEX navigation file(s): GPS and GLONASS", many=True),
               FileRole("ground_truth", "NAV-POSLLH.csv (NovAtel GT latitude, longitude, "
                        "height)"),
               FileRole("velocity", "VELOCITY.csv (vehicle speed)"),
               FileRole("yaw_rate", "YAWRATE.csv (vehicle yaw rate)"),
               FileRole("labels", "RXM-RAWX_CLEANED.csv (NLOS column)", required=False)),
        # default odometry stds: those libRSF's preprocessing gives this drive (odom3 lines)
        options=(ReaderOption("speed_sigma_mps", "number", "odometry speed std (m/s)",
                              default=0.05),
                 ReaderOption("yaw_rate_sigma_radps", "number", "odometry yaw-rate std "
                              "(rad/s)", default=0.002))),
    ReaderSpec(
        "urbannav2021", "UrbanNav Hong Kong 2021 labelled table: corrected pseudoranges, "
        "satellite positions, el/az, C/N0, truth and the LOS/NLOS label per row",
        "urbannav2021",
        files=(FileRole("table", "csv/<PLACE>_<receiver>.csv"),
               FileRole("span_truth", "ground_truth/ SPAN-CPT file of the same drive (checked "
                        "against the table's truth)", required=False)),
        options=(ReaderOption("gps_week", "integer", "GPS week of the table's gps_tow_s",
                              required=True),
                 ReaderOption("truth", "string", "csv: the table's gt_* columns; span: the "
                              "span_truth file", default="csv", choices=("csv", "span")),
                 ReaderOption("tropo", "string", "tropospheric delay removed from the "
                              "pseudoranges", default="none",
                              choices=("none", "saastamoinen")))),
    ReaderSpec(
        "gsdc", "Google Smartphone Decimeter Challenge drive: the phone's RINEX 3 "
        "observations, GPS broadcast navigation, the GSDC truth (+ its SPAN source)", "gsdc",
        files=(FileRole("obs", "RINEX 3 observation file converted from the phone's log"),
               FileRole("nav", "RINEX navigation file(s)", many=True),
               FileRole("ground_truth", "GSDC ground_truth.csv"),
               FileRole("span", "SPAN_*_10Hz.csv the truth comes from (checks the height)",
                        required=False)),
        options=(ReaderOption("signal", "string", "GPS signal used for positioning",
                              default="L1", choices=("L1", "L5")),
                 ReaderOption("truth_height", "string", "gsdc: the truth file's heights; "
                              "span: SPAN's ellipsoidal heights", default="gsdc",
                              choices=("gsdc", "span")))),
    ReaderSpec(
        "synthetic", "generated urban drive with its exact truth (no files)", "synthetic",
        options=(ReaderOption("preset", "string", "synthetic_dense, synthetic_suburban or "
                              "synthetic_open", required=True),
                 ReaderOption("settings", "mapping", "SyntheticSettings overrides, e.g. "
                              "{duration_s: 600, seed: 1}", default={}))),
)}


def reader_spec(name: str) -> ReaderSpec:
    """The spec of catalog reader ``name``; KeyError listing the known readers if none."""
    try:
        return READERS[name]
    except KeyError:
        raise KeyError(f"unknown reader '{name}'; known readers: {sorted(READERS)}") from None
