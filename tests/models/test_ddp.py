"""Data-parallel training: the LSTM on two DDP processes (CPU, gloo) against one process.

Both runs see the same seeded data, the same initial weights and the same global batch
(each of the two ranks takes half of it), but not the same batches: one process shuffles
with its own generator, DDP's sampler shuffles and deals the rows out to the ranks. The
optimiser therefore takes a different path and the two results are close, not identical.
Measured here on this set-up: NLOS F1 0.951 vs 0.960, best validation loss 0.183 vs 0.185,
error RMSE 5.2 vs 5.6 m. The tolerances (F1 within 0.03, validation loss and RMSE within
15 %) are about three times those differences, and far below what separates a trained model
from an untrained one (F1 above 0.8 is checked too).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _synth_features import make_features, split_frames

from gnss_outliers.models.base import build_model, load_model
from gnss_outliers.models.metrics import evaluate

pytestmark = pytest.mark.slow  # two spawned ranks import torch and Lightning (~15-30 s)

PARAMS = {"hidden": 16, "max_epochs": 6, "window_length": 5, "batch_size": 128,
          "patience": 6}
F1_TOLERANCE = 0.03
RELATIVE_TOLERANCE = 0.15  # best validation loss, error RMSE


@pytest.fixture(scope="module")
def trained():
    train, val, test = split_frames(make_features(n_epochs=200, n_sats=12, seed=3,
                                                  n_sequences=2))
    out = {}
    for name, extra in (("one", {}), ("ddp", {"strategy": "ddp", "devices": 2})):
        model = build_model("lstm", {**PARAMS, **extra}).fit(train, val)
        p, e = model.predict_outputs(test)
        out[name] = (model, evaluate(test["is_nlos"].to_numpy(bool), p,
                                     test["pr_error_m"].to_numpy(np.float64), e,
                                     threshold=model.threshold_))
    return out, test


def test_ddp_on_two_processes_matches_one_process(trained):
    out, _ = trained
    (one, m1), (ddp, m2) = out["one"], out["ddp"]
    assert m1["nlos_f1"] > 0.8  # both learned something: the comparison means something
    assert abs(m1["nlos_f1"] - m2["nlos_f1"]) <= F1_TOLERANCE, (m1["nlos_f1"], m2["nlos_f1"])
    for a, b in ((one.best_val_loss_, ddp.best_val_loss_), (m1["rmse_m"], m2["rmse_m"])):
        assert abs(a - b) <= RELATIVE_TOLERANCE * a, (a, b)
    # two ranks ran, in two other processes, each on about half the training rows
    import os
    assert len(ddp.ranks_) == 2 and [r["rank"] for r in ddp.ranks_] == [0, 1]
    assert {r["world_size"] for r in ddp.ranks_} == {2}
    pids = {r["pid"] for r in ddp.ranks_}
    assert len(pids) == 2 and os.getpid() not in pids
    rows = [r["rows"] for r in ddp.ranks_]
    assert abs(rows[0] - rows[1]) <= 2 * PARAMS["max_epochs"], rows   # dealt out evenly
    assert len(one.ranks_) == 1 and one.ranks_[0]["world_size"] == 1
    assert one.ranks_[0]["rows"] == pytest.approx(sum(rows), rel=0.02)
    # the per-epoch curves came back from the ranks, and the best weights with them
    assert len(ddp.history_) == ddp.epochs_run_ == PARAMS["max_epochs"]
    assert min(h["val_loss"] for h in ddp.history_) == pytest.approx(ddp.best_val_loss_)


def test_the_artifact_does_not_depend_on_the_strategy(trained, tmp_path):
    out, test = trained
    arts = {k: out[k][0].save(tmp_path / k) for k in out}
    names = {k: sorted(p.name for p in arts[k].iterdir()) for k in arts}
    assert names["one"] == names["ddp"]
    sd = {k: torch.load(arts[k] / "state_dict.pt", weights_only=True) for k in arts}
    assert {n: v.shape for n, v in sd["one"].items()} == {n: v.shape
                                                          for n, v in sd["ddp"].items()}
    states = {k: json.loads((arts[k] / "state.json").read_text())["params"] for k in arts}
    differ = {n for n in states["one"] if states["one"][n] != states["ddp"][n]}
    assert differ == {"strategy", "devices"}  # the run's settings, recorded; nothing else
    ddp = out["ddp"][0]
    p, e = load_model(arts["ddp"]).predict_outputs(test)
    p0, e0 = ddp.predict_outputs(test)
    np.testing.assert_allclose(p, p0, atol=1e-6)
    np.testing.assert_allclose(e, e0, atol=1e-4)


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="parameter 'strategy' must be one of"):
        build_model("lstm", {"strategy": "fsdp"})
