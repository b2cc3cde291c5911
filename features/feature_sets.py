"""The registry of named feature sets: which FEATURES columns a model reads, in which order.

Light on purpose (no numpy): config validation, the model contract and the command line read
it without importing anything heavy. A model's parameters name a set (``feature_set``) or
list the columns (``feature_names``); its artifact manifest records both, so a consumer knows
what to compute.

- ``paper``: the paper's inputs (elevation, azimuth, raw C/N0, the WLS residual and its
  windowed RSS), kept so that its tables stay reproducible (``configs/paper.yaml``).
- ``invariant``: the receiver-invariant causal features of ``features/invariant.py`` (C/N0
  against the receiver's own LOS envelope, residuals in units of the epoch's spread, each
  satellite's recent changes, track age, satellites in view, azimuth across the direction
  of travel) and the elevation. The default for new models: it measured best out of
  distribution (``docs/learning.md``, leave-one-receiver-out).
- ``invariant_doppler``: ``invariant`` plus the code-Doppler inconsistency, for receivers that
  log Doppler (0 elsewhere).
"""

from __future__ import annotations

from typing import NamedTuple


class FeatureSet(NamedTuple):
    name: str
    columns: tuple[str, ...]
    description: str


PAPER_COLUMNS = ("el_deg", "az_deg", "cn0_dbhz", "residual_ls_m", "rss_ls_m")

#: the columns ``features.invariant`` computes, in its order
INVARIANT_COLUMNS = ("cn0_rel_dbhz", "residual_z", "rss_z", "cn0_change_dbhz",
                     "residual_change_z", "track_age_s", "sats_in_view_frac", "across_track",
                     "code_doppler_mps")

_INVARIANT_SET = ("el_deg", "cn0_rel_dbhz", "residual_z", "rss_z", "cn0_change_dbhz",
                  "residual_change_z", "track_age_s", "sats_in_view_frac", "across_track")

FEATURE_SETS: dict[str, FeatureSet] = {
    "paper": FeatureSet("paper", PAPER_COLUMNS,
                        "elevation, azimuth, raw C/N0, WLS residual and windowed RSS (the paper)"),
    "invariant": FeatureSet("invariant", _INVARIANT_SET,
                            "receiver-invariant causal features: C/N0 against the receiver's "
                            "LOS envelope, residuals over the epoch's spread, track history"),
    "invariant_doppler": FeatureSet("invariant_doppler", (*_INVARIANT_SET, "code_doppler_mps"),
                                    "invariant plus the code-Doppler inconsistency (receivers "
                                    "logging Doppler)"),
}

#: the set a new model reads unless told otherwise (chosen by the leave-one-receiver-out
#: evaluation: docs/learning.md)
DEFAULT_FEATURE_SET = "invariant"
#: what a model whose columns match no registered set records as its set
CUSTOM = "custom"


def feature_set(name: str) -> FeatureSet:
    """The registered set ``name`` (ValueError naming the known ones)."""
    if name not in FEATURE_SETS:
        raise ValueError(f"unknown feature set '{name}'; known: {list(FEATURE_SETS)}")
    return FEATURE_SETS[name]


def feature_set_name(columns) -> str:
    """The name of the registered set with exactly these ``columns`` (in order), else
    ``custom``."""
    cols = tuple(columns)
    for s in FEATURE_SETS.values():
        if s.columns == cols:
            return s.name
    return CUSTOM
