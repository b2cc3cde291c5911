"""How learned predictions enter the localizer: four strategies over any base variant.

A prediction per pseudorange (``p_nlos`` in [0, 1] and ``pr_error_pred_m``, the expected
measured-minus-modelled error in metres; PREDICTIONS schema) changes the localizer's input
through the per-satellite hooks of the observations table (``exclude``, ``sigma_scale``,
``pr_correction_m``, read by ``graph.prepare_epochs``) or, for ``prior``, the noise model:

``exclude``  drop pseudoranges with p_nlos > threshold (the decision threshold from the model
             manifest), but never below ``min_sats`` per epoch: the lowest-p ones are kept.
``inflate``  σ² ← σ² + p_nlos · e_pred² + p_nlos · σ_nlos², i.e. the a-priori variance plus the
             expected extra variance of an NLOS error of predicted size (``σ_nlos`` covers the
             regression's own uncertainty); applied as ``sigma_scale`` = sqrt(σ_new² / σ²).
``correct``  subtract the predicted error, weighted by p_nlos: ρ ← ρ − p_nlos · e_pred
             (``pr_correction_m``; weight 1 when ``correct_weighted`` is False).
``prior``    the prediction is the prior of the two-hypothesis selector (see
             :class:`PriorNoise`): P(d = 0, outlier) = p_nlos, P(d = 1, inlier) = 1 − p_nlos.

Any strategy combines with any base variant (``variants.make_noise``): the hooks act on
the measurements and leave the noise model as it is; ``prior`` wraps it. Each strategy is a
``Strategy`` in ``STRATEGY_CLASSES``, named in ``registry.STRATEGIES``.

A pseudorange without a prediction (its features were not finite, or the predictions table
lacks it) follows ``StrategySettings.missing`` (``MISSING_POLICIES``; default 'base': the
row is left as the base variant has it); ``apply_strategy`` marks those rows
(``prediction_missing``) and the localize stage logs and counts them.

Causality (online use): the features of epoch t (el, az, C/N0, the WLS residual of that
epoch and the windowed RSS behind it) are computed per epoch from data up to t, so
predictions computed for a whole table equal those computed epoch by epoch; the
predictor's track windows only look backwards (``OnlinePredictor``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np
import pandas as pd

from gnss_outliers.features.errors import MissingDataError

from .kernels import tuning_constant
from .mixtures import MHGMMNoise, WindowedMixtures
from .mpma import mpma_inlier
from .noise_models import EpochContext, FactorNoise, Kernel, PseudorangeNoise
from .registry import STRATEGIES, STRATEGY_NAMES, load
from .sigma import pseudorange_sigma
from .variants import make_noise

PRIOR_COLUMN = "p_nlos_prior"
#: True on the rows of the observations that no prediction matched
MISSING_COLUMN = "prediction_missing"


#: what a pseudorange without a prediction gets (``StrategySettings.missing``)
MISSING_POLICIES = {
    "base": "left to the base variant: not excluded, not inflated, not corrected, an "
            "uninformative prior (0.5)",
    "los": "taken as line of sight: p_nlos = 0 and no predicted error",
    "exclude": "left out of the solve",
    "error": "refused: the run stops with an error naming the rows",
}


@dataclass(frozen=True)
class StrategySettings:
    """threshold: p_nlos above which ``exclude`` drops a pseudorange (None: the model's own
    decision threshold, else 0.5); min_sats: satellites ``exclude`` always keeps per epoch;
    sigma_nlos_m: the regression uncertainty added to an inflated σ (m); max_inflation:
    cap on σ_new/σ; correct_weighted: ``correct`` subtracts p·e (True) or e (False);
    max_correction_m: |correction| cap (m); prior_floor: clip of p_nlos in the prior;
    missing: what a pseudorange without a prediction gets (``MISSING_POLICIES``)."""

    threshold: float | None = None
    min_sats: int = 5
    sigma_nlos_m: float = 0.0
    max_inflation: float = 100.0
    correct_weighted: bool = True
    max_correction_m: float = 200.0
    prior_floor: float = 0.05
    missing: str = "base"

    def __post_init__(self):
        if self.missing not in MISSING_POLICIES:
            raise ValueError(f"missing must be one of {', '.join(MISSING_POLICIES)}, got "
                             f"'{self.missing}'")
        if self.threshold is not None and not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"threshold must lie in [0, 1], got {self.threshold}")
        if self.min_sats < 0 or not 0.0 <= self.prior_floor < 0.5:
            raise ValueError(f"min_sats must be >= 0 and prior_floor in [0, 0.5), got "
                             f"{self.min_sats} and {self.prior_floor}")

    @classmethod
    def from_dict(cls, values: dict | None) -> StrategySettings:
        """Settings from a mapping (a config's ``stages.localize.strategy``, the API's
        ``strategy_settings``); an unknown field is refused with a ValueError naming the
        known ones."""
        values = dict(values or {})
        known = [f.name for f in fields(cls)]
        bad = sorted(set(values) - set(known))
        if bad:
            raise ValueError(f"unknown strategy setting(s) {bad}; known: {', '.join(known)}")
        return cls(**values)


def attach_predictions(observations: pd.DataFrame, predictions: pd.DataFrame) -> pd.DataFrame:
    """``observations`` with ``p_nlos`` and ``pr_error_pred_m`` merged in by (time, sv) and
    ``prediction_missing`` (True where no prediction matched; p_nlos and pr_error_pred_m
    NaN there: what they get is the strategy settings' ``missing`` policy)."""
    obs = observations.drop(columns=[c for c in ("p_nlos", "pr_error_pred_m",
                                                 MISSING_COLUMN) if c in observations.columns])
    pred = predictions[["time_gps_s", "sv_id", "p_nlos", "pr_error_pred_m"]]
    out = obs.merge(pred, on=["time_gps_s", "sv_id"], how="left", validate="one_to_one")
    p = out["p_nlos"].to_numpy(np.float64)
    out[MISSING_COLUMN] = ~np.isfinite(p)
    out["p_nlos"] = np.clip(p, 0.0, 1.0)
    return out


def _epoch_rank(times: np.ndarray, p: np.ndarray) -> np.ndarray:
    """1-based rank of each row's p within its epoch (ascending, ties by row order)."""
    order = np.lexsort((p, times))
    t_sorted = times[order]
    first = np.r_[True, t_sorted[1:] != t_sorted[:-1]]
    start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order)) - start + 1
    return rank


class Strategy(ABC):
    """One way a prediction enters the localizer (a row of ``STRATEGY_CLASSES``, named in
    ``registry.STRATEGIES``): ``apply`` sets the observation hooks from p_nlos and the
    predicted error of every row; ``noise`` wraps the base variant's noise model (default:
    the base itself). ``neutral_p_nlos``: the p_nlos that leaves a row as the base variant
    has it (the ``missing='base'`` policy gives it to rows without a prediction)."""

    name: str
    neutral_p_nlos: float = 0.0

    @abstractmethod
    def apply(self, obs: pd.DataFrame, p: np.ndarray, e: np.ndarray,
              settings: StrategySettings, model_threshold: float | None) -> pd.DataFrame:
        """``obs`` (a copy with the predictions attached) with the strategy's hook columns
        set from ``p`` (p_nlos) and ``e`` (predicted error, m), one per row."""

    def noise(self, base: PseudorangeNoise, settings: StrategySettings) -> PseudorangeNoise:
        return base


class Exclude(Strategy):
    """Drop the rows above the threshold, keeping the ``min_sats`` lowest per epoch."""

    name = "exclude"

    def apply(self, obs, p, e, settings, model_threshold):
        thr = settings.threshold if settings.threshold is not None else (
            model_threshold if model_threshold is not None else 0.5)
        rank = _epoch_rank(obs["time_gps_s"].to_numpy(np.float64), p)
        drop = (p > thr) & (rank > settings.min_sats)
        prior = obs["exclude"].fillna(False).to_numpy(bool) if "exclude" in obs else False
        obs["exclude"] = drop | prior
        return obs


class Inflate(Strategy):
    """σ² + p·e² + p·σ_nlos², as ``sigma_scale`` (capped at ``max_inflation``)."""

    name = "inflate"

    def apply(self, obs, p, e, settings, model_threshold):
        base = obs.drop(columns=["sigma_scale"]) if "sigma_scale" in obs else obs
        sigma = pseudorange_sigma(base)
        var = sigma ** 2 + p * e ** 2 + p * settings.sigma_nlos_m ** 2
        scale = np.minimum(np.sqrt(var) / sigma, settings.max_inflation)
        if "sigma_scale" in obs:
            old = obs["sigma_scale"].to_numpy(np.float64)
            scale = scale * np.where(np.isfinite(old) & (old > 0), old, 1.0)
        obs["sigma_scale"] = scale
        return obs


class Correct(Strategy):
    """Subtract p·e (or e) from the pseudorange, capped at ``max_correction_m``."""

    name = "correct"

    def apply(self, obs, p, e, settings, model_threshold):
        corr = (p * e) if settings.correct_weighted else e
        corr = np.clip(corr, -settings.max_correction_m, settings.max_correction_m)
        if "pr_correction_m" in obs:
            old = obs["pr_correction_m"].to_numpy(np.float64)
            corr = corr + np.where(np.isfinite(old), old, 0.0)
        obs["pr_correction_m"] = corr
        return obs


class Prior(Strategy):
    """p_nlos as the prior of the two-hypothesis selector (``PriorNoise``)."""

    name = "prior"
    neutral_p_nlos = 0.5

    def apply(self, obs, p, e, settings, model_threshold):
        obs[PRIOR_COLUMN] = np.clip(p, settings.prior_floor, 1.0 - settings.prior_floor)
        return obs

    def noise(self, base, settings):
        return PriorNoise(base, settings.prior_floor)


def apply_strategy(strategy: str, observations: pd.DataFrame, predictions: pd.DataFrame,
                   settings: StrategySettings = StrategySettings(),
                   model_threshold: float | None = None) -> pd.DataFrame:
    """Observations with the hook columns of ``strategy`` set from ``predictions``.

    Returns a new frame with ``prediction_missing`` (rows no prediction matched, treated by
    ``settings.missing``); for ``prior`` the column ``p_nlos_prior`` is added (the noise
    model reads it through :class:`PriorNoise`)."""
    impl = strategy_of(strategy)
    obs = attach_predictions(observations, predictions)
    missing = obs[MISSING_COLUMN].to_numpy(bool)
    if missing.any() and settings.missing == "error":
        first = obs[missing].iloc[0]
        raise MissingDataError(f"{int(missing.sum())} of {len(obs)} pseudoranges have no "
                               f"prediction (the first: {first['sv_id']} at "
                               f"{first['time_gps_s']:.1f} s) and the strategy settings "
                               f"say missing='error'")
    neutral = 0.0 if settings.missing == "los" else impl.neutral_p_nlos
    p = np.where(missing, neutral, obs["p_nlos"].to_numpy(np.float64))
    e = obs["pr_error_pred_m"].to_numpy(np.float64)
    e = np.where(missing | ~np.isfinite(e), 0.0, e)
    obs = impl.apply(obs, p, e, settings, model_threshold)
    if settings.missing == "exclude" and missing.any():
        prior = obs["exclude"].fillna(False).to_numpy(bool) if "exclude" in obs else False
        obs["exclude"] = missing | prior
    return obs


def strategy_of(name: str) -> Strategy:
    """The registered strategy ``name`` (``registry.STRATEGIES``; ValueError naming the
    valid ones)."""
    try:
        spec = STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy '{name}'; valid: {', '.join(STRATEGY_NAMES)}"
                         ) from None
    return load(spec.ref)()


class PriorNoise(PseudorangeNoise):
    """A base noise model whose outlier/inlier choice is steered by a predicted prior.

    Two hypotheses per pseudorange, as in the paper's MH-GMM: d = 0 (outlier) takes the base
    model's noise when the base is itself robust, else a Cauchy kernel at 95 %
    efficiency; d = 1 (inlier) a Gaussian: for a mixture base its dominant component (mean
    μ_k, precision Λ; with MPMA μ* = μ_k + Δμ in the test and the shift's fixed point
    N(μ_k, Λ⁻¹ + Σ̃) as the factor, ``mpma.py``), otherwise the a-priori σ with μ* = 0.
    With m² = Λ(ε − μ*)² the
    pseudo-likelihoods are p(ε|d=0) ∝ 1 − exp(−m²/2), p(ε|d=1) ∝ exp(−m²/2); with the
    prior P(d = 0) = p_nlos the posterior picks d = 1 exactly when

        (1 − p) exp(−m²/2) > p (1 − exp(−m²/2))   ⇔   m² < −2 ln p,

    which is the base MH-GMM's rule m² < 2 ln 2 at p = ½. The priors arrive via
    :meth:`set_priors` (a lookup by (epoch time, sv)); each call reads those of its epoch
    from the ``EpochContext``.
    """

    iterative = True
    ungated = True

    def __init__(self, base, floor: float = 0.05):
        self.base = base
        self.name = f"{base.name}+prior"
        self.floor = float(floor)
        self._index: dict[float, dict[str, float]] = {}

    def set_priors(self, time_gps_s: np.ndarray, sv_id: Sequence[str], p_nlos: np.ndarray):
        """All priors up front, keyed by (epoch time, sv)."""
        self._index = {}
        for t, s, p in zip(np.asarray(time_gps_s, float), sv_id, np.asarray(p_nlos, float)):
            self._index.setdefault(float(t), {})[str(s)] = float(p)

    def priors(self, ctx: EpochContext) -> np.ndarray:
        """P(d = 0) of each pseudorange of ``ctx`` (0.5 without a prediction), clipped."""
        at = self._index.get(float(ctx.time_gps_s), {})
        p = np.array([at.get(str(s), 0.5) for s in ctx.sv_ids], dtype=np.float64)
        return np.clip(p, self.floor, 1.0 - self.floor)

    def reset(self) -> None:
        self.base.reset()

    def learned_offset_m(self, ctx: EpochContext) -> np.ndarray | None:
        return self.base.learned_offset_m(ctx)

    # -- the PseudorangeNoise contract
    def _inlier_components(self, ctx: EpochContext, residual_m):
        """(μ, variance (m²), m²) of each pseudorange's inlier Gaussian and the squared
        distance its hypothesis test reads (inf without a residual): the base's dominant
        component (none yet: the a-priori σ, μ = 0); with MPMA the test at the MAP-shifted
        mean and the Gaussian the shift's fixed point, N(μ_k, Λ_k⁻¹ + Σ̃) (``mpma.py``)."""
        n = ctx.n
        sigma = np.asarray(ctx.sigma_m, float)
        mu = np.zeros(n)
        var = sigma ** 2
        ready = np.zeros(n, bool)
        if isinstance(self.base, WindowedMixtures):
            ready, w, means, v = self.base.components(ctx)
            k = np.argmax(w, axis=1)
            i = np.arange(n)
            mu = np.where(ready, means[i, k], 0.0)
            var = np.where(ready, v[i, k], var)
        if residual_m is None:
            return mu, var, np.full(n, np.inf)
        res = np.asarray(residual_m, dtype=float)
        m2 = (res - mu) ** 2 / var
        if isinstance(self.base, MHGMMNoise) and self.base.mpma:
            m2_s, var_s = mpma_inlier(res, mu, var, self.base.motion_delta_m)
            m2, var = np.where(ready, m2_s, m2), np.where(ready, var_s, var)
        return mu, var, np.where(np.isfinite(m2), m2, np.inf)

    def _outlier_noise(self, ctx: EpochContext, residual_m) -> list[FactorNoise]:
        sigma = np.asarray(ctx.sigma_m, float)
        if isinstance(self.base, WindowedMixtures):
            return [self.base.guard(s) for s in sigma]
        if self.base.name == "gaussian":
            k = Kernel("cauchy", tuning_constant("cauchy", 95))
            return [FactorNoise(float(s), 0.0, k, 0) for s in sigma]
        return [FactorNoise(f.sigma_m, f.shift_m, f.kernel, 0, f.mixture)
                for f in self.base.factor_noise(ctx, residual_m)]

    def factor_noise(self, ctx: EpochContext, residual_m: np.ndarray | None
                     ) -> list[FactorNoise]:
        p = self.priors(ctx)
        mu, var, m2 = self._inlier_components(ctx, residual_m)
        ready = np.isfinite(mu) & np.isfinite(var)
        if residual_m is None:
            # no residual yet: choose by the prior alone
            d = (ready & (p < 0.5)).astype(int)
        else:
            d = (ready & (m2 < -2.0 * np.log(p))).astype(int)
        outlier = self._outlier_noise(ctx, residual_m)
        out = []
        for i in range(ctx.n):
            if d[i] == 1:
                out.append(FactorNoise(math.sqrt(var[i]), float(mu[i]), Kernel(), 1))
            else:
                out.append(outlier[i])
        return out

    def observe(self, ctx: EpochContext, residual_m) -> None:
        self.base.observe(ctx, residual_m)


def make_strategy_noise(base_variant: str, strategy: str | None,
                        settings: StrategySettings = StrategySettings(), **params):
    """The noise model for ``base_variant`` under ``strategy`` (None: the bare variant)."""
    base = make_noise(base_variant, **params)
    return base if strategy is None else strategy_of(strategy).noise(base, settings)


def variant_label(base_variant: str, strategy: str | None, model: str | None = None) -> str:
    """Row label of a closed-loop variant, e.g. ``xgboost:inflate/cauchy_95``."""
    if not strategy:
        return base_variant
    return f"{model or 'pred'}:{strategy}/{base_variant}"
