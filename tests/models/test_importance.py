"""Permutation importance, tabular and windowed."""

from __future__ import annotations

import numpy as np
import pytest

from gnss_outliers.models.importance import _permute_feature, permutation_importance


def test_threshold_model_depends_only_on_its_feature(fitted_models, synth_frames):
    test = synth_frames[2]
    imp = permutation_importance(fitted_models["cn0_threshold"], test, n_repeats=3, seed=1)
    f1 = imp[imp.score == "nlos_f1"].set_index("feature")
    assert f1.loc["cn0_dbhz", "importance_mean"] > 0.05
    others = f1.drop(index="cn0_dbhz")
    assert np.all(others.importance_mean == 0) and np.all(others.importance_std == 0)
    assert set(imp.columns) >= {"baseline", "importance_mean", "importance_std", "n_repeats"}


@pytest.mark.parametrize("kind", ["xgboost", "lstm", "te_lstm"])
def test_learned_models_rank_a_real_cue_first(kind, fitted_models, synth_frames):
    test = synth_frames[2]
    imp = permutation_importance(fitted_models[kind], test, n_repeats=2, seed=0,
                                 scores=("nlos_f1",))
    f1 = imp.set_index("feature").importance_mean
    # azimuth carries no information in the synthetic set
    assert f1.idxmax() != "az_deg"
    assert f1.max() > 0


def test_window_permutation_moves_whole_sequences():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 4, 3)).astype(np.float32)
    mask = np.ones((50, 4), bool)
    pa = _permute_feature({"x": x, "mask": mask}, None, 1, rng)
    xp = pa["x"]
    np.testing.assert_array_equal(xp[..., [0, 2]], x[..., [0, 2]])
    # each permuted sequence is one original sequence, intact
    for i in range(50):
        assert any(np.array_equal(xp[i, :, 1], x[k, :, 1]) for k in range(50))
    assert not np.array_equal(xp[..., 1], x[..., 1])
    with pytest.raises(ValueError):
        permutation_importance(None, None, scores=("auc",))
