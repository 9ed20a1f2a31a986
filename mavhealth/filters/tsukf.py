"""Two-stage UKF (TSUKF), paper eq. (20)–(44).

The filter keeps the full state estimate x̂ = x̄ + βγ̂ (eq. (20)), the bias-free covariance P̄, the
coupling β (12×n) and the LOE estimate γ̂ with its covariance P^γ. Interpretations of the paper, each a
deliberate choice:

* **Sigma points are centred at x̂ = x̄ + βγ̂ and propagated with the LOE applied exactly**,
  ``f_d(χ) + F(χ)·γ̂``, instead of eq. (22) read literally (points at the bias-free x̄ plus r·γ̂). The
  literal form is only first order in β and, with Table 2's Q_x, puts a steady LOE error of ~0.04 on
  healthy motors; this form makes TSUKF agree with the augmented UKF (to ~1e-6 on the paper's model,
  which the tests check). The bias-free mean then is x̄_{k+1|k} = x̂_{k+1|k} − β_{k+1|k}γ̂_k, exactly the
  "− βγ" term of eq. (22).
* Eq. (24)'s spread of the points is that of P̄ (the LOE part enters through r P^γ rᵀ), and
  ``r P^γ rᵀ − β P^γ_{k+1|k} βᵀ`` is computed as ``r (P^γ − P^γ (P^γ_{k+1|k})⁻¹ P^γ) rᵀ``, the same
  quantity in a form that cannot lose positive semi-definiteness to rounding.
* F^x and H^x (eq. (41)–(42)) are the statistical Jacobians built with the same Cholesky factor that drew
  the points (``D·L⁻¹``, computed as a triangular solve, never an inverse); F^r is eq. (8) at x̂_k.
* The residual of eq. (35) is ``y − h(x̂_{k+1|k})`` taken through the unscented transform: to first order
  it is the paper's ``y − H^x x̄ − H γ̂``; eq. (30)'s bias-free residual is then ``e + H γ̂``.
* Eq. (36) is read with the bias filter's innovation covariance S = P̄^yy + H P^γ Hᵀ (the inverse of
  which appears in eq. (34)); with P̄^yy alone the update would not be the Kalman one.
* The measurement update redraws sigma points from (x̂_{k+1|k}, P̄_{k+1|k}), as the augmented UKF does.
* Sigma points are propagated and measured without wrapping yaw, so their spread stays continuous;
  the innovation and the stored state are wrapped.

:meth:`TwoStageUKF._step_numpy` is the reference implementation of one step; by default the step runs in
the compiled core (``_core.c``, :mod:`mavhealth.filters.compiled`), which computes the same and leaves
to Python only the adaptation (:meth:`TwoStageUKF._adapt` of the subclasses).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..errors import ConfigError
from ..model import Measurement, ModelParams, f_d, loe_jacobian
from ..model import S as SI
from .base import FilterConfig, LoeFilter
from .compiled import KIND_TWO_STAGE, Outputs, make_core
from .linalg import chol_lower, chol_solve, symmetrise, tri_solve_lower
from .sigma import SigmaPoints, unscented_transform, wrap


class TwoStageUKF(LoeFilter):
    """TSUKF with a fixed Q^γ. Subclasses adapt Q^γ through :meth:`_adapt`."""

    name: ClassVar[str] = "tsukf"

    def __init__(self, model: ModelParams, meas: Measurement, config: FilterConfig, x0,
                 core: str | None = None):
        super().__init__(model, meas, config, x0, core)
        self.constrain_loe = False  # project γ̂ onto [0, 1] after each update (the robust filter does)
        n = self.n_motors
        self.x = np.asarray(x0, dtype=float).copy()
        self.P_bar = np.diag(np.asarray(config.p0_x, dtype=float))
        self.beta = np.zeros((12, n))  # Table 2: β0 = 0
        self.loe = np.full(n, config.loe0)
        self.P_loe = np.eye(n) * config.p0_loe
        self.sp = SigmaPoints(12, config.alpha, config.beta, config.kappa)
        self._angles = SI.ANGLES
        self._delta = np.ones(n)  # adaptive factor applied to the next prediction (per motor)
        # quantities of the last step, read by adaptive subclasses and diagnostics
        self.innovation = np.zeros(meas.dim)
        self.S = np.eye(meas.dim)
        self.H = np.zeros((meas.dim, n))
        self._core = None
        if self.core == "compiled":
            self._core = make_core(KIND_TWO_STAGE, model, meas, self.sp, np.diag(self._q_x),
                                   config.q_loe, config.dt_ref_s)
            self._out = Outputs(n)

    @property
    def P_x(self) -> np.ndarray:
        """Full state covariance, eq. (21): P̄ + β P^γ βᵀ."""
        return self.P_bar + self.beta @ self.P_loe @ self.beta.T

    def reset_state(self, x0) -> None:
        """Restart the state estimate (after a gap, a reboot or a landing) keeping the LOE and P^γ."""
        self.x = np.asarray(x0, dtype=float).copy()
        self.P_bar = np.diag(np.asarray(self.cfg.p0_x, dtype=float))
        self.beta = np.zeros_like(self.beta)

    def step(self, u, dt_s, y, mask=None) -> None:
        if self._core is None:
            self._step_numpy(u, dt_s, y, mask)
        else:
            self._step_compiled(u, dt_s, y, mask)

    def _step_compiled(self, u, dt_s, y, mask) -> None:
        """The step of :meth:`_step_numpy` in the compiled core, which checks the inputs, updates x, P̄,
        β, γ̂ and P^γ in place and leaves e, ν, L_S, S, P̄^yy, H (the measured outputs only) and the
        previous P^γ in ``self._out`` for :meth:`_adapt`."""
        core = self._core
        assert core is not None  # step() calls this only with the compiled core
        res = core.tsukf_step(u, dt_s, y, mask, self.x, self.P_bar, self.beta, self.loe, self.P_loe,
                              self._delta, self._r, self._out.buf, self.constrain_loe, self.cfg.loe_lower)
        if res is None:  # inputs refused: the reference check raises its error, or converts them (a list)
            u, y, _ = self._check_inputs(u, dt_s, y, mask)
            u, y = np.ascontiguousarray(u), np.ascontiguousarray(y)  # a strided view is refused too
            mask = None if mask is None else np.ascontiguousarray(mask)
            res = core.tsukf_step(u, float(dt_s), y, mask, self.x, self.P_bar, self.beta, self.loe,
                                  self.P_loe, self._delta, self._r, self._out.buf, self.constrain_loe,
                                  self.cfg.loe_lower)
            if res is None:
                raise ConfigError("u/y", "inputs whose sums are finite", (u, y))
        m, self.nis = res
        e, nu, Ls, S, Pyy, H, P_loe_prev = self._out.views(m)
        self.innovation, self.S, self.H = e, S, H
        self.steps += 1
        delta = self._adapt(e, nu, Ls, S, Pyy, H, P_loe_prev, dt_s / self.cfg.dt_ref_s)
        if delta is not self._delta:  # an unchanged δ keeps its maximum
            self._delta = delta
            self.adapt = float(delta.max())

    def _step_numpy(self, u, dt_s, y, mask) -> None:
        """One step, the reference implementation."""
        u, y, q_scale = self._check_inputs(u, dt_s, y, mask)
        sp, model = self.sp, self.model
        P_loe_prev = self.P_loe

        # ---- prediction: bias-free filter eq. (22)–(24), coupling eq. (37), (39), bias eq. (32)–(33)
        L = chol_lower(self.P_bar, "P̄ (bias-free covariance)")
        pts = f_d(sp.points(self.x, L), u, self.loe, dt_s, model, wrap_yaw=False)
        x_pred, cov, dev = unscented_transform(sp, pts)
        Fx_beta = sp.central_diff(dev) @ tri_solve_lower(L, self.beta)  # F^x β, eq. (41)
        r = Fx_beta + dt_s * loe_jacobian(self.x, u, model)  # eq. (37), F^r = dt·∂f/∂γ
        Q_loe = self._q_loe * (q_scale * self._delta)  # column scaling = diag(δ)·Q for diagonal Q
        P_loe_pred = P_loe_prev + Q_loe  # eq. (33), δ·Q^γ for the adaptive filter (eq. (50))
        Lg = chol_lower(P_loe_pred, "P^γ (predicted)")
        beta_pred = chol_solve(Lg, (r @ P_loe_prev).T).T  # eq. (39)
        shrink = P_loe_prev - P_loe_prev @ chol_solve(Lg, P_loe_prev)
        P_bar_pred = cov + q_scale * self._q_x + r @ shrink @ r.T  # eq. (24); potrf reads one triangle

        # ---- update: bias-free filter eq. (25)–(31), bias filter eq. (34)–(36), coupling (38), (40)
        Lb = chol_lower(P_bar_pred, "P̄ (predicted)")
        pts = sp.points(x_pred, Lb)
        y_mean, Pyy, ydev = unscented_transform(sp, self.meas.h(pts))
        Pyy += self._r  # eq. (27)
        Dy = sp.central_diff(ydev)  # H^x L̄, eq. (42)
        Pxy = Lb @ Dy.T  # eq. (28) for symmetric points: Σ wᶜ (χ − x̃)(y − ỹ)ᵀ = L̄ D_yᵀ
        H = Dy @ tri_solve_lower(Lb, beta_pred)  # eq. (38): H^x β_{k+1|k}
        e = y - y_mean
        e[self.meas.angles] = wrap(e[self.meas.angles])
        if mask is not None:  # only the outputs measured this step
            e, Pyy, Dy = e[mask], Pyy[np.ix_(mask, mask)], Dy[mask]
            Pxy, H = Pxy[:, mask], H[mask]
        Lyy = chol_lower(Pyy, "P̄^yy")
        Kx = chol_solve(Lyy, Pxy.T).T  # eq. (29)
        HP = H @ P_loe_pred
        S = Pyy + HP @ H.T
        Ls = chol_lower(S, "S = P̄^yy + H P^γ Hᵀ")
        Kg = chol_solve(Ls, HP).T  # eq. (34)
        Kg_e = Kg @ e
        self.loe = self.loe + Kg_e  # eq. (35)
        self.P_loe = symmetrise(P_loe_pred - Kg @ HP)  # eq. (36)
        self.beta = beta_pred - Kx @ H  # eq. (40)
        self.P_bar = symmetrise(P_bar_pred - Kx @ Pxy.T)  # eq. (31)
        x_new = x_pred + Kx @ e + self.beta @ Kg_e  # eq. (20) with eq. (30), (35)
        x_new[self._angles] = wrap(x_new[self._angles])
        self.x = x_new
        lo = self.cfg.loe_lower
        if self.constrain_loe and (self.loe.min() < lo or self.loe.max() > 1.0):
            self._project_loe(lo)
        self.innovation, self.S, self.H = e, S, H
        nu = tri_solve_lower(Ls, e)  # whitened innovation: N(0, I) for a consistent filter
        self.nis = float(nu @ nu)
        self.steps += 1
        self._delta = self._adapt(e, nu, Ls, S, Pyy, H, P_loe_prev, q_scale)
        self.adapt = float(self._delta.max())

    def _project_loe(self, lo: float = 0.0, hi: float = 1.0) -> None:
        """Project γ̂ onto [lo, hi]ⁿ in the metric of P^γ (estimate projection, Simon & Simon 2010).

        Only the violated components are pinned; the others move along their correlation with them:
        Δγ = P^γ[:, A] (P^γ[A, A])⁻¹ (bound_A − γ̂_A), and the state follows as Δx = β Δγ, which is the
        projection of the augmented estimate [x; γ] since its cross-covariance is β P^γ. Repeated while
        the move pushes another component out (at most n times). Covariances are left as they are.
        """
        P = self.P_loe
        g = self.loe
        active: list[np.intp] = []  # numpy integers (of flatnonzero), not ints
        for _ in range(self.n_motors):
            viol = [i for i in np.flatnonzero((g < lo) | (g > hi)) if i not in active]
            if not viol:
                break
            active += viol
            target = np.clip(g[active], lo, hi)
            if len(active) == 1:  # the common case: one scalar division, no solve
                a = active[0]
                step = P[:, a] * ((target[0] - g[a]) / P[a, a])
            else:
                step = P[:, active] @ np.linalg.solve(P[np.ix_(active, active)], target - g[active])
            g = g + step
            g[active] = target
            self.x = self.x + self.beta @ step
        self.loe = np.clip(g, lo, hi)

    def _adapt(self, e, nu, Ls, S, Pyy, H, P_loe_prev, q_scale) -> np.ndarray:
        """Adaptive factor for the next prediction; TSUKF keeps Q^γ fixed.

        The arrays are this step's (for its measured outputs); with the compiled core they are views
        that the next step overwrites: an override copies what it keeps. It returns a new array when δ
        changes (the compiled step recomputes ``adapt`` only then)."""
        return self._delta
