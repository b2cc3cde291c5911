"""Fixtures for model tests: a seeded synthetic features table and fitted models."""

from __future__ import annotations

import pytest
from _synth_features import FAST_PARAMS, make_features, split_frames

from gnss_outliers.models.base import build_model


@pytest.fixture(scope="session")
def synth_frames():
    return split_frames(make_features(n_epochs=160, n_sats=10, seed=7, n_sequences=2))


@pytest.fixture(scope="session")
def fitted_models(synth_frames):
    train, val, _ = synth_frames
    return {k: build_model(k, FAST_PARAMS[k]).fit(train, val) for k in FAST_PARAMS}
