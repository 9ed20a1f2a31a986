"""Adaptive TSUKF: the paper's literal eq. (45)–(52) and the robust default.

Both adapt Q^γ through an adaptive factor δ (eq. (50)): P^γ_{k+1|k} = P^γ_k + δ_k Q^γ.

Timing interpretation (both variants). Eq. (50) makes δ_k depend on H_{k+1|k} and P̄^yy_{k+1|k}, which
themselves depend on P^γ_{k+1|k} and so on δ_k. We resolve the circle with a one-step lag: δ is
computed at the end of each update from that step's residual window, H and P̄^yy, and scales Q^γ in the
next prediction. At 100 Hz the lag is 10 ms.

The adaptation stays in Python for both implementations of the step (numpy reference and compiled core,
:mod:`mavhealth.filters.compiled`). It imports no scipy on its hot path: the χ² gate comes from
:func:`mavhealth.filters.chi2.chi2_isf`, and the covariance matching at a divergence uses
:mod:`mavhealth.filters.nnls` (no scipy.optimize, whose import cost ~0.7 s mid-flight).
"""

from __future__ import annotations

from collections import deque
from typing import ClassVar

import numpy as np

from ..estimate.running import CountMedian, median_of
from ..model import Measurement, ModelParams
from .base import FilterConfig
from .chi2 import chi2_isf
from .nnls import forward_substitution, nnls
from .tsukf import TwoStageUKF


class PaperATSUKF(TwoStageUKF):
    """The paper's ATSUKF, read literally.

    * Divergence criterion eq. (45): adapt only when εᵀε > K·tr(E[εεᵀ]), with E[εεᵀ] the bias filter's
      innovation covariance of eq. (46), S = P̄^yy + H P^γ Hᵀ, and ε the residual of eq. (48).
    * Covariance matching eq. (47), (52): δ₀ = tr(C_M − P̄^yy − H P^γ_k Hᵀ) / tr(H Q^γ Hᵀ), where
      C_M = Σ εεᵀ / (M − 1) over the last M residuals (fewer at the start), δ = max(δ₀, 1), eq. (51).
    * The only guard: where the denominator is exactly 0 (H = 0, as at the first steps from β₀ = 0)
      eq. (52) is undefined and δ = 1. Nothing bounds δ otherwise: with Euler discretisation H is tiny
      whenever β is, and δ runs away (this variant exists to reproduce that, not to be used).
    """

    name: ClassVar[str] = "atsukf-paper"

    def __init__(self, model: ModelParams, meas: Measurement, config: FilterConfig, x0,
                 core: str | None = None):
        super().__init__(model, meas, config, x0, core)
        self._sq: deque[float] = deque(maxlen=config.window)  # εᵀε of the window; only traces are needed
        self.diverging = False
        self._ones = np.ones(self.n_motors)  # δ = 1, returned as one object so that it reads as unchanged
        self._ones.setflags(write=False)

    def _adapt(self, e, nu, Ls, S, Pyy, H, P_loe_prev, q_scale):
        ee = float(e @ e)
        self._sq.append(ee)
        self.diverging = ee > self.cfg.div_k * float(S.trace())
        if not self.diverging or len(self._sq) < 2:
            return self._ones
        trace_c = sum(self._sq) / (len(self._sq) - 1)
        num = trace_c - float(np.trace(Pyy)) - float(np.trace(H @ P_loe_prev @ H.T))
        den = float(np.trace(H @ (self._q_loe * q_scale) @ H.T))
        if den <= 0.0:
            return self._ones
        return np.full(self.n_motors, max(num / den, 1.0))


class RobustATSUKF(TwoStageUKF):
    """The default ``atsukf``: the paper's idea (detect divergence, then match covariances to scale
    Q^γ) made robust. Each change answers a failure of the literal filter measured by
    ``bench/paper_scenarios.py``:

    1. **Divergence test on the whitened innovation.** ν = L_S⁻¹ e is standard normal for a consistent
       filter, so Σ ‖ν‖² over the last W = ``gate_window`` steps is χ²(W·m). The test fires when it
       exceeds the 1 − ``p_false`` quantile, a false-trigger rate that is chosen, instead of eq. (45) with
       K = 1, which fires on ~40 % of noise-only steps.
    2. **Covariance matching in the whitened LOE directions, per motor.** With G = L_S⁻¹ H, a Q^γ that
       is δᵢ times too small on motor i adds Σᵢ (δᵢ − 1)·q·gᵢgᵢᵀ to E[ννᵀ] = I. The δᵢ are the
       non-negative least-squares fit of the windowed excess C_ν − I, seen along each gᵢ:
       Σⱼ q (gᵢᵀgⱼ)² (δⱼ − 1) = gᵢᵀ(C_ν − I)gᵢ. This is eq. (50) restricted to the directions the LOE can
       explain (the trace of eq. (52) is dominated by outputs the LOE does not touch), solved jointly
       per motor, so a fault on one motor does not loosen the others.
    3. **Guarded and bounded.** Motors whose direction is unobservable now (q·‖gᵢ‖⁴ below 1e-9 of the
       largest) keep δ = 1; δ ≤ ``adapt_max``.
    4. **One shot, then back to 1.** The factor scales Q^γ for the next prediction only
       (``adapt_decay`` = 0; a value in (0, 1) decays it geometrically instead) and the residual window
       restarts (``gate_reset``): the residuals that the inflated step has explained must not inflate
       it again, which with the literal window of M = 150 keeps Q^γ huge for 1.5 s after a fault and
       lets every motor's estimate wander.
    6. **Gate relative to the filter's own innovation scale.** On a real vehicle with an approximate
       profile the NIS is hundreds, not m, all the time; a fixed χ² gate would then fire at every
       window and keep Q^γ inflated. The gate and the matching divide the whitened innovations by
       s = max(1, median NIS/m over the last ``scale_window`` steps), so they react to a change of the
       mismatch, not to its level. For a consistent filter s = 1 and nothing changes.
    7. **R follows the innovations** (``r_window`` > 0): every ``r_window`` steps R ← R · median(NIS/m)
       of those steps, never below the configured R. A fault lasts a few steps of the window and does
       not move its median; a model that does not fit (a real vehicle logged at 10 Hz, NIS in the
       hundreds) does, and its LOE stops chasing noise it was told was information
       (``bench/real_logs.py``: alerts on the healthy hover 23 → 10). For a consistent filter the
       median is ≈ 1 and R stays as configured.
    5. **LOE kept in [0, 1]** (``constrain_loe``): after each update γ̂ is projected onto the box in
       the metric of P^γ and the state follows through β (:meth:`TwoStageUKF._project_loe`). A loss on
       motor 1 and a gain on its diagonal partner (motor 2 of a QUAD X) roll and pitch the vehicle the
       same way and differ only in yaw and climb, weak signals; without the physical bound the filter
       splits a fault between them (cross-talk of −0.15 on the partner), with it the split is resolved
       towards the only physical explanation.
       The price: a vehicle whose motors are stronger than its profile says shows LOE 0, not a negative
       number; calibrating the profile (or a healthy baseline) is the remedy, not the bound.
    """

    name: ClassVar[str] = "atsukf"

    def __init__(self, model: ModelParams, meas: Measurement, config: FilterConfig, x0,
                 core: str | None = None):
        super().__init__(model, meas, config, x0, core)
        W = config.gate_window
        # whitened innovations (their length varies with the mask)
        self._nu: deque[np.ndarray] = deque(maxlen=W)
        self._nis: deque[float] = deque(maxlen=W)
        self._dims: deque[int] = deque(maxlen=W)
        # χ² quantile of each total number of outputs the window holds, computed when first needed
        self._gate: dict[int, float] = {}
        self.diverging = False
        self._nis_sum = 0.0
        self._dim_sum = 0
        self._nis_per_dim = CountMedian(config.scale_window)  # the last scale_window NIS/m, kept sorted
        self.scale = 1.0
        self._r_base = self._r.copy()
        self.r_scale = 1.0
        self._r_window: list[float] = []
        self.constrain_loe = config.constrain_loe

    def _gate_at(self, dims: int) -> float:
        """The 1 − ``p_false`` quantile of χ²(dims)."""
        gate = self._gate.get(dims)
        if gate is None:
            gate = self._gate[dims] = chi2_isf(self.cfg.p_false, dims)
        return gate

    def _adapt_r(self, nis_per_dim: float) -> None:
        """Change 7 of the class docstring: R ← R · median(NIS/m) every ``r_window`` steps."""
        self._r_window.append(nis_per_dim)
        if len(self._r_window) < self.cfg.r_window:
            return
        # np.median's value (the middle one, or the mean of the two middle), in plain floats: numpy's
        # first median of a process imports numpy.ma, ~20 ms of one filter step mid-flight
        med = median_of(self._r_window)
        self._r_window.clear()
        new = min(max(self.r_scale * med, 1.0), 1e4)
        if abs(new / self.r_scale - 1.0) > 0.2:
            self.r_scale = new
            self._r = self._r_base * new

    def _adapt(self, e, nu, Ls, S, Pyy, H, P_loe_prev, q_scale):
        self._nis_per_dim.append(self.nis / len(nu))
        if self.steps % 10 == 0 and len(self._nis_per_dim) >= 20:
            self.scale = max(1.0, self._nis_per_dim.median())
        if self.cfg.r_window:
            self._adapt_r(self.nis / len(nu))
        W = self._nu.maxlen
        if len(self._nu) == W:
            self._nis_sum -= self._nis[0]
            self._dim_sum -= self._dims[0]
        self._nu.append(nu.copy())  # nu is this step's only (a view, with the compiled core)
        self._nis.append(self.nis)
        self._dims.append(len(nu))
        self._nis_sum += self.nis
        self._dim_sum += len(nu)
        if self.adapt > 1.0:
            decayed = np.maximum(1.0, self._delta * self.cfg.adapt_decay)
        else:
            decayed = self._delta
        self.diverging = len(self._nis) == W and self._nis_sum / self.scale > self._gate_at(self._dim_sum)
        if not self.diverging:
            return decayed
        G = forward_substitution(Ls, H)  # m×n, for this step's outputs (no scipy import mid-flight)
        m = len(nu)
        V = np.asarray([v for v in self._nu if len(v) == m])  # the window's steps with the same outputs
        C_excess = V.T @ V / (len(V) * self.scale) - np.eye(m)  # C_ν / s − I
        q = self.cfg.q_loe * q_scale
        gram = (G.T @ G) ** 2 * q  # (gᵢᵀgⱼ)²·q: how a δⱼ shows in motor i's direction
        b = np.einsum("ji,jk,ki->i", G, C_excess, G)  # gᵢᵀ(C_ν − I)gᵢ
        ok = np.diag(gram) > 1e-9 * max(np.diag(gram).max(), 1e-300)
        delta = np.ones(self.n_motors)
        if ok.any():
            sol, _ = nnls(gram[np.ix_(ok, ok)], b[ok])
            delta[ok] = 1.0 + sol
        delta = np.minimum(delta, self.cfg.adapt_max)
        if self.cfg.gate_reset:
            self._nu.clear()
            self._nis.clear()
            self._dims.clear()
            self._nis_sum = 0.0
            self._dim_sum = 0
        return np.maximum(delta, decayed)
