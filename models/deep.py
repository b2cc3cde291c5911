"""Deep outlier models (LSTM, TE-LSTM): a LightningModule around a network passed in, and
the wrappers keeping the model contract.

Training: one shared step for train/val/test computing ``BCEWithLogits(pos_weight) +
reg_weight * MSE`` on the standardised error, AdamW, gradient clipping, early stopping on the
validation loss (``patience`` epochs) with the best weights restored. The validation frame is
the one given to ``fit``; without one, the last ``val_fraction`` of each sequence's epochs
(a time block) is held out. Seeded and deterministic; one CPU process by default.
``strategy: ddp`` with ``devices: N`` trains on N data-parallel ranks (spawned processes; gloo
on CPU, the accelerator's backend on GPUs), each rank taking 1/N of the global batch; the
artifact is the same network either way. ``checkpoint_dir`` (when set) receives Lightning
checkpoints of the best epoch; the artifact never depends on them.

Class imbalance: ``pos_weight`` = "auto" uses n_LOS / n_NLOS of the training targets.

Defaults (window 10, hidden 32-64, 10 epochs) keep training on ~50k rows near or under a
minute per model on one thread.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import tempfile
import warnings
from pathlib import Path

import lightning as L
import numpy as np
import torch
import torch.multiprocessing
from torch import nn

from gnss_outliers.features.lazy import lazy_module
from gnss_outliers.features.windows import DEFAULT_MAX_GAP_S, epoch_sets, track_windows

from gnss_outliers.features.splits import TimeSplit

from .base import LABEL_COLUMN, TARGET_COLUMN, OutlierModel
from .export import ONNX_OPSET, OUTPUT_NAMES
from .nets import LSTMNet, OutputHead, TELSTMNet

onnx = lazy_module("onnx")  # to check the exported graph

#: values of the ``strategy`` parameter: one process, or data-parallel ranks (DDP)
STRATEGIES = ("auto", "ddp")


class OutlierLitModule(L.LightningModule):
    """Joint NLOS classification + error regression around ``net`` (passed in).

    Batches are ``(x, mask, y, e, valid)``; ``valid`` marks the target slots (all rows for
    track windows, real satellites for epoch sets); ``e`` is in standard units.
    """

    def __init__(self, net: nn.Module, lr: float = 1e-3, weight_decay: float = 1e-4,
                 reg_weight: float = 1.0, pos_weight: float = 1.0):
        super().__init__()
        self.net = net
        self.lr, self.weight_decay, self.reg_weight = lr, weight_decay, reg_weight
        self.register_buffer("pos_weight", torch.tensor(float(pos_weight)))

    def forward(self, x, mask):
        return self.net(x, mask)

    def _shared_step(self, batch, stage: str):
        x, mask, y, e, valid = batch
        logit, err = self.net(x, mask)
        logit, err, y, e = logit[valid], err[valid], y[valid], e[valid]
        cls = nn.functional.binary_cross_entropy_with_logits(logit, y, pos_weight=self.pos_weight)
        reg = nn.functional.mse_loss(err, e)
        loss = cls + self.reg_weight * reg
        n = int(valid.sum())
        # epoch-level values, averaged over DDP ranks (one all-reduce per epoch)
        self.log(f"{stage}_loss", loss, batch_size=n, prog_bar=False, sync_dist=True,
                 on_epoch=True, on_step=False)
        self.log(f"{stage}_cls_loss", cls, batch_size=n, on_epoch=True, on_step=False,
                 sync_dist=True)
        self.log(f"{stage}_reg_loss", reg, batch_size=n, on_epoch=True, on_step=False,
                 sync_dist=True)
        return loss

    def training_step(self, batch, batch_idx):
        return self._shared_step(batch, "train")

    def validation_step(self, batch, batch_idx):
        return self._shared_step(batch, "val")

    def test_step(self, batch, batch_idx):
        return self._shared_step(batch, "test")

    def configure_optimizers(self):
        return torch.optim.AdamW(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)


class _BestWeights(L.Callback):
    """Writes the network weights at the lowest validation loss (``best.pt``, a state dict,
    with ``best.json``) and the per-epoch curves (``history.json``: one dict per epoch of the
    epoch-level logged losses) into ``folder``, from rank 0 only, and from every rank what it
    did (``rank<k>.json``: process id, world size, training batches and rows it took). Files,
    not attributes: with spawned DDP ranks this callback runs in other processes than the
    one that called fit."""

    def __init__(self, folder: str):
        self.folder = Path(folder)
        self.best = float("inf")
        self.history: list[dict] = []
        self.batches = 0
        self.rows = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.batches += 1
        self.rows += int(len(batch[0]))

    def on_train_end(self, trainer, pl_module):
        (self.folder / f"rank{trainer.global_rank}.json").write_text(json.dumps(
            {"rank": trainer.global_rank, "world_size": trainer.world_size,
             "pid": os.getpid(), "batches": self.batches, "rows": self.rows}))

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking:
            return
        v = trainer.callback_metrics.get("val_loss")  # synced over the ranks
        if v is not None and float(v) < self.best:
            self.best = float(v)
            if trainer.is_global_zero:
                torch.save(pl_module.net.state_dict(), self.folder / "best.pt")
                (self.folder / "best.json").write_text(json.dumps(
                    {"epoch": trainer.current_epoch, "val_loss": self.best}))

    def on_train_epoch_end(self, trainer, pl_module):
        # Lightning runs the epoch's validation before this hook: both losses are current.
        row = {"epoch": trainer.current_epoch}
        row.update({k: float(v) for k, v in trainer.callback_metrics.items()
                    if k.endswith("loss")})
        self.history.append(row)
        if trainer.is_global_zero:
            (self.folder / "history.json").write_text(json.dumps(self.history))

    @staticmethod
    def ranks(folder: str) -> list[dict]:
        """What every rank reported, by rank."""
        return sorted((json.loads(p.read_text()) for p in Path(folder).glob("rank*.json")),
                      key=lambda r: r["rank"])

    @staticmethod
    def read(folder: str, net: nn.Module) -> tuple[int, float, list[dict]]:
        """Load the best weights into ``net``; ``(best epoch, its val loss, history)``."""
        folder = Path(folder)
        best = {"epoch": -1, "val_loss": float("inf")}
        if (folder / "best.pt").is_file():
            net.load_state_dict(torch.load(folder / "best.pt", weights_only=True))
            best = json.loads((folder / "best.json").read_text())
        history = (json.loads((folder / "history.json").read_text())
                   if (folder / "history.json").is_file() else [])
        return int(best["epoch"]), float(best["val_loss"]), history


@contextlib.contextmanager
def _tensor_sharing(strategy: str):
    """While spawned DDP ranks are started: tensors travel to them through named shared
    memory files (torch's ``file_system`` strategy) instead of passed file descriptors, whose
    rebuild fails on this kind of machine ('unable to resize file ... Invalid argument')."""
    if strategy != "ddp":
        yield
        return
    old = torch.multiprocessing.get_sharing_strategy()
    torch.multiprocessing.set_sharing_strategy("file_system")
    try:
        yield
    finally:
        torch.multiprocessing.set_sharing_strategy(old)


def quiet_lightning() -> None:
    """Lightning's info lines and the warnings that do not apply here (small data sets on
    purpose; a deprecation inside Lightning), in this process; for spawned DDP ranks
    :class:`SpawnedDDP` calls it in each rank."""
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=".*number of training batches.*")
    warnings.filterwarnings("ignore", message=".*treespec.*")


class SpawnedDDP(L.pytorch.strategies.DDPStrategy):
    """Lightning's DDP with ranks started by spawning, quiet in every rank."""

    def setup_environment(self) -> None:
        quiet_lightning()
        super().setup_environment()


def trainer_strategy(strategy: str, accelerator: str):
    """The Trainer's ``strategy`` for the ``strategy`` parameter.

    ``ddp``: data-parallel ranks started by spawning (``devices`` processes; gloo on CPU),
    never by re-running the command line as Lightning's plain ``ddp`` launcher does: a
    pipeline command must not run twice. Each rank trains on its shard of every epoch and
    the gradients are averaged, so the same config scales from CPU processes to GPUs."""
    if strategy == "auto":
        return "auto"
    return SpawnedDDP(start_method="spawn",
                      process_group_backend="gloo" if accelerator == "cpu" else None)


class DeepModel(OutlierModel):
    """Shared wrapper for the torch models; subclasses name the network and the layout."""

    DEFAULTS = {
        "window_length": 10,
        "max_gap_s": DEFAULT_MAX_GAP_S,
        "hidden": 64,
        "dropout": 0.0,
        "max_epochs": 10,
        "patience": 2,
        "batch_size": 256,
        "lr": 2e-3,
        "weight_decay": 1e-4,
        "reg_weight": 0.5,
        "pos_weight": "auto",
        "gradient_clip_val": 1.0,
        "val_fraction": 0.15,
        "accelerator": "cpu",
        "devices": 1,
        "strategy": "auto",
        "checkpoint_dir": None,
        "num_threads": 0,  # > 0: torch.set_num_threads for training
    }

    def _validate(self, params):
        for k in ("window_length", "hidden", "max_epochs", "batch_size"):
            if params[k] < 1:
                raise ValueError(f"model '{self.kind}': parameter '{k}' must be >= 1")
        pw = params["pos_weight"]
        if not (pw in ("auto", None) or isinstance(pw, (int, float)) and pw > 0):
            raise ValueError(f"model '{self.kind}': parameter 'pos_weight' must be 'auto', "
                             f"None or a positive number, got {pw!r}")
        if not 0 < params["val_fraction"] < 1:
            raise ValueError(f"model '{self.kind}': parameter 'val_fraction' must be in (0, 1)")
        if params["strategy"] not in STRATEGIES:
            raise ValueError(f"model '{self.kind}': parameter 'strategy' must be one of "
                             f"{list(STRATEGIES)}, got {params['strategy']!r}")
        if params["devices"] < 1:
            raise ValueError(f"model '{self.kind}': parameter 'devices' must be >= 1")

    def window_length(self) -> int:
        return int(self.params["window_length"])

    def _make_net(self) -> nn.Module:
        raise NotImplementedError

    # ---------------------------------------------------------------- data
    def _encode(self, df):
        t, g = self.params["window_length"], self.params["max_gap_s"]
        if self.layout == "track_window":
            x, m = track_windows(df, t, self.feature_names_, g)
            return {"x": x, "mask": m}, None
        es = epoch_sets(df, t, self.feature_names_, g)
        return {"x": es.x, "mask": es.mask}, es.rows

    def _tensors(self, df):
        arrays, rows = self._encode(df)
        y = df[LABEL_COLUMN].to_numpy(bool).astype(np.float32)
        e = ((df[TARGET_COLUMN].to_numpy(np.float64) - self.err_mean_) / self.err_std_)
        e = e.astype(np.float32)
        if rows is None:
            valid = np.ones(len(df), dtype=bool)
        else:
            valid = rows >= 0
            y = np.where(valid, y[np.maximum(rows, 0)], 0.0).astype(np.float32)
            e = np.where(valid, e[np.maximum(rows, 0)], 0.0).astype(np.float32)
        return tuple(torch.from_numpy(np.ascontiguousarray(a))
                     for a in (arrays["x"], arrays["mask"], y, e, valid))

    # ---------------------------------------------------------------- fit
    def _fit(self, train, val):
        p = self.params
        if p["num_threads"] > 0:
            torch.set_num_threads(p["num_threads"])
        if val is None or not len(val):
            # the last epochs of every drive validate (no gap: both are training data)
            fr = (1 - p["val_fraction"], p["val_fraction"])
            train, val = TimeSplit.from_frames([train], fr, guard_s=0.0).split(train).values()
        L.seed_everything(p["seed"], workers=True, verbose=False)
        x = train.loc[:, list(self.feature_names_)].to_numpy(np.float32).astype(np.float64)
        sd = x.std(axis=0)
        self.mean_ = x.mean(axis=0)
        self.std_ = np.where(sd > 1e-12, sd, 1.0)
        e = train[TARGET_COLUMN].to_numpy(np.float64)
        self.err_mean_ = float(e.mean())
        self.err_std_ = float(e.std()) if e.std() > 1e-12 else 1.0
        y = train[LABEL_COLUMN].to_numpy(bool)
        pw = p["pos_weight"]
        if pw == "auto":
            pw = float((~y).sum() / max(y.sum(), 1))
        elif pw is None:
            pw = 1.0
        self.pos_weight_ = float(pw)

        net = self._make_net()
        net.norm.mean.copy_(torch.as_tensor(self.mean_, dtype=torch.float32))
        net.norm.std.copy_(torch.as_tensor(self.std_, dtype=torch.float32))
        module = OutlierLitModule(net, p["lr"], p["weight_decay"], p["reg_weight"], pw)
        gen = torch.Generator().manual_seed(p["seed"])
        tr = torch.utils.data.TensorDataset(*self._tensors(train))
        va = torch.utils.data.TensorDataset(*self._tensors(val))
        bs = self._batch_size()
        if p["strategy"] == "ddp":
            # each rank takes its share of the global batch, so one optimiser step sees
            # about the same number of samples as with one process
            bs = max(1, -(-bs // p["devices"]))
        tl = torch.utils.data.DataLoader(tr, batch_size=bs, shuffle=True, generator=gen)
        vl = torch.utils.data.DataLoader(va, batch_size=max(bs, 1024))
        with tempfile.TemporaryDirectory(prefix="gnss-outliers-fit-") as folder:
            callbacks = [_BestWeights(folder),
                         L.pytorch.callbacks.EarlyStopping("val_loss", patience=p["patience"],
                                                           mode="min")]
            if p["checkpoint_dir"]:
                callbacks.append(L.pytorch.callbacks.ModelCheckpoint(
                    dirpath=str(p["checkpoint_dir"]), monitor="val_loss", save_top_k=1,
                    filename=f"{self.kind}-{{epoch}}-{{val_loss:.4f}}"))
            with warnings.catch_warnings(), _tensor_sharing(p["strategy"]):
                quiet_lightning()
                trainer = L.Trainer(
                    max_epochs=p["max_epochs"], accelerator=p["accelerator"],
                    devices=p["devices"],
                    strategy=trainer_strategy(p["strategy"], p["accelerator"]),
                    deterministic=True, logger=False, enable_progress_bar=False,
                    enable_model_summary=False, enable_checkpointing=bool(p["checkpoint_dir"]),
                    callbacks=callbacks, gradient_clip_val=p["gradient_clip_val"],
                    default_root_dir=str(p["checkpoint_dir"]) if p["checkpoint_dir"] else None,
                    num_sanity_val_steps=0)
                trainer.fit(module, tl, vl)
            self.best_epoch_, self.best_val_loss_, self.history_ = _BestWeights.read(folder,
                                                                                     net)
            self.ranks_ = _BestWeights.ranks(folder)
        self.epochs_run_ = len(self.history_)
        self.head_ = OutputHead(net.cpu(), self.err_mean_, self.err_std_).eval()

    def _batch_size(self) -> int:
        return int(self.params["batch_size"])

    # ---------------------------------------------------------------- predict
    def _predict_arrays(self, arrays):
        x, m = arrays["x"], arrays["mask"]
        chunk = max(1, 8192 // (int(np.prod(x.shape[1:-2])) if x.ndim > 3 else 1))
        ps, es = [], []
        with torch.no_grad():
            for i in range(0, len(x), chunk):
                p, e = self.head_(torch.from_numpy(np.ascontiguousarray(x[i:i + chunk])),
                                  torch.from_numpy(np.ascontiguousarray(m[i:i + chunk])))
                ps.append(p.numpy())
                es.append(e.numpy())
        if not ps:
            shape = x.shape[:-2]
            return np.zeros(shape), np.zeros(shape)
        return np.concatenate(ps), np.concatenate(es)

    # ---------------------------------------------------------------- persistence
    def normalisation(self):
        return {"method": "standardise", "fitted_on": "training rows", "applied_in": "onnx_graph",
                "mean": self.mean_.tolist(), "std": self.std_.tolist(),
                "target": {"column": TARGET_COLUMN, "mean": self.err_mean_,
                           "std": self.err_std_}}

    def native_state(self):
        buf = io.BytesIO()
        torch.save(self.head_.state_dict(), buf)
        state = {"mean": self.mean_.tolist(), "std": self.std_.tolist(),
                 "err_mean": self.err_mean_, "err_std": self.err_std_,
                 "pos_weight": self.pos_weight_, "best_epoch": self.best_epoch_,
                 "best_val_loss": self.best_val_loss_, "epochs_run": self.epochs_run_,
                 "history": self.history_}
        return state, {"state_dict.pt": buf.getvalue()}

    def restore_native(self, state, files):
        self.mean_ = np.asarray(state["mean"], np.float64)
        self.std_ = np.asarray(state["std"], np.float64)
        self.err_mean_, self.err_std_ = float(state["err_mean"]), float(state["err_std"])
        self.pos_weight_ = float(state["pos_weight"])
        self.best_epoch_ = int(state["best_epoch"])
        self.best_val_loss_ = float(state["best_val_loss"])
        self.epochs_run_ = int(state["epochs_run"])
        self.history_ = list(state.get("history", []))
        head = OutputHead(self._make_net(), self.err_mean_, self.err_std_)
        sd = torch.load(io.BytesIO(files["state_dict.pt"]), weights_only=True)
        head.load_state_dict(sd)
        self.head_ = head.eval()

    def _dummy_inputs(self):
        t, f = self.window_length(), len(self.feature_names_)
        shape = (3, t) if self.layout == "track_window" else (2, 3, t)
        x = torch.zeros(*shape, f)
        m = torch.ones(*shape, dtype=torch.bool)
        m[..., 0] = False
        return x, m

    def onnx_model(self):
        x, m = self._dummy_inputs()
        if self.layout == "track_window":
            axes = {"x": {0: "N"}, "mask": {0: "N"}, OUTPUT_NAMES[0]: {0: "N"},
                    OUTPUT_NAMES[1]: {0: "N"}}
        else:
            axes = {"x": {0: "E", 1: "S"}, "mask": {0: "E", 1: "S"},
                    OUTPUT_NAMES[0]: {0: "E", 1: "S"}, OUTPUT_NAMES[1]: {0: "E", 1: "S"}}
        buf = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(self.head_.eval(), (x, m), buf, input_names=["x", "mask"],
                              output_names=list(OUTPUT_NAMES), dynamic_axes=axes,
                              opset_version=ONNX_OPSET, dynamo=False)
        return onnx.load_from_string(buf.getvalue())


class LSTMModel(DeepModel):
    """LSTM baseline (Zhang et al. 2021): per-satellite windows (N, T, F)."""

    kind = "lstm"
    layout = "track_window"
    DEFAULTS = {**DeepModel.DEFAULTS, "lstm_layers": 1}

    def _make_net(self):
        p = self.params
        return LSTMNet(len(p["feature_names"]), p["hidden"], p["lstm_layers"], p["dropout"])


class TELSTMModel(DeepModel):
    """TE-LSTM (Zhang, Wang, Vallery 2023): epoch sets (E, S, T, F); ``batch_size`` counts
    epochs."""

    kind = "te_lstm"
    layout = "epoch_set"
    DEFAULTS = {**DeepModel.DEFAULTS, "hidden": 32, "d_model": 32, "heads": 4,
                "attn_layers": 1, "bidirectional": False, "batch_size": 32}

    def _validate(self, params):
        super()._validate(params)
        if params["d_model"] % params["heads"]:
            raise ValueError(f"model '{self.kind}': parameter 'd_model' ({params['d_model']}) "
                             f"must be divisible by 'heads' ({params['heads']})")

    def _make_net(self):
        p = self.params
        return TELSTMNet(len(p["feature_names"]), p["d_model"], p["heads"], p["attn_layers"],
                         p["hidden"], p["bidirectional"], p["dropout"])
