"""Torch networks predicting NLOS (logit) and pseudorange error jointly from causal windows.

Both networks take *raw-unit* windows and standardise inside (buffers ``mean``/``std`` fitted
on training rows), multiply by the mask so padded slots are exactly zero, and append the mask
as an extra input channel. They return ``(logit, err_std)``: the NLOS logit and the error in
standard units of the training ``pr_error_m``; :class:`OutputHead` maps these to
``(p_nlos, pr_error_pred_m)`` for prediction and export.

- :class:`LSTMNet` (baseline after Zhang et al. 2021): fully connected embedding -> LSTM over
  the window of one satellite -> fully connected heads. Input (N, T, F), mask (N, T).
- :class:`TELSTMNet` (after Zhang, Wang, Vallery, ITSC 2023): per window step, transformer
  style self-attention across the satellites visible at that epoch (masked, no positional
  code: satellites are a set), then a (Bi-)LSTM over time per satellite, then heads.
  Input (E, S, T, F), mask (E, S, T); outputs (E, S).

Unstated sizes (hidden width, heads, layers) are constructor arguments.
"""

from __future__ import annotations

import math

import torch
from torch import nn

_NEG = -1.0e4  # additive attention mask: finite so an all-padded row gives no NaN


class _Standardise(nn.Module):
    def __init__(self, n_features: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))

    def forward(self, x, mask):
        m = mask.to(x.dtype).unsqueeze(-1)
        z = (x - self.mean) / self.std * m
        return torch.cat([z, m], dim=-1)


def _heads(d_in: int, hidden: int):
    def head():
        return nn.Sequential(nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, 1))
    return head(), head()


class LSTMNet(nn.Module):
    """FC embedding + LSTM + FC heads; see the module docstring."""

    def __init__(self, n_features: int, hidden: int = 64, lstm_layers: int = 1,
                 dropout: float = 0.0):
        super().__init__()
        self.norm = _Standardise(n_features)
        self.embed = nn.Sequential(nn.Linear(n_features + 1, hidden), nn.ReLU())
        self.lstm = nn.LSTM(hidden, hidden, num_layers=lstm_layers, batch_first=True,
                            dropout=dropout if lstm_layers > 1 else 0.0)
        self.cls_head, self.reg_head = _heads(hidden, max(hidden // 2, 4))

    def forward(self, x, mask):
        h = self.embed(self.norm(x, mask))
        out, _ = self.lstm(h)
        last = out[:, -1]
        return self.cls_head(last).squeeze(-1), self.reg_head(last).squeeze(-1)


class SatelliteAttention(nn.Module):
    """Post-norm transformer encoder layer over the satellite axis with a key mask."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float = 0.0):
        super().__init__()
        if d % heads:
            raise ValueError(f"attention width {d} is not divisible by heads {heads}")
        self.h, self.dh = heads, d // heads
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.ReLU(), nn.Linear(ff, d))
        self.n1, self.n2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, h, key_mask):
        # h (B, S, d); key_mask (B, S) bool
        b, s, d = h.shape
        q, k, v = self.qkv(h).reshape(b, s, 3, self.h, self.dh).permute(2, 0, 3, 1, 4)
        scores = q @ k.transpose(-1, -2) / math.sqrt(self.dh)
        bias = (1.0 - key_mask.to(h.dtype)) * _NEG
        a = torch.softmax(scores + bias[:, None, None, :], dim=-1)
        o = (a @ v).transpose(1, 2).reshape(b, s, d)
        h = self.n1(h + self.drop(self.proj(o)))
        return self.n2(h + self.drop(self.ff(h)))


class TELSTMNet(nn.Module):
    """Attention across satellites per epoch + (Bi-)LSTM over time; see the module docstring."""

    def __init__(self, n_features: int, d_model: int = 32, heads: int = 4, attn_layers: int = 1,
                 hidden: int = 32, bidirectional: bool = False, dropout: float = 0.0):
        super().__init__()
        self.norm = _Standardise(n_features)
        self.embed = nn.Linear(n_features + 1, d_model)
        self.attn = nn.ModuleList(SatelliteAttention(d_model, heads, 2 * d_model, dropout)
                                  for _ in range(attn_layers))
        self.lstm = nn.LSTM(d_model, hidden, batch_first=True, bidirectional=bidirectional)
        d_out = hidden * (2 if bidirectional else 1) * 2
        self.cls_head, self.reg_head = _heads(d_out, max(hidden // 2, 4))

    def forward(self, x, mask):
        e, s, t, f = x.shape
        h = self.embed(self.norm(x, mask))                      # (E, S, T, d)
        d = h.shape[-1]
        h = h.permute(0, 2, 1, 3).reshape(e * t, s, d)          # attend across satellites
        km = mask.permute(0, 2, 1).reshape(e * t, s)
        for layer in self.attn:
            h = layer(h, km)
        h = h.reshape(e, t, s, d).permute(0, 2, 1, 3).reshape(e * s, t, d)
        m = mask.reshape(e * s, t).to(h.dtype)
        h = h * m.unsqueeze(-1)
        out, _ = self.lstm(h)
        pooled = (out * m.unsqueeze(-1)).sum(1) / m.sum(1, keepdim=True).clamp_min(1.0)
        z = torch.cat([out[:, -1], pooled], dim=-1)
        logit = self.cls_head(z).reshape(e, s)
        err = self.reg_head(z).reshape(e, s)
        return logit, err


class OutputHead(nn.Module):
    """Wraps a network: ``(x, mask) -> (p_nlos, pr_error_pred_m)`` in metres."""

    def __init__(self, net: nn.Module, err_mean: float, err_std: float):
        super().__init__()
        self.net = net
        self.register_buffer("err_mean", torch.tensor(float(err_mean)))
        self.register_buffer("err_std", torch.tensor(float(err_std)))

    def forward(self, x, mask):
        logit, err = self.net(x, mask)
        return torch.sigmoid(logit), err * self.err_std + self.err_mean
