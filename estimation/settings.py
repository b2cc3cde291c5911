"""Tuning of the localizer: every setting of the problem and of its solvers, in one place."""

from __future__ import annotations

from dataclasses import dataclass, field

from . import graph as G
from .registry import SOLVER_NAMES


@dataclass
class LocalizerSettings:
    """Tuning of the localizer (units in the names). The defaults are the configuration that
    measured best over the real and generated drives (``docs/localizer.md``, "Defaults")."""

    motion_q_m2ps3: float = 1.0
    #: receiver clock bias and drift random walks: a TCXO's clock is predictable over seconds
    #: (libRSF's constant-drift model: 0.1 m and 0.01 m/s per 0.2-s epoch); 1 m^2/s and
    #: 1 m^2/s^3 left the clock free to take up common NLOS delays (with two window steps and
    #: the split heading: TST online 5.2 -> 4.5 m, one-sided Cauchy 50 %; docs/localizer.md)
    clock_bias_q_m2ps: float = 0.05
    clock_drift_q_m2ps3: float = 5e-4
    use_odometry: bool = True
    vertical_velocity_sigma_mps: float | None = 1.0
    fixed_lag_s: float = 10.0
    #: Online window in epochs (None: ``fixed_lag_s`` seconds). Epochs, not seconds, bound
    #: the per-epoch cost whatever the rate (5 Hz Berlin: 10 s would be 50 epochs).
    fixed_lag_epochs: int | None = 8
    # ISAM2 keeps a slot for every factor it ever removed, so its cost creeps up over a long
    # drive (3.5 -> 7.6 ms per epoch over an hour); a fresh smoother every so many epochs,
    # started from the prediction with these prior sigmas, keeps the cost flat.
    restart_every_epochs: int | None = 600
    restart_sigmas: tuple[float, float, float, float] = (1.0, 0.3, 1.0, 0.1)
    max_iterations: int = 50
    #: online estimator (``registry.ONLINE_SOLVERS``): 'window' (the last ``window_s``
    #: seconds re-solved by ``window_iterations`` Gauss-Newton steps at every epoch,
    #: ``window.py``) or 'fixed_lag' (ISAM2 over ``fixed_lag_epochs``, ``fixed_lag.py``)
    online_solver: str = "window"
    window_s: float = 30.0
    window_iterations: int = 2
    #: window solver: a shared mixture is fitted to the residuals of the window's epochs at
    #: least this old (s), re-solved with the satellites that followed them
    mixture_fit_delay_s: float = 0.0
    online_extra_updates: int = 1
    #: ISAM2 relinearisation thresholds (position m, velocity m/s, clock m, drift m/s) and
    #: the number of updates between relinearisation checks.
    relinearize_m: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.05)
    relinearize_skip: int = 1
    max_noise_rounds: int = 4
    elevation_mask_deg: float = 0.0
    #: a-priori sigma from the source's ``pr_var_m2`` (True) or the C/N0 model (False: on
    #: Berlin the libRSF variances, 25-196 m^2 nearly flat in C/N0, cost 4-9 m of accuracy)
    use_source_variance: bool = False
    min_sats: int = 4
    gross_error_m: float = 1000.0
    divergence_step_m: float = 300.0
    divergence_wls_m: float = 500.0
    jump_threshold_m: float = 3000.0
    prior_position_sigma_m: float = 30.0
    prior_velocity_sigma_mps: float = 10.0
    prior_clock_sigma_m: float = 100.0
    prior_drift_sigma_mps: float = 10.0
    warm_start_gaussian: bool = True
    #: window solver: a range-rate row per pseudorange with a Doppler measurement (its
    #: satellite's velocity known), on the velocity state, the epoch's common rate (receiver
    #: clock drift, a phone's frequency offset) eliminated per epoch; robust with a Cauchy of
    #: ``doppler_cauchy_efficiency`` % (None: Gaussian). The other solvers ignore Doppler.
    use_doppler: bool = True
    doppler_cauchy_efficiency: float | None = 95.0
    #: online: an epoch whose pseudoranges exceed its unknowns (position, one clock per
    #: constellation) by fewer than this is solved Gaussian (None: never). Without
    #: redundancy a kernel cannot tell an outlier from geometry and only throws the geometry
    #: away: on the HK 2021 NovAtel drives, with 4-5 satellites, the robust variants then
    #: followed the motion model 200 m off for tens of seconds (docs/localizer.md).
    robust_min_redundancy: int | None = 2
    #: online: Gaussian pseudoranges for this long after a (re)start of the smoother, the
    #: online counterpart of the batch's Gaussian warm start (a robust kernel started far
    #: off down-weights every satellite alike and follows the motion model for tens of s)
    online_warmup_s: float = 10.0
    # Lock-on guard (online): when more than lock_on_fraction of an epoch's pseudoranges sit
    # beyond lock_on_sigma of the noise their model gives them at the solution (a mixture:
    # the component it chose), the model has rejected the satellites rather than the
    # outliers (a redescending kernel after a poor prediction, a mixture that locked onto
    # the wrong satellites); the epoch is re-solved Gaussian first, then with its model from
    # there (a one-epoch graduated non-convexity). Only when the solution is also
    # lock_on_wls_m away from the epoch's own WLS fix: a bias common to every satellite (all
    # weights rightly zero) leaves the position near WLS (LocalizationProblem.locked_on).
    lock_on_sigma: float = 3.0
    lock_on_fraction: float | None = 0.5
    lock_on_wls_m: float = 15.0
    odometry_noise: G.OdometryNoise = field(default_factory=G.OdometryNoise)
    #: One-sided innovation gate (None: off; on Berlin it took the online Cauchy 22 -> 15 m). Before a solve, the residuals of an epoch at the
    #: predicted state (online: previous estimate propagated by the motion model; batch: the
    #: Gaussian warm start, then each robust round) are taken relative to a low quantile per
    #: constellation, which a receiver clock pulled by NLOS cannot move much; a satellite
    #: more than ``innovation_gate_m`` + ``innovation_gate_sigma`` x sigma *above* it is left
    #: out of that epoch. One-sided because NLOS and multipath only delay the signal. At
    #: least ``min_sats`` satellites stay in.
    innovation_gate_m: float | None = 10.0
    innovation_gate_sigma: float = 3.0
    innovation_quantile: float = 0.3
    #: batch: extra robust solves, each after re-gating at the previous solve's residuals
    gate_rounds: int = 1
    #: gate the models that learn per-satellite biases (``ungated``: MH-GMM, GMM, the prior
    #: strategy) too; off: they learn the biases the gate would hide from them
    gate_adaptive: bool = False
    #: with ``gate_adaptive`` off: the ungated models' own, looser gate (m; None: none), which
    #: hides from them only the pseudoranges too far off to be a bias worth learning
    ungated_gate_m: float | None = None
    #: with ``gate_adaptive`` off: gate the ungated models on their residuals less the bias
    #: each has learned for the satellite (``learned_offset_m``), so that the gate hides from
    #: them only what their learned biases do not explain; at ``ungated_gate_m`` when set,
    #: else at the common ``innovation_gate_m``
    gate_learned: bool = False

    def __post_init__(self):
        if self.online_solver not in SOLVER_NAMES:
            raise ValueError(f"online_solver must be one of {SOLVER_NAMES}, got "
                             f"'{self.online_solver}'")
        if self.window_s <= 0 or self.window_iterations < 1:
            raise ValueError(f"window_s must be > 0 s and window_iterations >= 1, got "
                             f"{self.window_s} and {self.window_iterations}")

    def gate_m(self, ungated: bool) -> float | None:
        """The innovation gate (m) of a noise model (``ungated``: one that learns
        per-satellite biases); None: no gate."""
        if self.innovation_gate_m is None:
            return None
        if ungated and not self.gate_adaptive:
            if self.ungated_gate_m is None and self.gates_learned_offsets(ungated):
                return self.innovation_gate_m
            return self.ungated_gate_m
        return self.innovation_gate_m

    def gates_learned_offsets(self, ungated: bool) -> bool:
        """Whether the gate of a noise model (``ungated``: one that learns per-satellite
        biases) tests its residuals less the biases it learned (``gate_learned``; the
        adaptive gate tests the residuals themselves)."""
        return ungated and self.gate_learned and not self.gate_adaptive

    def process_noise(self) -> G.ProcessNoise:
        return G.ProcessNoise(motion_q=self.motion_q_m2ps3, clock_bias_q=self.clock_bias_q_m2ps,
                              clock_drift_q=self.clock_drift_q_m2ps3)

