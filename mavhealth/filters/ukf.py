"""A plain unscented Kalman filter with additive noise, and the augmented-state UKF built on it.

:class:`UnscentedKF` is generic (any ``fx(points, dt) -> points``, ``hx(points) -> outputs``); on a
linear model it reproduces the linear Kalman filter exactly, which the tests check.
:class:`AugmentedUKF` is the paper's baseline: one UKF over the 12 + n state [x; γ], γ a random walk
(eq. (4), (19)).

Both redraw the sigma points from the predicted mean and covariance before the update (the predicted
covariance includes Q, which the propagated points do not carry).

:class:`UnscentedKF` is the reference implementation of the augmented filter's step; by default
:class:`AugmentedUKF` runs the same predict and update fused in the compiled core (``_core.c``,
:mod:`mavhealth.filters.compiled`), keeping its state in the same ``UnscentedKF`` object.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import ConfigError
from ..model import Measurement, ModelParams, f_d
from ..model import S as SI
from .base import FilterConfig, LoeFilter
from .compiled import KIND_AUGMENTED, Outputs, make_core
from .linalg import chol_lower, chol_solve, symmetrise
from .sigma import SigmaPoints, unscented_transform, wrap


class UnscentedKF:
    """Additive-noise UKF: predict(dt) then update(y).

    ``fx`` and ``hx`` must be continuous in the points (do not wrap angles inside them); the
    components named by ``x_angles`` / ``y_angles`` are wrapped in the stored state and the innovation.
    """

    def __init__(self, x0, P0, Q, R, fx: Callable, hx: Callable, sp: SigmaPoints,
                 x_angles: slice | None = None, y_angles: slice | None = None):
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.Q = np.array(Q, dtype=float)
        self.R = np.array(R, dtype=float)
        self.fx, self.hx, self.sp = fx, hx, sp
        self.x_angles, self.y_angles = x_angles, y_angles
        self.nis = 0.0
        self.innovation = np.zeros(self.R.shape[0])
        self.S = np.eye(self.R.shape[0])

    def predict(self, q_scale: float = 1.0, **fx_args) -> None:
        L = chol_lower(self.P, "P (before prediction)")
        pts = self.fx(self.sp.points(self.x, L), **fx_args)
        self.x, cov, _ = unscented_transform(self.sp, pts)
        self.P = symmetrise(cov + q_scale * self.Q)

    def update(self, y, mask=None) -> None:
        """Measurement update; ``mask`` (bool per output) keeps only the outputs measured now."""
        L = chol_lower(self.P, "P (predicted)")
        pts = self.sp.points(self.x, L)
        ypts = self.hx(pts)
        y_mean, Pyy, ydev = unscented_transform(self.sp, ypts)
        S = Pyy + self.R
        xdev = pts - self.x  # exact: the points were drawn around self.x
        e = np.asarray(y, dtype=float) - y_mean
        if self.y_angles is not None:
            e[self.y_angles] = wrap(e[self.y_angles])
        if mask is not None:
            e, S, ydev = e[mask], S[np.ix_(mask, mask)], ydev[:, mask]
        Pxy = (xdev.T * self.sp.wc) @ ydev
        Ls = chol_lower(S, "innovation covariance S")
        K = chol_solve(Ls, Pxy.T).T
        self.x = self.x + K @ e
        if self.x_angles is not None:
            self.x[self.x_angles] = wrap(self.x[self.x_angles])
        self.P = symmetrise(self.P - K @ S @ K.T)
        self.innovation, self.S = e, S
        self.nis = float(e @ chol_solve(Ls, e))


class AugmentedUKF(LoeFilter):
    """Augmented-state UKF (the paper's named baseline): state [x (12); γ (n)], γ a random walk."""

    name = "aukf"

    def __init__(self, model: ModelParams, meas: Measurement, config: FilterConfig, x0,
                 core: str | None = None):
        super().__init__(model, meas, config, x0, core)
        n = 12 + self.n_motors
        z0 = np.concatenate([np.asarray(x0, float), np.full(self.n_motors, config.loe0)])
        P0 = np.diag(np.concatenate([config.p0_x, np.full(self.n_motors, config.p0_loe)]))
        Q = np.zeros((n, n))
        Q[:12, :12] = self._q_x
        Q[12:, 12:] = self._q_loe
        sp = SigmaPoints(n, config.alpha, config.beta, config.kappa)

        def fx(pts, u, dt_s):
            out = pts.copy()
            out[:, :12] = f_d(pts[:, :12], u, pts[:, 12:], dt_s, model, wrap_yaw=False)
            return out

        def hx(pts):
            return meas.h(pts[:, :12])

        self._ukf = UnscentedKF(z0, P0, Q, self._r, fx, hx, sp, SI.ANGLES, meas.angles)
        self._core = None
        if self.core == "compiled":
            self._core = make_core(KIND_AUGMENTED, model, meas, sp, np.diag(Q), config.q_loe,
                                   config.dt_ref_s)
            self._out = Outputs(self.n_motors)

    def reset_state(self, x0) -> None:
        """Restart the state estimate keeping the LOE block and its covariance."""
        ukf = self._ukf
        ukf.x[:12] = np.asarray(x0, dtype=float)
        ukf.P[:12, :] = 0.0
        ukf.P[:, :12] = 0.0
        ukf.P[:12, :12] = np.diag(np.asarray(self.cfg.p0_x, dtype=float))

    def step(self, u, dt_s, y, mask=None) -> None:
        if self._core is None:  # the reference
            u, y, q_scale = self._check_inputs(u, dt_s, y, mask)
            self._ukf.predict(q_scale, u=u, dt_s=dt_s)
            self._ukf.update(y, mask)
            self.nis = self._ukf.nis
            self.steps += 1
            return
        ukf = self._ukf  # the compiled core updates ukf.x and ukf.P in place
        res = self._core.aukf_step(u, dt_s, y, mask, ukf.x, ukf.P, ukf.R, self._out.buf)
        if res is None:  # inputs refused: the reference check raises its error, or converts them (a list)
            u, y, _ = self._check_inputs(u, dt_s, y, mask)
            u, y = np.ascontiguousarray(u), np.ascontiguousarray(y)  # a strided view is refused too
            mask = None if mask is None else np.ascontiguousarray(mask)
            res = self._core.aukf_step(u, float(dt_s), y, mask, ukf.x, ukf.P, ukf.R, self._out.buf)
            if res is None:
                raise ConfigError("u/y", "inputs whose sums are finite", (u, y))
        m, nis = res
        views = self._out.views(m)
        ukf.innovation, ukf.S, ukf.nis = views[0], views[3], nis
        self.nis = nis
        self.steps += 1

    @property
    def x(self):
        return self._ukf.x[:12]

    @property
    def P_x(self):
        return self._ukf.P[:12, :12]

    @property
    def loe(self):
        return self._ukf.x[12:]

    @property
    def P_loe(self):
        return self._ukf.P[12:, 12:]
